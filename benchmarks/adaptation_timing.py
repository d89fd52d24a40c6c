"""`make bench` (adaptation_timing): adaptation's time on 510 samples of c, measured alone, side by side with the
torch implementation it replaced.

5 repeats, medians: the winner's fit from nothing, `auto` (cross-validation and the final fit, which reuses
cross-validation's all-sample fits), and `shapesense adapt` from command to ONNX written (a fresh Python
process). The baseline is the same command at BASELINE_COMMIT (the fits in torch, the adapted model
exported by torch), run from its own checkout (benchmarks/checkout.py) in the same venv, each repeat
right after the current command's, so both see the same machine; its fit and auto times are the ones its
card records.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.benchmarks.adaptation import adaptation_timings, cached_dataset
from shapesense.benchmarks.checkout import PYTHON_FLAGS, checkout
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models.base_runtime import BaseRuntime

TARGETS_S = {"winner_fit_median_s": 1.0, "auto_median_s": 3.0, "adapt_command_median_s": 2.0}
BASELINE_COMMIT = "adcce0b04653b335e6129892889fec827f901773"  # the last commit with the torch fits


def adapt_command(
    data: Path, out: Path, env: dict | None = None, python: Path | None = None, flags: tuple[str, ...] = ()
) -> dict:
    """`shapesense adapt` on every sample of `data` with the shipped base (by `python`, default this one, with
    `flags`): wall time and the card's timings."""
    t = time.perf_counter()
    subprocess.run(
        [
            str(python or sys.executable),
            *flags,
            "-m",
            "shapesense",
            "adapt",
            "--base",
            str(SHIPPED_BASE_MODEL),
            "--data",
            str(data),
        ]
        + ["--all", "--out", str(out)],
        check=True,
        capture_output=True,
        env=env,
    )
    wall = time.perf_counter() - t
    report = json.loads((out / "card.json").read_text())["metrics"]["adaptation"]
    return {"command": wall, "auto": report["finetune_s"], "winner_fit": report["selection"]["winner_fit_s"]}


def baseline_timings(repeats: int) -> dict:
    """The current and the baseline command, interleaved: {"current": [...], "baseline": [...]} of adapt_command."""
    from shapesense.sim.physics.sensor_array import builtin_array

    runs: dict = {"current": [], "baseline": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "c.npz"
        cached_dataset(builtin_array("c"), 510 + 1000, 501).subset(np.arange(510)).save(data)
        env = checkout(BASELINE_COMMIT, tmp / "baseline")
        for i in range(repeats):
            runs["current"].append(adapt_command(data, tmp / f"current{i}"))
            runs["baseline"].append(adapt_command(data, tmp / f"baseline{i}", env, flags=PYTHON_FLAGS))
    return runs


def run_benchmark(quick: bool = False) -> dict:
    """The three medians, their targets, and the baseline's."""
    repeats = 1 if quick else 5
    result = adaptation_timings(BaseRuntime(SHIPPED_BASE_MODEL), quick, repeats=repeats)
    result["targets_s"] = TARGETS_S
    result["met"] = {key: result[key] < limit for key, limit in TARGETS_S.items()}
    runs = baseline_timings(repeats)
    result["side_by_side"] = {
        side: {f"{key}_median_s": round(statistics.median(r[key] for r in rows), 3) for key in rows[0]}
        for side, rows in runs.items()
    }
    result["side_by_side"]["baseline_commit"] = BASELINE_COMMIT
    result["all_s"]["side_by_side"] = runs
    return result


def summary(result: dict) -> str:
    """One line per figure."""
    lines = [f"510 samples of c, {result['threads']} cores, winner {result['winner']}:"]
    for key, limit in TARGETS_S.items():
        verdict = "met" if result["met"][key] else "MISSED"
        lines.append(f"  {key}: {result[key]:.2f} s (target < {limit:g} s, {verdict})")
    side = result["side_by_side"]
    lines.append(
        f"side by side, interleaved, `shapesense adapt` medians (baseline: {side['baseline_commit'][:7]}, torch):"
    )
    names = {"command_median_s": "command to ONNX written", "auto_median_s": "auto (the card's finetune_s)"}
    names["winner_fit_median_s"] = "auto's final fit, on cross-validation's all-sample fits"
    for key, name in names.items():
        lines.append(f"  {name}: {side['current'][key]:.2f} s now, {side['baseline'][key]:.2f} s baseline")
    return "\n".join(lines) + "\n" + json.dumps(result["all_s"])
