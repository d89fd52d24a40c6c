"""Ground truth from the stereo rig: the patch's 20 feature points in 3-D, in the patch-fixed frame.

Detection (`locate_corners`), fast enough for a 30 fps camera's every second frame: the classic detector on
a quarter-size copy finds the 5 × 4 inner corners (the SB detector on a third-size copy where it cannot),
`cornerSubPix` refines them on the full image (~5 ms a view at 1280 × 720 here). Corners that slide in
refinement or break the grid's smoothness are not trusted; then `findChessboardCornersSB` (EXHAUSTIVE |
ACCURACY, ~0.9 s a view) on the full image takes over. Measured on the twin's renders (`shapesense bench
--only labelling`): labels within 0.02 mm of the renderer's truth by the fast path, 0.01 mm by the exhaustive
one. Numbering: OpenCV's order may be mirrored or rotated by 180°. Mirroring is undone by handedness (the
face is seen from the front, so the board's x then y axes turn anticlockwise in the image, y up); the
rotation by colour: the checker has 6 × 5 squares, so the end square beyond point 1 is light and the one
beyond point 20 dark. The corners are then renumbered to the dataset's order (column by column, 4 per
column; point 11 the origin).

Frame (documented in calibration/README.md): at rest the patch is flat; the rotation that best maps the
flat design grid (x along the 65 mm side, y along the 53 mm side, z out of the checker face) onto the
triangulated rest points (Kabsch) defines the patch frame. Every later sample is expressed as
R_rest^T (X − X_11): relative to point 11, in that frame, so the camera's placement does not leak in.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from shapesense.calibration import rig_file
from shapesense.host import point_grid
from shapesense.host.point_grid import ORIGIN

PATTERN = (5, 4)  # inner corners: 5 along the 65 mm side, 4 along the 53 mm side


def design_points() -> np.ndarray:
    """The flat patch's 20 points in the dataset numbering, relative to point 11 (mm): (20, 3)."""
    return point_grid.flat_points()


def _opencv_to_dataset() -> np.ndarray:
    """For dataset point k (column k // 4, row k % 4), its index in OpenCV's row-major order."""
    k = np.arange(20)
    return (k % 4) * PATTERN[0] + k // 4


# The fast path's rough passes: (detector, width of the scaled-down copy it runs on). Measured on 32 views of
# the twin's renders under random lighting at 1280 x 720: the classic detector at 320 px wide found 30 with
# corners that refine cleanly (median 3.4 ms), the SB one at ~427 px all 32 (33 ms); at 640 px the classic
# one found only 24 and sometimes took 90 ms.
ROUGH_PASSES = (("classic", 320), ("sb", 427))
SUBPIX_HALF_WINDOW_PX = (3, 11)  # cornerSubPix's half window, a quarter of the corner spacing within these
SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


def locate_corners(gray: np.ndarray, pattern: tuple[int, int] = PATTERN) -> tuple[np.ndarray | None, str]:
    """Inner corners (N, 1, 2) float32 px in OpenCV's order, and the path that found them: `classic` or
    `sb` (the fast path's rough passes), `exhaustive`, or `none` (then None)."""
    for detector, width in ROUGH_PASSES:
        corners = _fast_corners(gray, pattern, detector, max(1, int(round(gray.shape[1] / width))))
        if corners is not None:
            return corners, detector
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=flags)
    return (corners.astype(np.float32), "exhaustive") if ok else (None, "none")


def _fast_corners(gray: np.ndarray, pattern: tuple[int, int], detector: str, scale: int) -> np.ndarray | None:
    """One rough pass on a copy scaled down by `scale`, refined at full resolution; None if not found or unsure."""
    small = cv2.resize(gray, None, fx=1 / scale, fy=1 / scale, interpolation=cv2.INTER_AREA) if scale > 1 else gray
    if detector == "classic":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        ok, rough = cv2.findChessboardCorners(small, pattern, flags=flags)
    else:
        ok, rough = cv2.findChessboardCornersSB(small, pattern)
    if not ok:
        return None
    rough = ((rough.reshape(-1, 1, 2) + 0.5) * scale - 0.5).astype(np.float32)  # (N, 1, 2) full-size pixels
    refined, half = refine_corners(gray, rough, pattern[0])
    slid = np.linalg.norm(refined - rough, axis=-1).max() > max(0.5 * half, 1.5 * scale)
    if slid or not grid_is_smooth(refined, pattern):  # a corner is not the one the rough pass saw
        return None
    return refined


