"""`make bench` (adaptation_timing): issue 13's time targets on 510 samples of c, measured alone.

The adaptation benchmark measures them too, at its end, after 20 minutes of fitting; this one runs only
the timing (5 repeats, medians), so that nothing else competes for the two cores: the winner's fit from
nothing, `auto` (cross-validation and the final fit, which reuses cross-validation's all-sample fits),
and `shapesense adapt` from command to ONNX written (a fresh Python process: torch import included).
"""

from __future__ import annotations

import json

from shapesense.benchmarks.adaptation import adaptation_timings
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models.base_runtime import BaseRuntime

TARGETS_S = {"winner_fit_median_s": 1.0, "auto_median_s": 3.0, "adapt_command_median_s": 6.0}


def run_benchmark(quick: bool = False) -> dict:
    """The three medians and their targets."""
    result = adaptation_timings(BaseRuntime(SHIPPED_BASE_MODEL), quick, repeats=1 if quick else 5)
    result["targets_s"] = TARGETS_S
    result["met"] = {key: result[key] < limit for key, limit in TARGETS_S.items()}
    return result


def summary(result: dict) -> str:
    """One line per figure."""
    lines = [f"510 samples of c, {result['threads']} threads, winner {result['winner']}:"]
    for key, limit in TARGETS_S.items():
        verdict = "met" if result["met"][key] else "MISSED"
        lines.append(f"  {key}: {result[key]:.2f} s (target < {limit:g} s, {verdict})")
    return "\n".join(lines) + "\n" + json.dumps(result["all_s"])
