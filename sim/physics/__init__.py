"""The twin's physics: the plate and its deformations, the gauges and their electronics, gauge faults, the jig."""
