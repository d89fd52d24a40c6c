"""`make bench` (labelling): can collection label a 30 fps stereo camera's every second frame (15 pairs/s)?

The twin renders the patch (random placement and lighting) moving along a DeformationSequence, one stereo
pair every 1/15 s, each view JPEG-encoded at quality 97 (what an MJPG camera delivers). Measured, on this
machine's cores:
- `labelling`: decode both views, detect, number and triangulate (`ground_truth.measure`), label in the
  patch frame; per-pair times (median → pairs/s) and the labels' error against the renderer's truth;
- `collect_loop`: the whole `collect()` loop on the same frames (the rest check, motion and pairing with an
  80 Hz strain log), pairs/s over the run;
- `exhaustive`: the exhaustive SB detector alone on a few of the pairs, the baseline the fast path replaced.
Targets (issue 16): ≥ 15 pairs/s at a mean label error ≤ 0.2 mm.
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from shapesense.calibration import ground_truth as gt
from shapesense.calibration.camera_sources import CameraFrame
from shapesense.calibration.collect import Session, collect
from shapesense.calibration.sample_rules import BLUR_SPEED_MM_S
from shapesense.calibration.strain_recorder import StrainLog
from shapesense.sim.physics import plate
from shapesense.sim.physics.motion import DeformationSequence
from shapesense.sim.physics.sensor_array import Electronics, builtin_array, gauge_strains
from shapesense.sim.render.renderer import PATCH_BOARD, Look, patch_surface, render_pair
from shapesense.sim.render.stereo_rig import default_rig, patch_pose

PAIRS_PER_S = 15.0  # every second frame of a 30 fps camera
STRAIN_HZ = 80.0
TARGET_PAIRS_PER_S = 15.0
TARGET_ERROR_MM = 0.2


def render_session(pairs: int, seed: int = 0) -> tuple[list[tuple[bytes, bytes]], np.ndarray, StrainLog]:
    """JPEG pairs at t = k / 15 s, their true labels (pairs, 20, 3) mm, and the 80 Hz strain log of the motion."""
    rig, rng = default_rig(), np.random.default_rng(seed)
    motion = DeformationSequence(np.random.default_rng(seed + 2), rest_s=0.5)
    pose, look = patch_pose(rng), Look.random(rng)  # one placement and one lighting per session
    end_s = pairs / PAIRS_PER_S
    strain_times = np.arange(0.0, end_s + 0.1, 1 / STRAIN_HZ)
    frame_times = np.arange(pairs) / PAIRS_PER_S
    strain_set, frame_set = set(strain_times.tolist()), set(frame_times.tolist())
    encoded, truth, strains = [], [], []
    for t in sorted(strain_set | frame_set):  # one pass: the sequence never goes back in time
        deformation = motion.at(t)
        if t in strain_set:
            strains.append(gauge_strains(deformation, builtin_array("c")))
        if t in frame_set:
            shot = render_pair(rig, PATCH_BOARD, patch_surface(deformation), pose, look, rng)
            quality = [cv2.IMWRITE_JPEG_QUALITY, 97]
            encoded.append(tuple(cv2.imencode(".jpg", view, quality)[1].tobytes() for view in (shot.left, shot.right)))
            truth.append(plate.feature_points(deformation))
    counts = Electronics(builtin_array("c"), rng).counts(np.array(strains), 1 / STRAIN_HZ)
    n = len(strain_times)
    log = StrainLog(strain_times, counts, np.arange(n), np.ones(n, bool), strain_times, strain_times, "bench", 0.0)
    return encoded, np.array(truth), log


def _decode(pair: tuple[bytes, bytes]) -> tuple[np.ndarray, np.ndarray]:
    return tuple(cv2.imdecode(np.frombuffer(view, np.uint8), cv2.IMREAD_GRAYSCALE) for view in pair)


def time_labelling(encoded: list, truth: np.ndarray) -> dict:
    """Per-pair decode + label times and label errors against the truth."""
    geometry = _geometry()
    times, errors, rotation, paths = [], [], None, {"classic": 0, "sb": 0, "exhaustive": 0, "none": 0}
    for pair, points in zip(encoded, truth, strict=True):
        start = time.perf_counter()
        left, right = _decode(pair)
        measured = gt.measure(geometry, left, right)
        if measured is not None:
            rotation = gt.rest_frame(measured) if rotation is None else rotation
            labels = gt.to_patch_frame(measured, rotation)
        times.append(time.perf_counter() - start)
        for view in (left, right):
            paths[gt.locate_corners(view)[1]] += 1  # which path labelled it (outside the timing)
        errors.append(np.nan if measured is None else float(np.linalg.norm(labels - points, axis=1).mean()))
    median = statistics.median(times)
    return {
        "pairs": len(times),
        "median_pair_ms": round(1e3 * median, 2),
        "pairs_per_s": round(1 / median, 1),
        "mean_error_mm": round(float(np.nanmean(errors)), 4),
        "max_error_mm": round(float(np.nanmax(errors)), 4),
        "unlabelled": int(np.isnan(errors).sum()),
        "views_by_path": paths,
    }


def time_collect_loop(encoded: list, log: StrainLog) -> dict:
    """The whole collect() loop over the pairs (every one used), pairs/s over the run."""
    frames = (CameraFrame(k / PAIRS_PER_S, *_decode(pair), f"pair{k}") for k, pair in enumerate(encoded))
    with tempfile.TemporaryDirectory() as tmp:
        session = Session.open(Path(tmp))
        start = time.perf_counter()
        collect(frames, log, _geometry(), session, target=len(encoded), every=1, max_speed_mm_s=BLUR_SPEED_MM_S)
        seconds = time.perf_counter() - start
    return {"pairs": len(encoded), "samples": len(session.counts), "pairs_per_s": round(len(encoded) / seconds, 1)}


def time_exhaustive(encoded: list, pairs: int) -> dict:
    """The exhaustive SB detector alone (both views) on the first `pairs` pairs."""
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    times = []
    for pair in encoded[:pairs]:
        left, right = _decode(pair)
        start = time.perf_counter()
        for view in (left, right):
            cv2.findChessboardCornersSB(view, gt.PATTERN, flags=flags)
        times.append(time.perf_counter() - start)
    return {"pairs": len(times), "pairs_per_s": round(1 / statistics.median(times), 2)}


def _geometry() -> gt.RigGeometry:
    rig = default_rig()
    return gt.RigGeometry(rig.left.K, rig.left.dist, rig.right.K, rig.right.dist, rig.right.R, rig.right.T)


def run_benchmark(quick: bool = False) -> dict:
    """Labelling speed and accuracy, the collect loop, the exhaustive baseline; all in one run."""
    encoded, truth, log = render_session(12 if quick else 60)
    labelling = time_labelling(encoded, truth)
    loop = time_collect_loop(encoded, log)
    exhaustive = time_exhaustive(encoded, 2 if quick else 5)
    return {
        "image_size": list(default_rig().left.size),
        "cv2_threads": cv2.getNumThreads(),
        "labelling": labelling,
        "collect_loop": loop,
        "exhaustive": exhaustive,
        "speedup_over_exhaustive": round(labelling["pairs_per_s"] / exhaustive["pairs_per_s"], 1),
        "targets": {"pairs_per_s": TARGET_PAIRS_PER_S, "mean_error_mm": TARGET_ERROR_MM},
        "met": labelling["pairs_per_s"] >= TARGET_PAIRS_PER_S
        and loop["pairs_per_s"] >= TARGET_PAIRS_PER_S
        and labelling["mean_error_mm"] <= TARGET_ERROR_MM,
    }


def summary(result: dict) -> str:
    """Pairs/s and error against the targets, and the baseline."""
    lab, loop, ex = result["labelling"], result["collect_loop"], result["exhaustive"]
    return (
        f"labelling {lab['pairs_per_s']} pairs/s (median {lab['median_pair_ms']} ms a pair, {lab['pairs']} pairs of"
        f" {result['image_size'][0]}x{result['image_size'][1]}), label error mean {lab['mean_error_mm']} mm, max"
        f" {lab['max_error_mm']} mm; collect loop {loop['pairs_per_s']} pairs/s; exhaustive detector"
        f" {ex['pairs_per_s']} pairs/s ({result['speedup_over_exhaustive']}x slower); target >= 15 pairs/s at"
        f" <= 0.2 mm: {'met' if result['met'] else 'MISSED'}\n" + json.dumps(lab["views_by_path"])
    )
