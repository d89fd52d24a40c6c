"""The stereo rig and its labelling, without rendering: frames that carry the labelled points themselves.

Rendering a session costs ~0.7 s a frame here, so a whole commissioning session cannot be rehearsed many
times over with rendered video. This camera gives what the rig and `ground_truth.measure` would have given:
the patch's 20 points at each frame's time (the same motion the virtual patch streams), in a rig frame
(the patch held 300 mm in front of the cameras, tilted), with the labelling's error drawn from what the
labelling benchmark measured on rendered frames (`shapesense bench --only labelling`: its mean label
error per sample), and a frame now and then in which the checker is not found. Frames come at the camera's rate on
the host's monotonic clock, as a live camera's do (it waits for each frame's time).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from shapesense.calibration.camera_sources import CameraFrame
from shapesense.sim.physics import plate

LABELLING_RESULTS = Path("bench/results/labelling.json")
MEASURED_LABEL_ERROR_MM = 0.022  # mean label error per sample at 1280 × 720 (calibration/README.md), if no results file
MISS_RATE = 0.02  # frames in which the checker is not found (glare, a hand over it)
DISTANCE_TO_RIG_MM = 300.0


def label_sigma_mm() -> float:
    """Per-coordinate label noise (mm) whose mean 3-D point error is the labelling benchmark's mean error."""
    mean = MEASURED_LABEL_ERROR_MM
    if LABELLING_RESULTS.exists():
        mean = float(json.loads(LABELLING_RESULTS.read_text()).get("labelling", {}).get("mean_error_mm", mean))
    return mean / np.sqrt(8 / np.pi)  # a 3-D Gaussian's distance has mean √(8/π) σ


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A rig pose of the patch: tilted by up to 20°, 300 mm in front of the cameras."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(5, 20))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    return rotation, np.array([0.0, 0.0, DISTANCE_TO_RIG_MM])


def twin_frames(
    motion, t0_host_s: float, seconds: float, fps: float = 30.0, seed: int = 0, sigma_mm: float | None = None
) -> Iterator[CameraFrame]:
    """Live frames of `motion` (anything with at(t)) from host time t0 (the patch's clock zero) for `seconds`,
    each carrying its labelled rig-frame points (20, 3) mm, or None when the checker was not found."""
    rng = np.random.default_rng(seed)
    rotation, offset = _pose(rng)
    sigma = label_sigma_mm() if sigma_mm is None else sigma_mm
    for k in range(int(seconds * fps)):
        t = t0_host_s + k / fps
        wait = t - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        points = None
        if rng.random() >= MISS_RATE:
            truth = plate.feature_points(motion.at(k / fps))  # (20, 3) patch frame, relative to point 11
            points = (truth + rng.normal(0, sigma, truth.shape)) @ rotation.T + offset
        yield CameraFrame(t, None, None, f"twin{k:06d}", points=points, measured=True)
