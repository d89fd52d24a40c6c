"""The twin's stereo camera rig: pinhole cameras with lens distortion, the pair's geometry, and poses.

Frames: the rig frame is the left camera's (x right, y down, z forward, mm), as in OpenCV. The right camera
maps a rig point X to R·X + T (OpenCV's stereoCalibrate convention). A pose maps a board's own frame
(patch: x along the 65 mm side, y along the 53 mm side, z out of the checkerboard face) into the rig frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class Camera:
    """One camera: intrinsics K (3, 3), OpenCV distortion (k1, k2, p1, p2, k3), image size, extrinsics."""

    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]  # (width, height) in px
    R: np.ndarray = field(default_factory=lambda: np.eye(3))  # rig -> camera rotation
    T: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rig -> camera translation, mm

    def to_camera(self, points_rig: np.ndarray) -> np.ndarray:
        """Rig-frame points (..., 3) in this camera's frame (..., 3)."""
        return points_rig @ self.R.T + self.T

    def project(self, points_rig: np.ndarray) -> np.ndarray:
        """Pixel positions (N, 2) of rig-frame points (N, 3), with lens distortion."""
        rvec, _ = cv2.Rodrigues(self.R)
        pixels, _ = cv2.projectPoints(points_rig.reshape(-1, 1, 3).astype(np.float64), rvec, self.T, self.K, self.dist)
        return pixels.reshape(-1, 2)

    def pixel_rays(self) -> np.ndarray:
        """Undistorted normalised coordinates (x/z, y/z) of every pixel centre: (height, width, 2), cached."""
        key = (self.K.tobytes(), self.dist.tobytes(), self.size)
        if key not in _RAY_CACHE:
            w, h = self.size
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            pix = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
            rays = cv2.undistortPoints(pix, self.K, self.dist, None, None, criteria=criteria)
            _RAY_CACHE[key] = rays.reshape(h, w, 2).astype(np.float32)
        return _RAY_CACHE[key]


_RAY_CACHE: dict[tuple, np.ndarray] = {}


@dataclass(frozen=True)
class StereoRig:
    """A calibrated stereo pair; `right.R`, `right.T` are the pair's R and T."""

    left: Camera
    right: Camera

    def to_json(self) -> str:
        """The rig as JSON with OpenCV's names (K1, D1, K2, D2, R, T in mm)."""
        from shapesense.calibration.rig_file import rig_document

        left, right = self.left, self.right
        geometry = {"K1": left.K, "D1": left.dist, "K2": right.K, "D2": right.dist, "R": right.R, "T": right.T}
        # stereo_rms 0: the twin's own geometry is exact, so it passes commissioning's rig check
        return json.dumps(rig_document(left.size, geometry, "mm", 0.0), indent=2)

    def save(self, path: Path) -> None:
        """Writes the rig's JSON."""
        Path(path).write_text(self.to_json() + "\n")


FOCAL_SPREAD = 0.01  # the two lenses' focal lengths differ by this (relative, 1 σ)


def default_rig(
    width: int = 1280, height: int = 720, focal_px: float = 1050.0, baseline_mm: float = 60.0, seed: int = 0
) -> StereoRig:
    """A plausible USB stereo camera: similar but not identical lenses, slight misalignment, 60 mm baseline."""
    rng = np.random.default_rng(seed)

    def lens() -> tuple[np.ndarray, np.ndarray]:
        f = focal_px * (1 + rng.normal(0, FOCAL_SPREAD))
        K = np.array(
            [
                [f, 0, width / 2 + rng.normal(0, 4)],
                [0, f * (1 + rng.normal(0, 0.002)), height / 2 + rng.normal(0, 4)],
                [0, 0, 1],
            ]
        )
        dist = np.array(
            [-0.08 + rng.normal(0, 0.01), 0.05 + rng.normal(0, 0.01), rng.normal(0, 5e-4), rng.normal(0, 5e-4), 0.0]
        )
        return K, dist

    k1, d1 = lens()
    k2, d2 = lens()
    rotation, _ = cv2.Rodrigues(rng.normal(0, 0.004, 3))
    translation = np.array([-baseline_mm, rng.normal(0, 0.3), rng.normal(0, 0.3)])
    return StereoRig(Camera(k1, d1, (width, height)), Camera(k2, d2, (width, height), rotation, translation))


@dataclass(frozen=True)
class Pose:
    """A rigid transform from a board's frame to the rig frame: X_rig = R·X + t."""

    R: np.ndarray
    t: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Board-frame points (..., 3) in the rig frame."""
        return points @ self.R.T + self.t


def facing_pose(
    distance_mm: float, tilt_deg: tuple[float, float, float] = (0.0, 0.0, 0.0), offset_mm=(30.0, 0.0)
) -> Pose:
    """A board facing the cameras at a distance, tilted by (about x, about y, about z) degrees."""
    face = np.diag([1.0, -1.0, -1.0])  # board z (out of the face) points back at the cameras
    tilt, _ = cv2.Rodrigues(np.radians(np.asarray(tilt_deg, dtype=np.float64)))
    return Pose(tilt @ face, np.array([offset_mm[0], offset_mm[1], distance_mm]))


def patch_pose(rng: np.random.Generator | None = None, distance_mm: float = 190.0) -> Pose:
    """The patch under the rig: centred between the cameras; a mild random tilt and position when rng is given."""
    if rng is None:
        return facing_pose(distance_mm, (12.0, 0.0, 0.0))
    tilt = (rng.uniform(0, 20), rng.uniform(-12, 12), rng.uniform(-15, 15))
    return facing_pose(distance_mm + rng.uniform(-15, 15), tilt, (30.0 + rng.uniform(-15, 15), rng.uniform(-10, 10)))


def calibration_pose(rng: np.random.Generator) -> Pose:
    """A random, detectable calibration-board pose: 230–330 mm away, tilted up to ±35°."""
    tilt = (rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-20, 20))
    return facing_pose(rng.uniform(230, 330), tilt, (30.0 + rng.uniform(-55, 55), rng.uniform(-40, 40)))
