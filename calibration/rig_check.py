"""The rig check at the start of commissioning: is the rig file good, and does the flat patch measure right?

Two checks, each with a reason a technician can act on:
- the rig file: it passed the stereo gates (shapesense.calibration.stereo: stereo RMS, coverage) and has
  the geometry triangulation needs;
- the rest capture (the patch held flat before bending): the triangulated checker must have its printed
  spacing (12 mm, within MAX_SPACING_ERROR: a wrong --square or a rig file of another camera shows
  here) and be flat (rms distance from a plane at most MAX_FLATNESS_MM: a bent patch or a poor rig).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapesense.calibration import rig_file, stereo
from shapesense.host.errors import ShapeSenseError
from shapesense.host.point_grid import SPACING_MM

MAX_SPACING_ERROR = 0.02  # 2 % of the 12 mm spacing
MAX_FLATNESS_MM = 0.3


class RigCheckError(ShapeSenseError, ValueError):
    """The rig or the rest capture is not good enough to label samples; the message says why."""


@dataclass
class RestCheck:
    """What the rest capture measured."""

    spacing_mm: float  # median distance between grid neighbours
    flatness_mm: float  # rms distance of the 20 points from their best plane

    def problems(self) -> list[str]:
        """Reasons the capture is not usable (empty when it is)."""
        out = []
        if abs(self.spacing_mm / SPACING_MM - 1) > MAX_SPACING_ERROR:
            out.append(
                f"the checker measures {self.spacing_mm:.2f} mm between points, not {SPACING_MM:.0f} mm: is the "
                "rig file from this camera, calibrated with the right --square?"
            )
        if self.flatness_mm > MAX_FLATNESS_MM:
            out.append(
                f"the rest capture is {self.flatness_mm:.2f} mm rms from flat (at most {MAX_FLATNESS_MM} mm): "
                "hold the patch flat at the start"
            )
        return out


def check_rig_file(doc: dict) -> None:
    """Raises RigCheckError when rig.json lacks geometry or failed the stereo calibration's gates."""
    missing = rig_file.missing_geometry(doc)
    if missing:
        raise RigCheckError(f"the rig file lacks {', '.join(missing)}: run `shapesense calibrate stereo`")
    rms = doc.get("stereo_rms")
    if rms is None or rms > stereo.MAX_STEREO_RMS_PX:
        raise RigCheckError(
            f"the rig's stereo RMS is {rms} px (at most {stereo.MAX_STEREO_RMS_PX} px): recalibrate the rig"
        )
    if doc.get("forced_despite"):
        raise RigCheckError(
            f"the rig file was forced past its gates ({'; '.join(doc['forced_despite'])}): recalibrate the rig"
        )


def measure_rest(points_rig: np.ndarray) -> RestCheck:
    """Spacing and flatness of the rest capture's triangulated points (20, 3), dataset numbering."""
    grid = points_rig.reshape(5, 4, 3)  # (columns, rows, xyz)
    steps = np.concatenate(
        [np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel(), np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel()]
    )
    centred = points_rig - points_rig.mean(axis=0)
    normal = np.linalg.svd(centred)[2][-1]
    return RestCheck(float(np.median(steps)), float(np.sqrt(np.mean((centred @ normal) ** 2))))


def check_rest(points_rig: np.ndarray) -> RestCheck:
    """Measures the rest capture; raises RigCheckError with the reasons when it is not usable."""
    result = measure_rest(points_rig)
    problems = result.problems()
    if problems:
        raise RigCheckError("rig check failed: " + "; ".join(problems))
    return result
