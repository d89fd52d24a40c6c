"""Which deformation families and bending levels a collection has covered, from the labels themselves.

The technician is asked to bend the patch through the paper's families (bending along the long and the
short side, diagonal, twist, single- and multi-corner lifts, folds) at five levels. Each labelled shape
(20 points, mm, patch frame, relative to point 11) is classified by its geometry alone, so the same code
works on real and simulated sessions:

- peak curvature κ: the largest second difference of z along the grid's columns, rows and diagonals,
  divided by the squared spacing. Level k covers up to k/5 of the family's full scale, the curvature of
  the tightest bend the gauges read at gain 128 (R 45 mm, sim/README.md) as the grid reads it: second
  differences over 12 mm spans read a family's peak curvature low by a factor (READ_SCALE: a hand bend's
  curvature varies along it, a corner's fold falls between grid points, a twist is held to 0.6 of a
  bend's curvature). The factors are the medians on the twin's generated shapes, which
  tests/calibration/test_coverage.py re-measures. Shapes within 0.1 mm of flat are `flat`, level 0.
- localised or global: a quadratic surface z ≈ c + g·p + ½ pᵀHp is fitted; when it leaves more than
  LOCAL_RESIDUAL of the shape unexplained the shape is a corner lift (one lifted corner), a multi-corner
  lift (two or more corners, not a whole edge) or a fold (a lifted strip).
- otherwise the eigenvalues of H decide: opposite signs of similar size are a twist, two of the same sign
  a combined shape, one dominant a bend whose axis angle picks long, short or diagonal.

A cell can lie beyond what a patch's gauges read: on some patches a twist at L5 drives a gauge to the ADC's
limit in every frame (its strain at ±45° to the twist's axes is the largest). Such frames have no
reading to label (collect.py rejects them as `saturated`); a cell whose frames read saturated in
BEYOND_RANGE_SHARE of BEYOND_RANGE_FRAMES or more is beyond the patch's range (`beyond_range`): it is not
asked for, and the verdict names it as outside the range the model is verified for.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from shapesense.calibration.sample_rules import BEYOND_RANGE_FRAMES, BEYOND_RANGE_SHARE
from shapesense.host import point_grid
from shapesense.host.point_grid import COLUMNS, CORNERS, ROWS, SPACING_MM

FAMILIES = ("bend_long", "bend_short", "diagonal", "twist", "corner", "multi_corner", "fold", "combined")
ASKED = FAMILIES[:6]  # the paper's families; folds and combinations are ambiguous by shape alone
LEVELS = 5
TIGHTEST_RADIUS_MM = 45.0  # level 5
READ_SCALE = {  # grid-read peak curvature / true level-5 curvature, per family (see above)
    "bend_long": 0.75,
    "bend_short": 0.72,
    "diagonal": 0.75,
    "twist": 0.52,
    "corner": 0.44,
    "multi_corner": 0.62,
    "fold": 0.64,
    "combined": 0.6,
}
FLAT_MM = 0.1  # peak deviation from the fitted plane below this: flat
LOCAL_RESIDUAL = 0.3  # rms residual of the quadratic fit / rms deviation from the plane


def _grid(z: np.ndarray) -> np.ndarray:
    """z (20,) in the dataset numbering -> (5 columns, 4 rows)."""
    return z.reshape(COLUMNS, ROWS)


def peak_curvature(points: np.ndarray) -> float:
    """Largest |second difference| of z along columns, rows and diagonals / spacing²: 1/mm."""
    g = _grid(points[:, 2])
    h2 = SPACING_MM**2
    along_s = np.abs(g[2:, :] - 2 * g[1:-1, :] + g[:-2, :]) / h2
    along_t = np.abs(g[:, 2:] - 2 * g[:, 1:-1] + g[:, :-2]) / h2
    diag = np.abs(g[2:, 2:] - 2 * g[1:-1, 1:-1] + g[:-2, :-2]) / (2 * h2)
    anti = np.abs(g[2:, :-2] - 2 * g[1:-1, 1:-1] + g[:-2, 2:]) / (2 * h2)
    return float(max(a.max() for a in (along_s, along_t, diag, anti)))


def level_of(kappa: float, family: str = "bend_long") -> int:
    """Bending level 1..5 of a grid-read peak curvature (1/mm) for a family."""
    fraction = kappa * TIGHTEST_RADIUS_MM / READ_SCALE[family]  # of the family's full scale
    return int(min(LEVELS, max(1, math.ceil(fraction * LEVELS - 0.25))))


def classify(points: np.ndarray) -> tuple[str, int]:
    """(family, level) of one labelled shape (20, 3) mm; ("flat", 0) for a shape at rest."""
    st = point_grid.flat_points()[:, :2]
    z = np.asarray(points, np.float64)[:, 2]
    s, t = st[:, 0], st[:, 1]
    plane = np.stack([np.ones(20), s, t], axis=1)
    deviation = z - plane @ np.linalg.lstsq(plane, z, rcond=None)[0]
    if np.abs(deviation).max() < FLAT_MM:
        return "flat", 0
    kappa = peak_curvature(points)
    quad = np.stack([np.ones(20), s, t, 0.5 * s * s, s * t, 0.5 * t * t], axis=1)
    coef = np.linalg.lstsq(quad, z, rcond=None)[0]
    residual = z - quad @ coef
    if np.sqrt(np.mean(residual**2)) > LOCAL_RESIDUAL * np.sqrt(np.mean(deviation**2)):
        family = _localised(z)
        return family, level_of(kappa, family)
    hessian = np.array([[coef[3], coef[4]], [coef[4], coef[5]]])
    values, vectors = np.linalg.eigh(hessian)
    order = np.argsort(-np.abs(values))
    major, minor = values[order[0]], values[order[1]]
    if major * minor < 0 and abs(minor) > 0.5 * abs(major):
        return "twist", level_of(kappa, "twist")
    if abs(minor) > 0.4 * abs(major):
        return "combined", level_of(kappa, "combined")
    axis = vectors[:, order[0]]  # the direction of strongest curvature: the bend runs along it
    angle = math.degrees(math.atan2(abs(axis[1]), abs(axis[0])))  # 0..90° from the long side
    if angle < 22.5:
        return "bend_long", level_of(kappa, "bend_long")
    if angle > 67.5:
        return "bend_short", level_of(kappa, "bend_short")
    return "diagonal", level_of(kappa, "diagonal")


def _localised(z: np.ndarray) -> str:
    """Corner, multi-corner or fold, from which points are lifted (|z| above half its peak)."""
    lifted = np.abs(z) > 0.5 * np.abs(z).max()
    corners = [c for c in CORNERS if lifted[c]]
    grid = _grid(lifted)
    whole_edge = grid[0].all() or grid[-1].all() or grid[:, 0].all() or grid[:, -1].all()
    if whole_edge or not corners:
        return "fold"
    if len(corners) == 1:
        return "corner"
    return "multi_corner"


def cell_name(family: str, level: int) -> str:
    """'twist L5': a cell as the guide and the verdict name it."""
    return f"{family.replace('_', ' ')} L{level}"


def beyond_range(saturated: Counter, read: Counter) -> list[tuple[str, int]]:
    """Cells whose held-still frames nearly all read saturated (BEYOND_RANGE_*): frame counts per cell."""
    return sorted(
        cell
        for cell, n in saturated.items()
        if n >= BEYOND_RANGE_FRAMES and n >= BEYOND_RANGE_SHARE * (n + read.get(cell, 0))
    )


class Coverage:
    """Counts of collected shapes per (family, level), and what is still missing for a target."""

    def __init__(self, target_samples: int, families: tuple[str, ...] = ASKED, per_cell: int | None = None):
        self.families = families  # what the technician is asked for (folds and combinations count, unasked)
        share = max(1, target_samples // (2 * len(families) * LEVELS))  # half a uniform share
        self.per_cell = share if per_cell is None else per_cell  # 0: nothing is ever missing
        self.counts: Counter[tuple[str, int]] = Counter()
        self.beyond: set[tuple[str, int]] = set()  # cells beyond the patch's range (beyond_range): never missing

    def add(self, points: np.ndarray) -> tuple[str, int]:
        """Classifies and counts one shape; returns its (family, level)."""
        cell = classify(points)
        self.counts[cell] += 1
        return cell

    def missing(self) -> list[tuple[str, int, int]]:
        """(family, level, samples still wanted) for every cell below its share."""
        return [
            (f, lv, self.per_cell - self.counts[(f, lv)])
            for f in self.families
            for lv in range(1, LEVELS + 1)
            if self.counts[(f, lv)] < self.per_cell and (f, lv) not in self.beyond
        ]

    def guidance(self, limit: int = 4) -> str:
        """One line for the technician: the families and levels still missing, most needed first."""
        missing = self.missing()
        if not missing:
            return "every family and level covered"
        by_family: dict[str, list[int]] = {}
        for family, level, _ in sorted(missing, key=lambda m: -m[2]):
            by_family.setdefault(family, []).append(level)
        parts = [f"{f.replace('_', ' ')} L{','.join(map(str, sorted(lv)))}" for f, lv in by_family.items()]
        more = f" (and {len(parts) - limit} more families)" if len(parts) > limit else ""
        return "still wanted: " + "; ".join(parts[:limit]) + more

    def table(self) -> dict[str, list[int]]:
        """Counts per family by level 1..5, and the flat count, for the report."""
        table = {f: [self.counts[(f, lv)] for lv in range(1, LEVELS + 1)] for f in FAMILIES}
        table["flat"] = [self.counts[("flat", 0)]]
        return table