def grid_is_smooth(corners: np.ndarray, pattern: tuple[int, int], tolerance: float = 0.2) -> bool:
    """Whether every corner lies near the line through its neighbours along rows and columns (second differences
    under `tolerance` × the corner spacing): a corner placed on clutter breaks it; a bent patch does not (on
    400 random shapes and placements of the twin the largest was 0.25, the 99th percentile 0.12)."""
    grid = corners.reshape(pattern[1], pattern[0], 2).astype(np.float64)
    spacing = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=-1)))
    second = [np.linalg.norm(np.diff(grid, n=2, axis=a), axis=-1) for a in (0, 1) if grid.shape[a] >= 3]
    return all(float(d.max()) < tolerance * spacing for d in second)


def refine_corners(gray: np.ndarray, corners: np.ndarray, cols: int) -> tuple[np.ndarray, int]:
    """cornerSubPix on corners (N, 1, 2) of a board `cols` corners wide, with a search window a quarter of the
    corner spacing each side (at most 11 px: on the OpenCV sample pairs a 23 px window gave a stereo RMS of
    0.45 px, 15 px gave 0.20 px); returns the refined corners and the half window."""
    grid = corners.reshape(-1, cols, 2)
    spacing = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=-1)))  # px between neighbours
    half = int(np.clip(0.25 * spacing, *SUBPIX_HALF_WINDOW_PX))  # the search window must not reach the next corner
    return cv2.cornerSubPix(gray, corners.astype(np.float32), (half, half), (-1, -1), SUBPIX), half


def detect_patch(gray: np.ndarray) -> np.ndarray | None:
    """The 20 feature points in one view (dataset numbering), pixels (20, 2); None when not found."""
    corners, _ = locate_corners(gray)
    if corners is None:
        return None
    grid = corners.reshape(PATTERN[1], PATTERN[0], 2).astype(np.float64)
    along_row, along_col = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
    if along_row[0] * along_col[1] - along_row[1] * along_col[0] > 0:
        grid = grid[::-1]  # mirrored numbering: seen from the front, x then y turn clockwise in the image
    if _outer_square_is_dark(gray, grid):
        grid = grid[::-1, ::-1]  # rotated by 180°: start from the corner next to the light end square
    return grid.reshape(-1, 2)[_opencv_to_dataset()]


def _outer_square_is_dark(gray: np.ndarray, grid: np.ndarray) -> bool:
    """Whether the end square diagonally beyond grid[0, 0] is darker than the one beyond grid[-1, -1]."""

    def beyond(corner, along_row, along_col) -> float:
        centre = corner + 0.5 * (corner - along_row) + 0.5 * (corner - along_col)
        x, y = int(round(centre[0])), int(round(centre[1]))
        h, w = gray.shape
        if not (2 <= x < w - 2 and 2 <= y < h - 2):
            return float("nan")
        return float(gray[y - 2 : y + 3, x - 2 : x + 3].mean())

    first = beyond(grid[0, 0], grid[0, 1], grid[1, 0])
    last = beyond(grid[-1, -1], grid[-1, -2], grid[-2, -1])
    return bool(first < last)


@dataclass
class RigGeometry:
    """What triangulation needs from rig.json."""

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray

    @staticmethod
    def from_json(d: dict) -> RigGeometry:
        """From a rig file's (or a truth file's rig) dictionary."""
        return RigGeometry(*rig_file.geometry(d))


def triangulate(rig: RigGeometry, left_px: np.ndarray, right_px: np.ndarray) -> np.ndarray:
    """3-D points in the rig (left camera) frame from matching pixels (N, 2) in both views: (N, 3)."""
    left = cv2.undistortPoints(left_px.reshape(-1, 1, 2), rig.K1, rig.D1).reshape(-1, 2)
    right = cv2.undistortPoints(right_px.reshape(-1, 1, 2), rig.K2, rig.D2).reshape(-1, 2)
    p_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    p_right = np.hstack([rig.R, rig.T.reshape(3, 1)])
    homogeneous = cv2.triangulatePoints(p_left, p_right, left.T, right.T)
    return (homogeneous[:3] / homogeneous[3]).T


def rest_frame(points_rig: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) from the patch frame to the rig frame, fitted (Kabsch) to the flat rest points."""
    observed = points_rig - points_rig[ORIGIN]
    design = design_points()
    u, _, vt = np.linalg.svd(design.T @ observed)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def to_patch_frame(points_rig: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Rig-frame points (20, 3) as dataset labels: relative to point 11, in the rest frame (mm)."""
    return (points_rig - points_rig[ORIGIN]) @ rotation


def measure(rig: RigGeometry, left: np.ndarray, right: np.ndarray) -> np.ndarray | None:
    """Rig-frame 3-D feature points (20, 3) of one stereo pair, or None when either view fails."""
    lp, rp = detect_patch(left), detect_patch(right)
    if lp is None or rp is None:
        return None
    return triangulate(rig, lp, rp)
