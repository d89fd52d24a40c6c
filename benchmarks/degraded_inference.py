"""`make bench` (degraded_inference): shape error with one or two gauges left out, through the daemon's path.

Per patch: the model the daemon would serve (the shipped base on its own array a; an `auto`-adapted model,
510 samples with their rest reading, on b, c, d and random arrays), 1500 held-out twin samples run as the
daemon runs them (host/inference.py normalise, host/imputation.py fill for the left-out channels,
onnxruntime). Reported for every single gauge and every pair: the mean point distance, its ratio to the
six-gauge error of the same model, and the sceptic's fill (the channel's training mean, i.e. "assume it
reads its average") for comparison. Target (issue 17): one gauge left out ≤ 2× the six-gauge error.
"""

from __future__ import annotations

import itertools
import tempfile
from pathlib import Path

import numpy as np
from shapesense.benchmarks.adaptation import cached_dataset
from shapesense.host import protocol_constants as pc
from shapesense.host.imputation import InputImputer
from shapesense.host.inference import load_model
from shapesense.host.registry import SHIPPED_BASE_MODEL

TARGET_ONE_RATIO = 2.0  # one gauge out: at most this times the six-gauge error, every patch and gauge

ADAPT_SAMPLES = 510
HELD_OUT = 1500


def _err(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(pred - truth, axis=-1).mean())


def _served_model(params, data, workdir: Path):
    """(the model the daemon would serve for this patch, its tare, the held-out samples)."""
    from shapesense.models.adapt import AdaptConfig, adapt_and_save

    held_out = data.subset(np.arange(ADAPT_SAMPLES, len(data)))
    if params.array_id == "a":
        return load_model(SHIPPED_BASE_MODEL), None, held_out
    first = data.subset(np.arange(ADAPT_SAMPLES))
    rest = data.strain_counts[data.level == 0].mean(0)  # the patch's flat reading (commissioning's rest capture)
    out = workdir / params.array_id
    adapt_and_save(SHIPPED_BASE_MODEL, first, out, AdaptConfig(use_all=True), rest_counts=rest)
    model = load_model(out)
    return model, model.card_tare, held_out


def patch_table(params, workdir: Path) -> dict:
    """Errors of one patch's served model with every single gauge and every pair left out."""
    data = cached_dataset(params, ADAPT_SAMPLES + HELD_OUT, 701)
    model, tare, test = _served_model(params, data, workdir)
    inputs = model.normalise(test.strain_counts, tare)  # (B, 6)
    six = _err(model.predict(inputs), test.points_mm)
    imputer = model.imputer
    row = {"array_id": params.array_id, "model_id": model.model_id, "six_mm": round(six, 4), "one": {}, "two": {}}
    for missing in [(k,) for k in range(6)] + list(itertools.combinations(range(6), 2)):
        used = tuple(c not in missing for c in range(6))
        filled = imputer.fill(inputs, used)
        mean_fill = inputs.copy()
        mean_fill[:, list(missing)] = np.asarray(imputer.mean, np.float32)[list(missing)]
        err = _err(model.predict(filled), test.points_mm)
        entry = {
            "mm": round(err, 4),
            "ratio": round(err / six, 3),
            "mean_fill_mm": round(_err(model.predict(mean_fill), test.points_mm), 4),
        }
        row["one" if len(missing) == 1 else "two"][",".join(map(str, missing))] = entry
    counts = test.strain_counts
    clipped = (counts >= pc.ADC_MAX_COUNTS) | (counts <= pc.ADC_MIN_COUNTS)  # (B, 6) at the ADC's limit
    rows = np.flatnonzero(clipped.any(1))
    row["clipped"] = {"samples": int(len(rows))}
    if len(rows):  # the daemon leaves a clipped reading out (its saturated bit): with it and without
        left_out = np.stack([imputer.fill(inputs[i : i + 1], tuple(~clipped[i]))[0] for i in rows])
        row["clipped"]["used_mm"] = round(_err(model.predict(inputs[rows]), test.points_mm[rows]), 4)
        row["clipped"]["left_out_mm"] = round(_err(model.predict(left_out), test.points_mm[rows]), 4)
    row["worst_one_ratio"] = max(e["ratio"] for e in row["one"].values())
    row["worst_two_ratio"] = max(e["ratio"] for e in row["two"].values())
    return row


def run_benchmark(quick: bool = False) -> dict:
    """The per-gauge tables of a, b, c, d and random arrays (a and c in a quick run)."""
    from shapesense.sim.physics.sensor_array import builtin_array, random_array

    arrays = [builtin_array("a"), builtin_array("c")]
    if not quick:
        arrays += [builtin_array("b"), builtin_array("d"), random_array(301, 1.0), random_array(302, 1.8)]
    with tempfile.TemporaryDirectory() as tmp:
        rows = [patch_table(p, Path(tmp)) for p in arrays]
    return {
        "patches": rows,
        "worst_one_ratio": max(r["worst_one_ratio"] for r in rows),
        "target_one_ratio": TARGET_ONE_RATIO,
        "imputer": InputImputer.__doc__,
    }


def summary(result: dict) -> str:
    """The per-gauge table as text."""
    lines = ["patch  six-gauge   one left out: gauge 0..5 (mm, × six)                     worst pair"]
    for r in result["patches"]:
        ones = "  ".join(f"{e['mm']:.3f} ({e['ratio']:.2f}×)" for e in r["one"].values())
        pair, worst = max(r["two"].items(), key=lambda kv: kv[1]["ratio"])
        mean_fill = max(e["mean_fill_mm"] for e in r["one"].values()) / r["six_mm"]
        lines.append(
            f"{r['array_id']:>5}  {r['six_mm']:.3f} mm   {ones}   {pair}: {worst['ratio']:.2f}×"
            f"   (mean fill: up to {mean_fill:.2f}×)"
        )
    for r in result["patches"]:
        c = r["clipped"]
        if c["samples"]:
            lines.append(
                f"{r['array_id']}: {c['samples']} samples with a clipped gauge: {c['used_mm']:.3f} mm using it,"
                f" {c['left_out_mm']:.3f} mm leaving it out"
            )
    lines.append(f"worst one-left-out ratio {result['worst_one_ratio']:.2f}× (target ≤ {result['target_one_ratio']}×)")
    return "\n".join(lines)
