"""`make bench` (gauge_health): how fast the daemon's gauge health (host/gauge_health.py) flags each twin fault,
and how often it flags a healthy patch.

The twin's frames are made offline, as the virtual device makes them (DeformationSequence motion, the
array's electronics at 80 frames/s, sim/physics/gauge_faults.py), and fed to GaugeHealth in batches of one with
their own times: the daemon's path without the pty, so a 10-minute run takes about a minute. Per fault
kind and channel: the fault starts at 8 s of realistic motion; detection time is the first frame from its
start whose state for that channel is not `ok`; a flag on another channel, or before the start, is false.
"""

from __future__ import annotations

import numpy as np
from shapesense.host import protocol_constants as pc
from shapesense.host.gauge_health import GaugeHealth
from shapesense.sim.physics.gauge_faults import KINDS, FaultState, GaugeFault
from shapesense.sim.physics.motion import DeformationSequence
from shapesense.sim.physics.sensor_array import Electronics, builtin_array, gauge_strains

RATE_HZ = 80.0
FAULT_AT_S = 8.0
AFTER_S = 10.0
EXPECTED = {  # what each kind should be reported as
    "open": {"open", "intermittent"},
    "stuck": {"stuck"},
    "saturated": {"saturated"},
    "noise": {"noisy"},
    "drift": {"drifting"},
    "intermittent": {"intermittent", "open"},
    "bond_loss": {"stuck"},
}
VALUES = {"noise": 3000.0, "drift": 40_000.0, "intermittent": 3.0, "bond_loss": 0.5}


REST_S = 9.0  # the rest-then-motion runs: held flat this long
FAULT_FREE_S = 600.0  # the fault-free run (60 s in a quick run)
TARGET_NAMED_S = 1.0  # a fault is named within this of its start (host/README.md; a lost bond excepted)
CLOCK_SPREAD = 0.02  # the HX711s' conversion rates, ± (relative, 1 σ): each chip runs on its own clock


def frames(seconds: float, seed: int, faults: list[GaugeFault], array_id: str = "c", rest_s: float = 0.0):
    """(times (N,), counts (N, 6), timeout masks (N,), saturated masks (N,)) of the twin at 80 frames/s.

    Each channel's chip converts at its own rate (80/s × (1 ± 2 %)) and phase, and a frame carries its
    latest conversion: the reading is the motion at that chip's conversion time (interpolated between
    the 80/s grid), so a moving channel carries timing noise and, where a chip is slower than the frames,
    a repeated value; as on the board.
    """
    params = builtin_array(array_id)
    electronics = Electronics(params, np.random.default_rng(seed + 1))
    motion = DeformationSequence(np.random.default_rng(seed + 2), rest_s=rest_s)
    state = FaultState(faults, params.offset_counts, np.random.default_rng(seed + 3))
    n = int(seconds * RATE_HZ)
    times = np.arange(n) / RATE_HZ
    counts = np.zeros((n, 6), np.int64)
    timeouts, saturated = np.zeros(n, np.int64), np.zeros(n, np.int64)
    exact = np.array([electronics.counts(gauge_strains(motion.at(t), params)[None, :], 1 / RATE_HZ)[0] for t in times])
    rng = np.random.default_rng(seed + 5)
    rates = RATE_HZ * (1 + rng.normal(0, CLOCK_SPREAD, 6))  # (6,)
    phases = rng.uniform(0, 1 / rates)  # (6,) first conversion, s
    latest = phases + np.floor((times[:, None] - phases) * rates) / rates  # (N, 6) last conversion <= t
    position = np.clip(latest * RATE_HZ, 0, n - 1)  # on the 80/s grid
    low = np.floor(position).astype(int)
    high = np.minimum(low + 1, n - 1)
    w = position - low
    held = (1 - w) * exact[low, np.arange(6)] + w * exact[high, np.arange(6)]  # (N, 6)
    for i, t in enumerate(times):
        counts[i], timeouts[i] = state.apply(t, held[i])
        saturated[i] = sum(
            1 << c
            for c in range(6)
            if counts[i, c] in (pc.ADC_MAX_COUNTS, pc.ADC_MIN_COUNTS) and not timeouts[i] >> c & 1
        )
    return times, counts, timeouts, saturated


def replay(times, counts, timeouts, saturated, tare: np.ndarray | None) -> np.ndarray:
    """The health states (N, 6) GaugeHealth gives frame by frame."""
    health = GaugeHealth(tare=tare)
    return np.array(
        [
            health.update(counts[i : i + 1], [int(timeouts[i])], [int(saturated[i])], float(t))
            for i, t in enumerate(times)
        ]
    )


