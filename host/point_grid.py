"""The 20 feature points: how they are numbered, the one definition every part imports.

The checkerboard's 4 × 5 inner corners are points 1..20, column by column, 4 per column (index k, 0-based,
is column k // 4, row k % 4); columns run along the patch's 65 mm side, rows along its 53 mm side, 12 mm
apart. Shapes are in mm relative to point 11 (index 10: column 2, the centre one, row 2). The socket API
(host/SOCKET_API.md), the dataset format (models/DATASET.md) and the model's output all use it; the
browser view (view/static/view.js) reads it from the view server's /grid.
"""

from __future__ import annotations

import numpy as np

COLUMNS = 5  # along the 65 mm side
ROWS = 4  # along the 53 mm side
POINTS = COLUMNS * ROWS
SPACING_MM = 12.0
ORIGIN = 10  # point 11, 0-based: the shapes' origin
CORNERS = (0, 3, 16, 19)  # points 1, 4, 17, 20


def index(column: int, row: int) -> int:
    """The 0-based index of the point at (column, row)."""
    return column * ROWS + row


def as_grid(points: np.ndarray) -> np.ndarray:
    """Points (..., 20, C) -> (..., 5 columns, 4 rows, C)."""
    return points.reshape(*points.shape[:-2], COLUMNS, ROWS, points.shape[-1])


def flat_points() -> np.ndarray:
    """The flat patch's 20 points relative to point 11, mm: (20, 3)."""
    k = np.arange(POINTS)
    x = (k // ROWS - (COLUMNS - 1) / 2) * SPACING_MM
    y = (k % ROWS - (ROWS - 1) / 2) * SPACING_MM
    pts = np.stack([x, y, np.zeros(POINTS)], axis=1)
    return pts - pts[ORIGIN]
