"""Where commissioning's stereo frames come from; every source yields CameraFrame with a host time.

- a side-by-side USB stereo camera (one frame holds left | right, as the paper's dual-1080p camera);
- two separate cameras, grabbed together (grab both, then decode both, so the pair is close in time);
- a recorded side-by-side video, frame k at start + k / fps (or given per-frame times);
- a folder of image pairs (left*.png / right*.png, sorted by name), with an optional times.json
  ({"name": host time in s}) or else start + k / fps.
Host times are on the monotonic clock, the one the strain recorder's clock sync maps MCU time onto.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass
class CameraFrame:
    """One stereo frame: host time (s, monotonic clock), left and right grey images, a name; or, from a source
    that labels its frames itself (measured=True, the twin's rig), the rig-frame points (20, 3) mm or None."""

    time_s: float
    left: np.ndarray | None
    right: np.ndarray | None
    name: str
    points: np.ndarray | None = None
    measured: bool = False


def side_by_side_video(
    path: Path, start_host_s: float, times_s: list[float] | None = None, after_s: float | None = None
) -> Iterator[CameraFrame]:
    """Frames of a side-by-side video; frame k at start + times[k] (or k / fps). With `after_s` (a resumed
    session's last sample time) it seeks straight to the first frame after it instead of decoding from 0."""
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ValueError(f"cannot open video {path}")
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    k = 0 if after_s is None else first_frame_after(after_s - start_host_s, fps, times_s)
    if k and not capture.set(cv2.CAP_PROP_POS_FRAMES, k):
        for _ in range(k):  # a container that cannot seek: skip by grabbing, no decoding
            if not capture.grab():
                return
    while True:
        ok, frame = capture.read()
        if not ok:
            return
        gray = _gray(frame)
        half = gray.shape[1] // 2
        t = times_s[k] if times_s is not None and k < len(times_s) else k / fps
        yield CameraFrame(start_host_s + t, gray[:, :half], gray[:, half:], f"frame{k}")
        k += 1


def first_frame_after(t_s: float, fps: float, times_s: list[float] | None = None) -> int:
    """Index of the first frame later than t_s on the video's own clock (frame k at times[k] or k / fps)."""
    if times_s is not None:
        return int(np.searchsorted(np.asarray(times_s), t_s, side="right"))
    return max(0, int(np.floor(t_s * fps + 1e-9)) + 1)


def live_camera(index: int) -> Iterator[CameraFrame]:
    """A side-by-side USB stereo camera (one frame holds left | right), timestamped at capture."""
    capture = cv2.VideoCapture(index)
    if not capture.isOpened():
        raise ValueError(f"cannot open camera {index}")
    k = 0
    while True:
        if not capture.grab():  # returns once the frame is captured: stamp it before decoding
            return
        stamp = time.monotonic()
        ok, frame = capture.retrieve()
        if not ok:
            return
        gray = _gray(frame)
        half = gray.shape[1] // 2
        yield CameraFrame(stamp, gray[:, :half], gray[:, half:], f"live{k}")
        k += 1


def two_cameras(left_index: int, right_index: int) -> Iterator[CameraFrame]:
    """Two separate USB cameras, grabbed back to back, timestamped at the grab."""
    left, right = cv2.VideoCapture(left_index), cv2.VideoCapture(right_index)
    for index, capture in ((left_index, left), (right_index, right)):
        if not capture.isOpened():
            raise ValueError(f"cannot open camera {index}")
    k = 0
    while True:
        if not left.grab():
            return
        t_left = time.monotonic()
        if not right.grab():
            return
        stamp = 0.5 * (t_left + time.monotonic())  # the pair's time: between the two grabs
        ok_l, frame_l = left.retrieve()
        ok_r, frame_r = right.retrieve()
        if not (ok_l and ok_r):
            return
        yield CameraFrame(stamp, _gray(frame_l), _gray(frame_r), f"pair{k}")
        k += 1


def image_folder(
    folder: Path, start_host_s: float = 0.0, fps: float = 30.0, after_s: float | None = None
) -> Iterator[CameraFrame]:
    """Pairs left*/right* from a folder, in name order; times from times.json or start + k / fps. Pairs at
    or before `after_s` (a resumed session's last sample time) are skipped unread."""
    folder = Path(folder)
    lefts = sorted(p for p in folder.iterdir() if p.name.startswith("left") and p.suffix in _IMAGE_SUFFIXES)
    rights = sorted(p for p in folder.iterdir() if p.name.startswith("right") and p.suffix in _IMAGE_SUFFIXES)
    if not lefts or len(lefts) != len(rights):
        raise ValueError(f"{folder}: needs as many left* as right* images ({len(lefts)} and {len(rights)} found)")
    times_file = folder / "times.json"
    times = json.loads(times_file.read_text()) if times_file.exists() else {}
    for k, (lp, rp) in enumerate(zip(lefts, rights, strict=True)):
        t = float(times[lp.stem]) if lp.stem in times else start_host_s + k / fps
        if after_s is not None and t <= after_s:
            continue
        left, right = cv2.imread(str(lp), cv2.IMREAD_GRAYSCALE), cv2.imread(str(rp), cv2.IMREAD_GRAYSCALE)
        if left is None or right is None:
            raise ValueError(f"cannot read the pair {lp.name} / {rp.name}")
        yield CameraFrame(t, left, right, lp.stem)


_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def _gray(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