def run_benchmark(quick: bool = False) -> dict:
    """Detection time per kind and channel, false flags in the fault runs and in a long fault-free run."""
    params = builtin_array("c")
    tare = np.asarray(params.offset_counts, np.float64)
    channels = (0, 3) if quick else range(6)
    table: dict[str, dict] = {}
    false_flags = 0
    for kind in KINDS:
        row = {}
        for c in channels:
            # drifting is seen with the patch at rest: that run holds it flat (rest_s) through the fault
            rest = FAULT_AT_S + AFTER_S if kind == "drift" else 0.0
            fault = GaugeFault(kind, c, FAULT_AT_S, VALUES.get(kind))
            t, x, to, sat = frames(FAULT_AT_S + AFTER_S, 40 + c, [fault], rest_s=rest)
            states = replay(t, x, to, sat, tare)
            after = t >= FAULT_AT_S
            hits = np.flatnonzero(after & np.isin(states[:, c], list(EXPECTED[kind])))
            row[str(c)] = round(float(t[hits[0]] - FAULT_AT_S), 3) if len(hits) else None
            others = np.delete(states, c, axis=1)
            false_flags += int((states[~after] != "ok").any(axis=1).sum() + (others[after] != "ok").any(axis=1).sum())
        table[kind] = row
    clean_s = 60.0 if quick else FAULT_FREE_S
    t, x, to, sat = frames(clean_s, 7, [])
    clean = replay(t, x, to, sat, tare)
    update_us = _update_cost_us(x[:4000], tare)
    # the patch held flat, then moving (a session's start, a wearer who sits still): seeds x arrays
    after_rest = {}
    for array_id in "ac":
        for seed in range(3 if quick else 6):
            t, x2, to2, sat2 = frames(REST_S + 7.0, seed, [], array_id=array_id, rest_s=REST_S)
            states = replay(t, x2, to2, sat2, np.asarray(builtin_array(array_id).offset_counts, np.float64))
            bad = states != "ok"
            if bad.any():
                after_rest[f"{array_id}/{seed}"] = {
                    "frames": int(bad.any(axis=1).sum()),
                    "first_s_after_rest": round(float(t[np.flatnonzero(bad.any(axis=1))[0]] - REST_S), 3),
                    "states": sorted({str(v) for v in states[bad]}),
                    "channels": sorted({int(c) for c in np.argwhere(bad)[:, 1]}),
                }
    flagged = clean != "ok"
    detected = [v for row in table.values() for v in row.values()]
    return {
        "detection_s": table,
        "worst_detection_s": max((v for v in detected if v is not None), default=None),
        "missed": sum(v is None for v in detected),
        "false_flag_frames_in_fault_runs": false_flags,
        "fault_free_s": clean_s,
        "fault_free_flagged_frames": int(flagged.any(axis=1).sum()),
        "fault_free_flags_by_state": {s: int((clean == s).sum()) for s in np.unique(clean[flagged])},
        "update_us_per_frame_median": update_us,
        "rest_then_motion_runs": 2 * (3 if quick else 6),
        "rest_then_motion_flags": after_rest,
    }


def _update_cost_us(counts: np.ndarray, tare: np.ndarray) -> float:
    """Median µs of one GaugeHealth.update of one frame, as the daemon calls it (window checks included)."""
    import time

    health = GaugeHealth(tare=tare)
    times = []
    for i, row in enumerate(counts):
        start = time.perf_counter()
        health.update(row[None, :], [0], [0], i / RATE_HZ)
        times.append(time.perf_counter() - start)
    return round(float(np.median(times[400:])) * 1e6, 1)


def summary(result: dict) -> str:
    """One line per kind, then the false flags."""
    lines = ["detection time after the fault starts (s), per channel:"]
    for kind, row in result["detection_s"].items():
        lines.append(f"  {kind:13s} " + " ".join(f"{c}:{v if v is not None else 'MISSED'}" for c, v in row.items()))
    lines.append(
        f"worst {result['worst_detection_s']} s, missed {result['missed']}; named within {TARGET_NAMED_S:g} s:"
        f" {_within_target(result)}; false-flag frames in the fault runs "
        f"{result['false_flag_frames_in_fault_runs']}; fault-free {result['fault_free_s']:.0f} s: "
        f"{result['fault_free_flagged_frames']} flagged frames {result['fault_free_flags_by_state']}; "
        f"{result['update_us_per_frame_median']} µs per frame (median)"
    )
    flags = result.get("rest_then_motion_flags", {})
    lines.append(
        f"rest then motion: {len(flags)} of {result.get('rest_then_motion_runs')} fault-free runs flagged"
        + "".join(
            f"; {k}: {v['states']} on {v['channels']} from {v['first_s_after_rest']} s, {v['frames']} frames"
            for k, v in flags.items()
        )
    )
    return "\n".join(lines)


def _within_target(result: dict) -> str:
    """The kinds whose every channel was named within TARGET_NAMED_S, and the others with their worst time."""
    late = {
        kind: max((v for v in row.values() if v is not None), default=None)
        for kind, row in result["detection_s"].items()
        if any(v is None or v > TARGET_NAMED_S for v in row.values())
    }
    return "every kind" if not late else "all but " + ", ".join(f"{k} ({v} s)" for k, v in late.items())
