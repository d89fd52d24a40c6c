"""`make bench` (camera_session): what a camera session's size and its motion rule make of what it delivers.

A session bent by the rehearsal technician (sim/physics/camera_technician.py), seen at the camera's 15 used
frames a second without waiting for real time: each frame's strain from the twin's gauges and ADCs, its
labels the shape's own points (the labelling's error, ~0.02 mm, is left out). Every frame goes through the
collection's own sample rules (calibration/collect.py `Session`: saturated and moving frames rejected, the
flattest sample the tare, flat shapes kept uncounted, duplicates rejected) until the session holds its
distinct samples; then commissioning's own adapt step on it (auto, whole time blocks held out) and the
installed model on 1000 independent twin samples of every family and level, against auto on 170
independent samples of the same patch. Per random patch (seeds 950+, none of the commissioning
benchmark's), the variants in VARIANTS: the session's size and the speed above which a frame is `motion`.
The figures behind `--samples` and the motion rule (calibration/DECISIONS.md).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from shapesense.calibration.sample_rules import BLUR_SPEED_MM_S, HOLD_SPEED_MM_S

PATCHES = ((950, 0.8), (951, 1.2), (952, 1.6), (953, 2.0), (954, 1.0), (955, 1.4))
VARIANTS = {  # name: (distinct samples, the speed above which a frame is rejected as `motion`, mm/s)
    "1000 at any speed": (1000, BLUR_SPEED_MM_S),
    "1000 held still": (1000, HOLD_SPEED_MM_S),
    "1500 held still (the default)": (1500, HOLD_SPEED_MM_S),
    "2400 held still": (2400, HOLD_SPEED_MM_S),
}
FPS_USED = 15.0  # every second frame of a 30 fps camera
REFERENCE_SAMPLES = 170
LIMIT_S = 1200.0


def session_frames(params, seed: int, seconds: float):
    """The technician's session at the camera's used frames: host times (T,), counts (T, 6), points (T, 20, 3)."""
    from shapesense.sim.physics import plate
    from shapesense.sim.physics.camera_technician import CameraTechnician
    from shapesense.sim.physics.sensor_array import Electronics, gauge_strains

    technician = CameraTechnician(seed)
    electronics = Electronics(params, np.random.default_rng(seed + 1))
    times = np.arange(technician.rest_s, seconds, 1 / FPS_USED)  # (T,) s, after the rest hold
    shapes = [technician.at(t) for t in times]
    counts = electronics.counts(np.array([gauge_strains(d, params) for d in shapes]), 1 / FPS_USED)  # (T, 6)
    points = np.array([plate.feature_points(d) for d in shapes])  # (T, 20, 3) mm
    return times, counts, points


def collected(frames, target: int, max_speed_mm_s: float, folder: Path):
    """The session the collection's rules keep from the frames until `target` distinct samples, rejecting
    frames that moved faster than max_speed_mm_s since the previous one (collect.py's `motion` rule)."""
    from shapesense.calibration.collect import Session
    from shapesense.calibration.sample_rules import REST_FLAT_MM
    from shapesense.host import protocol_constants as pc

    session, previous = Session.open(folder), None
    for t, counts, points in zip(*frames, strict=True):
        if session.distinct >= target:
            break
        moved = None if previous is None else np.linalg.norm(points - previous, axis=1).max() * FPS_USED
        previous = points
        if moved is not None and moved > max_speed_mm_s:
            continue
        if np.any((counts >= pc.ADC_MAX_COUNTS) | (counts <= pc.ADC_MIN_COUNTS)):
            continue  # a saturated reading is not a good strain sample: collect rejects the frame (`gap`)
        flatness = float(np.abs(points[:, 2]).max())
        if flatness < min(REST_FLAT_MM, session.rest_flatness_mm):  # the flattest sample is the tare, as collect's
            session.rest_counts, session.rest_flatness_mm = np.asarray(counts, np.float64), flatness
        if not session.is_duplicate(counts):
            session.add(counts, points, float(t))
    return session


def run_patch(params, seed: int, test, reference_mm: float, tmp: Path) -> dict:
    """Every variant on one patch: its ratio to auto on 170, the session's length and samples."""
    from shapesense.benchmarks.commissioning import installed_error
    from shapesense.calibration.commission import adapt_session
    from shapesense.host.registry import SHIPPED_BASE_MODEL

    frames = session_frames(params, seed, LIMIT_S)
    row = {"array": params.array_id, "adapt_170_mm": round(reference_mm, 4), "variants": {}}
    for name, (target, speed) in VARIANTS.items():
        folder = tmp / name.replace(" ", "_").replace("/", "_")
        session = collected(frames, target, speed, folder)
        adapt_session(session.dataset(), SHIPPED_BASE_MODEL, folder / "model", session.rest_counts)
        installed = installed_error(folder / "model", test)
        row["variants"][name] = {
            "installed_mm": round(installed, 4),
            "over_adapt_170": round(installed / reference_mm, 3),
            "session_s": round(session.times[-1], 1),
            "samples": len(session.counts),
        }
    return row


def run_benchmark(quick: bool = False) -> dict:
    """Every patch (two in a quick run) through every variant; medians per variant."""
    from shapesense.benchmarks.adaptation import cached_dataset
    from shapesense.benchmarks.commissioning import installed_error
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.models.adapt import AdaptConfig, adapt_and_save
    from shapesense.sim.physics.sensor_array import random_array

    rows = []
    for array_seed, severity in PATCHES[:2] if quick else PATCHES:
        params = random_array(array_seed, severity)
        test = cached_dataset(params, 1000, 17000 + array_seed)
        with tempfile.TemporaryDirectory() as name:
            tmp = Path(name)
            reference = cached_dataset(params, REFERENCE_SAMPLES, 18000 + array_seed)
            adapt_and_save(SHIPPED_BASE_MODEL, reference, tmp / "reference", AdaptConfig(use_all=True))
            rows.append(run_patch(params, 300 + array_seed, test, installed_error(tmp / "reference", test), tmp))
        print(f"   {rows[-1]['array']}: " + "; ".join(_cell(k, v) for k, v in rows[-1]["variants"].items()), flush=True)
    variants = list(rows[0]["variants"])
    medians = {
        v: {
            "over_adapt_170": round(float(np.median([r["variants"][v]["over_adapt_170"] for r in rows])), 3),
            "session_s": round(float(np.median([r["variants"][v]["session_s"] for r in rows])), 1),
        }
        for v in variants
    }
    return {"quick": quick, "rows": rows, "medians": medians}


def _cell(name: str, v: dict) -> str:
    return f"{name} {v['over_adapt_170']}× ({v['session_s']:.0f} s, {v['samples']} samples)"


def summary(result: dict) -> str:
    """Per variant: the median ratio to auto on 170 independent samples, and the median session length."""
    return "\n".join(
        f"{name}: median {m['over_adapt_170']}× adapt on {REFERENCE_SAMPLES}, session {m['session_s']} s"
        for name, m in result["medians"].items()
    )
