"""`make bench` (jig_commissioning): camera-free jig commissioning against camera commissioning, on the twin.

Per patch (b, c, d and random arrays at severities 0.6–2.0): the reference recording of the shipped base
(its card), this patch's presses on every former (presses saturated on a channel are skipped, as the guide
skips them), the installed jig model (the candidate with the lowest left-out error); against the camera
flow on the same patch: the installed `auto` model on 510 stereo-labelled samples, and the paper's method on
170. Errors are on 1000 held-out twin samples of every family, tared with the session's flat press (jig) or
the camera session's rest (the dataset's flat samples). Presses 1, 2 and 5 per former at the jig's 1 mm / 2°
tolerance, and 3 presses at 0.5 mm / 1°, 1 mm / 2° and 2 mm / 5°.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

PRESSES = (1, 2, 5)
TOLERANCES = ((0.5, 1.0), (1.0, 2.0), (2.0, 5.0))
QUICK_RANDOM = 3  # random arrays in a quick run (beside b, c, d)
MEDIAN_RATIO_MAX = 1.2  # the target: the jig model / the camera-commissioned one, median over patches
REFERENCE_SAMPLES = (510, 170)  # the camera flow's `auto` and the paper's method are fitted on these
HELD_OUT = 1000  # twin samples of every family every model is judged on
MAIN = "jig_3x_tol_1mm_2deg"  # the targets' setting: 3 presses per former at the jig's 1 mm / 2°


def _patches(quick: bool) -> list:
    from shapesense.sim.physics.sensor_array import builtin_array, random_array

    count = QUICK_RANDOM if quick else 12
    severities = np.linspace(0.6, 2.0, count)
    return [builtin_array(k) for k in "bcd"] + [random_array(900 + i, float(s)) for i, s in enumerate(severities)]


def _jig_error(base, jig, array, presses: int, tolerance: dict, seed: int, x_counts, y) -> tuple[float, str]:
    """The installed jig model's held-out error (mm) on one patch, and which candidate it was."""
    from shapesense.calibration.jig.fit import CANDIDATES, JigFit, Presses
    from shapesense.calibration.jig.session import saturated_channels
    from shapesense.host.inference import tared_counts
    from shapesense.sim.physics.jig import press_schedule, record_presses

    schedule = press_schedule(jig, presses, np.random.default_rng(seed), tolerance)
    counts = record_presses(array, schedule, seed + 1, jig.hold_s, jig.move_s)
    keep = [i for i, c in enumerate(counts) if not saturated_channels(c)]
    fit = JigFit(base, jig, Presses(np.array([schedule[i][0].id for i in keep]), counts[keep]))
    scores = {c: np.mean(list(fit.left_out_errors(c).values())) for c in CANDIDATES}
    winner = min(scores, key=scores.get)
    fitted = fit.fit(winner, np.ones(len(keep), bool))
    x = base.norm.inputs(tared_counts(x_counts, fit.rest, base.norm.rest))
    return float(np.linalg.norm(fit.predict(fitted, x) - y, axis=-1).mean()), winner


def _camera_errors(base, data, held) -> dict:
    """The camera flow's installed (auto, 510 samples) and paper-method (170 samples) held-out errors."""
    from shapesense.models.adapt import AdaptConfig, fit, tared

    rest = data.strain_counts[data.level == 0].mean(axis=0)
    x_all = base.norm.inputs(tared(data.strain_counts, base.norm, rest))
    xt, yt = x_all[held], data.points_mm[held]
    out = {}
    for (name, method), n in zip(
        (("camera_auto_510", "auto"), ("camera_paper_170", "paper")), REFERENCE_SAMPLES, strict=True
    ):
        form, _ = fit(base, x_all[:n], data.points_mm[:n], AdaptConfig(method=method))
        pred = form.predict(xt)
        out[name] = float(np.linalg.norm(pred - yt, axis=-1).mean())
    return out


def run_benchmark(quick: bool = False) -> dict:
    """Per patch and setting: jig and camera errors; medians and the targets."""
    from shapesense.benchmarks.adaptation import cached_dataset
    from shapesense.calibration.jig.formers import Jig
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.models.base_runtime import BaseRuntime

    base, jig = BaseRuntime(SHIPPED_BASE_MODEL), Jig.load()
    rows = []
    t0 = time.perf_counter()
    for i, array in enumerate(_patches(quick)):
        data = cached_dataset(array, REFERENCE_SAMPLES[0] + HELD_OUT, 501)
        held = np.arange(REFERENCE_SAMPLES[0], REFERENCE_SAMPLES[0] + HELD_OUT)
        row = {"array": array.array_id, **_camera_errors(base, data, held)}
        x_counts, y = data.strain_counts[held], data.points_mm[held]
        for presses in PRESSES:
            error, winner = _jig_error(base, jig, array, presses, jig.tolerance, 70 + i, x_counts, y)
            row[f"jig_{presses}x"] = error
            row[f"jig_{presses}x_winner"] = winner
        for offset, rotation in TOLERANCES:
            tol = {"offset_mm": offset, "rotation_deg": rotation}
            row[f"jig_3x_tol_{offset:g}mm_{rotation:g}deg"] = _jig_error(base, jig, array, 3, tol, 80 + i, x_counts, y)[
                0
            ]
        rows.append(row)
        print(
            f"  {array.array_id}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items() if isinstance(v, float)),
            flush=True,
        )
    keys = [k for k in rows[0] if k != "array" and not k.endswith("winner")]
    medians = {k: round(statistics.median(r[k] for r in rows), 4) for k in keys}
    ratio = [r[MAIN] / r["camera_auto_510"] for r in rows]
    below_paper = all(r[MAIN] < r["camera_paper_170"] for r in rows)
    return {
        "patches": len(rows),
        "rows": rows,
        "median_mm": medians,
        "jig_to_camera_auto": {"median": round(statistics.median(ratio), 3), "worst": round(max(ratio), 3)},
        "targets": {"median_ratio_max": MEDIAN_RATIO_MAX, "below_paper_170_on_every_array": True},
        "met": {
            "median_ratio": statistics.median(ratio) <= MEDIAN_RATIO_MAX,
            "below_paper_170_on_every_array": below_paper,
        },
        "session_s": jig.session_s(),
        "formers": len(jig.formers),
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def summary(result: dict) -> str:
    """The medians and the targets."""
    m = result["median_mm"]
    lines = [f"{result['patches']} patches, {result['formers']} formers, session {result['session_s']:.0f} s:"]
    lines += [f"  {k}: {v:.3f} mm (median)" for k, v in m.items()]
    r = result["jig_to_camera_auto"]
    lines.append(
        f"  jig (3 presses, 1 mm / 2°) / camera auto: median {r['median']}, worst {r['worst']} (target ≤ 1.2);"
        f" met {result['met']}"
    )
    return "\n".join(lines)
