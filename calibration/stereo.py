"""Stereo rig calibration from chessboard views: each camera, then the pair with the intrinsics fixed.

Quality gates (a result failing one is refused, with the reason): at least MIN_PAIRS usable pairs, stereo
RMS reprojection error at most MAX_STEREO_RMS_PX, and the corners of all views covering at least
MIN_COVERAGE of each image (as a 10 × 10 grid of cells). The rig file (JSON) holds K1, D1, K2, D2, R, T (T
in the units of the square size), the RMS figures, coverage and the rectified epipolar error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from shapesense.calibration import rig_file
from shapesense.calibration.ground_truth import refine_corners
from shapesense.host.errors import ShapeSenseError

MIN_PAIRS = 6
MAX_STEREO_RMS_PX = 0.5
MIN_COVERAGE = 0.25
COVERAGE_GRID = 10  # image cells a side, for the coverage gate


class CalibrationRefused(ShapeSenseError, RuntimeError):  # noqa: N818 - a verdict, not a failure of the code
    """A calibration that ran but is not good enough; the message says why."""


@dataclass
class StereoCalibration:
    """The result: intrinsics, extrinsics, quality figures."""

    image_size: tuple[int, int]
    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    rms_left: float
    rms_right: float
    stereo_rms: float
    coverage_left: float
    coverage_right: float
    epipolar_error_px: float
    pairs_used: list[str] = field(default_factory=list)
    pairs_rejected: list[str] = field(default_factory=list)
    square: float = 1.0
    problems: list[str] = field(default_factory=list)  # failed quality gates (only when not strict)

    def to_json(self) -> str:
        """The rig file's contents."""
        geometry = {"K1": self.K1, "D1": self.D1, "K2": self.K2, "D2": self.D2, "R": self.R, "T": self.T}
        return json.dumps(
            rig_file.rig_document(
                self.image_size,
                geometry,
                f"chessboard square = {self.square}",
                self.stereo_rms,
                rms_left_px=self.rms_left,
                rms_right_px=self.rms_right,
                coverage_left=self.coverage_left,
                coverage_right=self.coverage_right,
                epipolar_error_px=self.epipolar_error_px,
                baseline=float(np.linalg.norm(self.T)),
                pairs_used=self.pairs_used,
                pairs_rejected=self.pairs_rejected,
                forced_despite=self.problems,
            ),
            indent=2,
        )


EARLY_PAIRS = 3  # no board in any of these first pairs: the board size is wrong (or the board is not in view)


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 1, 2) float32 of a cols × rows chessboard, or None.

    The classic detector at full resolution with `refine_corners`, the SB detector as a fallback.
    """
    ok, corners = cv2.findChessboardCorners(
        gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not ok:
        ok, corners = cv2.findChessboardCornersSB(gray, board, flags=cv2.CALIB_CB_EXHAUSTIVE)
        return corners.astype(np.float32) if ok else None
    return refine_corners(gray, corners, board[0])[0]


def guess_board(gray: np.ndarray) -> tuple[int, int] | None:
    """The inner-corner count (cols, rows) of a chessboard in the image, tried quickly over common sizes."""
    scale = min(1.0, 480.0 / max(gray.shape))
    small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else gray
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    sizes = sorted(((c, r) for c in range(3, 13) for r in range(3, c + 1)), key=lambda b: -b[0] * b[1])
    for cols, rows in sizes:  # largest first: a board's sub-grids are found too
        for board in ((cols, rows), (rows, cols)) if cols != rows else ((cols, rows),):
            if cv2.findChessboardCorners(small, board, flags=flags)[0]:
                return board
    return None


def _wrong_board(pairs: list, board: tuple[int, int]) -> str:
    """The refusal when the first pairs show no board of the given size: what they do show, if anything."""
    guess = guess_board(pairs[0][0])
    seen = f"; the first image shows a board of {guess[0]}x{guess[1]} inner corners" if guess else ""
    return (
        f"board not found in the first {len(pairs)} pairs: check --board (the inner corners, {board[0]}x{board[1]}"
        f" given, e.g. 9x6 for a board of 10 x 7 squares){seen}"
    )


def _coverage(corners: list[np.ndarray], size: tuple[int, int]) -> float:
    """Fraction of a 10 × 10 grid of image cells touched by the boards' convex hulls."""
    w, h = size
    mask = np.zeros((h, w), np.uint8)
    for c in corners:
        cv2.fillConvexPoly(mask, cv2.convexHull(c.reshape(-1, 2)).astype(np.int32), 1)
    cells = cv2.resize(mask.astype(np.float32), (COVERAGE_GRID,) * 2, interpolation=cv2.INTER_AREA)
    return float((cells > 0.05).mean())


