"""The printed bending jig and camera-free commissioning (calibration/JIG.md): formers, guided presses, the fit."""
