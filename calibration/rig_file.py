"""rig.json, the stereo rig's file: written by `shapesense calibrate stereo` (calibration/stereo.py) and by the
twin for its own rig (sim/render/stereo_rig.py), read by commissioning (ground_truth.RigGeometry, rig_check).
Fields: OpenCV's names, K1 D1 K2 D2 (intrinsics, distortion), R T (the right camera from the left), in the
units of `units`; `stereo_rms` (px) and the calibration's other quality figures where measured."""

from __future__ import annotations

import numpy as np

FORMAT, VERSION = "shapesense-stereo-rig", 1
GEOMETRY_KEYS = ("K1", "D1", "K2", "D2", "R", "T")


def rig_document(
    image_size: tuple[int, int], geometry: dict[str, np.ndarray], units: str, stereo_rms: float, **quality
) -> dict:
    """The file's contents: geometry {K1, D1, K2, D2, R, T} (arrays), then the quality figures given."""
    flat = {"D1", "D2", "T"}  # stored as plain lists whatever shape OpenCV returned
    arrays = {k: (np.ravel(geometry[k]) if k in flat else np.asarray(geometry[k])).tolist() for k in GEOMETRY_KEYS}
    return {
        "format": FORMAT,
        "version": VERSION,
        "image_size": list(image_size),
        **arrays,
        "units": units,
        "stereo_rms": stereo_rms,
        **quality,
    }


def missing_geometry(doc: dict) -> list[str]:
    """The geometry keys a rig file (or a truth file's rig) lacks."""
    return [k for k in GEOMETRY_KEYS if k not in doc]


def geometry(doc: dict) -> list[np.ndarray]:
    """K1, D1, K2, D2, R, T as float64 arrays, in that order."""
    return [np.asarray(doc[k], np.float64) for k in GEOMETRY_KEYS]