def calibrate(
    pairs: list[tuple[np.ndarray, np.ndarray, str]], board: tuple[int, int], square: float, strict: bool = True
) -> StereoCalibration:
    """Calibrates from (left gray, right gray, name) pairs; a failed gate raises CalibrationRefused if strict."""
    cols, rows = board
    object_points = np.zeros((cols * rows, 3), np.float32)
    object_points[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    left, right, used, rejected = [], [], [], []
    size = None
    for k, (left_img, right_img, name) in enumerate(pairs):
        if k == EARLY_PAIRS and not used and len(pairs) > EARLY_PAIRS:  # refused in seconds, not after every pair
            raise CalibrationRefused(_wrong_board(pairs[:EARLY_PAIRS], board))
        size = size or (left_img.shape[1], left_img.shape[0])
        if (left_img.shape[1], left_img.shape[0]) != size or (right_img.shape[1], right_img.shape[0]) != size:
            rejected.append(f"{name}: image size differs")
            continue
        cl, cr = find_corners(left_img, board), find_corners(right_img, board)
        if cl is None or cr is None:
            rejected.append(f"{name}: board not found in the {'left' if cl is None else 'right'} view")
            continue
        left.append(cl)
        right.append(cr)
        used.append(name)
    if len(used) < MIN_PAIRS:
        missing = sum("board not found" in r for r in rejected)
        advice = (
            f"board not found in {missing} of {len(used) + len(rejected)} pairs: check --board "
            f"(the inner corners, {cols}x{rows} given, e.g. 9x6 for a board of 10 x 7 squares)"
            if missing
            else "--force writes the rig anyway"
        )
        raise CalibrationRefused(
            f"only {len(used)} usable pairs (at least {MIN_PAIRS} needed): {advice}; rejected: {rejected[:5]}"
            + (f" and {len(rejected) - 5} more" if len(rejected) > 5 else "")
        )
    obj = [object_points] * len(used)
    rms_l, k1, d1, _, _ = cv2.calibrateCamera(obj, left, size, None, None)
    rms_r, k2, d2, _, _ = cv2.calibrateCamera(obj, right, size, None, None)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
    stereo_rms, k1, d1, k2, d2, rot, trans, _, _ = cv2.stereoCalibrate(
        obj, left, right, k1, d1, k2, d2, size, criteria=criteria, flags=cv2.CALIB_FIX_INTRINSIC
    )
    result = StereoCalibration(
        size,
        k1,
        d1,
        k2,
        d2,
        rot,
        trans,
        float(rms_l),
        float(rms_r),
        float(stereo_rms),
        _coverage(left, size),
        _coverage(right, size),
        0.0,
        used,
        rejected,
        square,
    )
    result.epipolar_error_px = rectified_epipolar_error(result, left, right)
    problems = []
    if result.stereo_rms > MAX_STEREO_RMS_PX:
        problems.append(f"stereo RMS {result.stereo_rms:.3f} px exceeds {MAX_STEREO_RMS_PX} px")
    if min(result.coverage_left, result.coverage_right) < MIN_COVERAGE:
        problems.append(
            f"the views cover only {100 * min(result.coverage_left, result.coverage_right):.0f} % of "
            f"the image (at least {100 * MIN_COVERAGE:.0f} %): move the board into the corners"
        )
    if problems and strict:
        raise CalibrationRefused("; ".join(problems))
    result.problems = problems
    return result


def rectified_epipolar_error(cal: StereoCalibration, left: list[np.ndarray], right: list[np.ndarray]) -> float:
    """Mean |y_left − y_right| (px) of the corners after rectification: 0 for a perfect rig."""
    r1, r2, p1, p2, _, _, _ = cv2.stereoRectify(cal.K1, cal.D1, cal.K2, cal.D2, cal.image_size, cal.R, cal.T)
    errors = []
    for cl, cr in zip(left, right, strict=True):
        yl = cv2.undistortPoints(cl, cal.K1, cal.D1, R=r1, P=p1).reshape(-1, 2)[:, 1]
        yr = cv2.undistortPoints(cr, cal.K2, cal.D2, R=r2, P=p2).reshape(-1, 2)[:, 1]
        errors.append(np.abs(yl - yr))
    return float(np.concatenate(errors).mean())


def load_pairs(left: list[Path], right: list[Path]) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Reads image pairs as grayscale (ValueError naming a file that cannot be read)."""
    if len(left) != len(right):
        raise ValueError(f"{len(left)} left images but {len(right)} right images")
    pairs = []
    for lp, rp in zip(left, right, strict=True):
        li, ri = cv2.imread(str(lp), cv2.IMREAD_GRAYSCALE), cv2.imread(str(rp), cv2.IMREAD_GRAYSCALE)
        for path, image in ((lp, li), (rp, ri)):
            if image is None:
                raise ValueError(f"cannot read image {path}")
        pairs.append((li, ri, Path(lp).name))
    return pairs


def load_video_pairs(video: Path, every: int = 15) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Pairs from a side-by-side stereo video (left | right in one frame), every `every`-th frame."""
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise ValueError(f"cannot open video {video}")
    pairs, index = [], 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        if index % every == 0:
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            half = gray.shape[1] // 2
            pairs.append((gray[:, :half].copy(), gray[:, half:].copy(), f"frame{index}"))
        index += 1
    return pairs
