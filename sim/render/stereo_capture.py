"""Recordings from the twin's stereo rig: image pairs with ground truth, and side-by-side videos.

Every recording writes a truth JSON next to it (format in sim/README.md, "Stereo rig"): the rig, and per
image or frame the board's corners in the rig frame (mm) and in both images (px); for the patch also the 20
feature points relative to point 11 (mm) in the dataset's numbering.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
from shapesense.sim.physics import plate
from shapesense.sim.physics.motion import DeformationSequence
from shapesense.sim.render.renderer import (
    CALIBRATION_BOARD,
    PATCH_BOARD,
    Look,
    StereoShot,
    flat_surface,
    patch_surface,
    render_pair,
)
from shapesense.sim.render.stereo_rig import StereoRig, calibration_pose, default_rig, patch_pose
from tqdm import tqdm

VIDEO_CODECS = {"mjpg": ("MJPG", ".avi"), "ffv1": ("FFV1", ".mkv")}  # camera-like (lossy) or lossless


def _shot_truth(shot: StereoShot) -> dict:
    """The JSON-ready ground truth of one rendered pair."""
    return {
        "corners_rig_mm": shot.corners_rig_mm.round(5).tolist(),
        "corners_left_px": shot.corners_left_px.round(4).tolist(),
        "corners_right_px": shot.corners_right_px.round(4).tolist(),
    }


def _write_pair(out: Path, number: int, shot: StereoShot) -> tuple[str, str]:
    """Writes leftNN.png and rightNN.png; returns their names."""
    names = (f"left{number:02d}.png", f"right{number:02d}.png")
    cv2.imwrite(str(out / names[0]), shot.left)
    cv2.imwrite(str(out / names[1]), shot.right)
    return names


def write_calibration_views(out: Path, views: int, seed: int = 0, rig: StereoRig | None = None) -> Path:
    """Renders `views` pairs of the 9 × 6 calibration board at random poses into out/; returns the truth file."""
    rig = rig or default_rig()
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for i in range(views):
        shot = render_pair(rig, CALIBRATION_BOARD, flat_surface, calibration_pose(rng), Look.random(rng), rng)
        names = _write_pair(out, i + 1, shot)
        records.append({"left": names[0], "right": names[1], **_shot_truth(shot)})
    board = {"corners": list(CALIBRATION_BOARD.corners), "square_mm": CALIBRATION_BOARD.square_mm}
    return _write_truth(out / "truth.json", rig, board, records)


def write_patch_views(out: Path, pairs: int, seed: int = 0, rig: StereoRig | None = None) -> Path:
    """Renders `pairs` pairs of the patch under random deformations and poses into out/; returns the truth file."""
    rig = rig or default_rig()
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for i in range(pairs):
        deformation = plate.random_deformation(rng)
        shot = render_pair(rig, PATCH_BOARD, patch_surface(deformation), patch_pose(rng), Look.random(rng), rng)
        names = _write_pair(out, i + 1, shot)
        points = plate.feature_points(deformation)
        records.append(
            {
                "left": names[0],
                "right": names[1],
                "family": deformation.family,
                "level": deformation.level,
                "points_mm": points.round(5).tolist(),
                **_shot_truth(shot),
            }
        )
    return _write_truth(out / "truth.json", rig, _patch_board_json(), records)


def write_video(
    path: Path,
    seconds: float,
    fps: float = 30.0,
    motion_seed: int = 2,
    codec: str = "mjpg",
    seed: int = 0,
    rig: StereoRig | None = None,
    rest_s: float = 0.0,
    frames: range | None = None,
) -> Path:
    """A side-by-side (left | right) video of the patch following DeformationSequence(motion_seed); returns truth.

    Frame k shows the patch at t = k / fps seconds on the sequence's clock. A VirtualPatch with seed S moves
    along DeformationSequence(S + 2) on its own clock (seconds since it was created); give both the same
    `rest_s` (flat before the motion starts). `frames` renders only those frame numbers of the `seconds`
    (a part, for join_videos).
    """
    fourcc, suffix = VIDEO_CODECS[codec]
    path = Path(path).with_suffix(suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    rig = rig or default_rig()
    rng = np.random.default_rng(seed)
    motion = DeformationSequence(np.random.default_rng(motion_seed), rest_s=rest_s)
    pose, look = patch_pose(), Look()
    w, h = rig.left.size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (2 * w, h), isColor=False)
    if not writer.isOpened():
        raise OSError(f"cannot write {codec} video to {path}")
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 97)
    records = []
    try:
        numbers = frames if frames is not None else range(int(round(seconds * fps)))
        for k in tqdm(numbers, desc=f"rendering {path.name}", unit="frame", file=sys.stderr, disable=None):
            t_s = k / fps
            deformation = motion.at(t_s)
            shot = render_pair(rig, PATCH_BOARD, patch_surface(deformation), pose, look, rng)
            writer.write(np.hstack([shot.left, shot.right]))
            records.append(
                {
                    "frame": k,
                    "time_s": round(t_s, 9),
                    "family": deformation.family,
                    "points_mm": plate.feature_points(deformation).round(5).tolist(),
                    **_shot_truth(shot),
                }
            )
    finally:
        writer.release()
    extra = {"video": path.name, "fps": fps, "layout": "side-by-side: left | right", "motion_seed": motion_seed}
    return _write_truth(path.with_suffix(".json"), rig, _patch_board_json(), records, extra)


def join_videos(parts: list[Path], path: Path) -> Path:
    """One video and truth file from parts written by write_video(frames=...) in order; returns its truth."""
    docs = [json.loads(Path(part).read_text()) for part in parts]
    first = docs[0]
    fourcc = "MJPG" if first["video"].endswith(".avi") else "FFV1"
    path = Path(path).with_suffix(Path(first["video"]).suffix)
    writer = None
    try:
        for part, doc in zip(parts, docs, strict=True):
            capture = cv2.VideoCapture(str(Path(part).parent / doc["video"]))
            while True:
                ok, frame = capture.read()
                if not ok:
                    break
                grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
                if writer is None:
                    size = (grey.shape[1], grey.shape[0])
                    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), first["fps"], size, False)
                    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 97)
                writer.write(grey)
            capture.release()
    finally:
        if writer is not None:
            writer.release()
    doc = first | {"video": path.name, "records": [record for doc in docs for record in doc["records"]]}
    truth = path.with_suffix(".json")
    truth.write_text(json.dumps(doc) + "\n")
    return truth


def _patch_board_json() -> dict:
    """The patch board's description in truth files."""
    return {"corners": list(PATCH_BOARD.corners), "square_mm": PATCH_BOARD.square_mm, "feature_points": 20}


def _write_truth(path: Path, rig: StereoRig, board: dict, records: list[dict], extra: dict | None = None) -> Path:
    """Writes the truth JSON of a recording."""
    doc = {
        "format": "shapesense-stereo-truth",
        "version": 1,
        "rig": json.loads(rig.to_json()),
        "board": board,
        **(extra or {}),
        "records": records,
    }
    path.write_text(json.dumps(doc) + "\n")
    return path
