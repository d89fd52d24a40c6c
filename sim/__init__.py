"""Digital twin of the patch and the rig: plate physics, gauges, bridge ADCs, virtual device, renderer."""
