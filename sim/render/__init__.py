"""Rendering: the stereo rig, the checkerboard on the (deformed) patch, image pairs and videos."""
