"""Virtual devices: the wire protocol on a pty, fed by the twin."""
