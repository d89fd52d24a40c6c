"""Twin benchmark: how long simulated datasets take to generate (the paper's volumes)."""

from __future__ import annotations

import time

from shapesense.sim import dataset_gen
from shapesense.sim.sensor_array import builtin_array

VOLUMES = {"a": 12850, "b": 6400, "c": 1700, "d": 2450}  # paper: a 12 850; b about half; c, d adapt with 170 / 245


def run_benchmark(quick: bool = False) -> dict:
    """Times dataset generation per built-in array; returns samples and seconds."""
    result = {}
    for array_id, samples in VOLUMES.items():
        samples = samples // 10 if quick else samples
        start = time.perf_counter()
        dataset_gen.generate(builtin_array(array_id), samples, seed=1)
        seconds = time.perf_counter() - start
        result[array_id] = {"samples": samples, "seconds": round(seconds, 2), "samples_per_s": round(samples / seconds)}
    return result


def summary(result: dict) -> str:
    """Human-readable lines for the terminal."""
    return "\n".join(
        f"array {k}: {v['samples']} samples in {v['seconds']} s ({v['samples_per_s']}/s)"
        for k, v in result.items()
        if not k.startswith("_")
    )
