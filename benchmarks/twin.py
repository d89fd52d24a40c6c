"""Twin benchmark: how long simulated datasets take to generate (the paper's volumes), and how hard the twin is.

Difficulty: polynomial ridge regressions from scratch on array a (strain counts standardised, degree 1 and
2, fitted on 170, 512 or 10 000 samples, best of four penalties) against the error of always answering
the mean shape, on 2 000 held-out samples. When a linear fit on a few hundred samples comes close to the
best fit on ten thousand, the strain-to-shape map is nearly linear and few-shot methods without any
prior do as well as adaptation (see the paper table's baselines).
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from shapesense.sim import dataset_gen
from shapesense.sim.physics.sensor_array import builtin_array

VOLUMES = {"a": 12850, "b": 6400, "c": 1700, "d": 2450}  # paper: a 12 850; b about half; c, d adapt with 170 / 245


def run_benchmark(quick: bool = False) -> dict:
    """Times dataset generation per built-in array; returns samples and seconds."""
    result = {}
    for array_id, samples in VOLUMES.items():
        samples = samples // 10 if quick else samples
        start = time.perf_counter()
        data = dataset_gen.generate(builtin_array(array_id), samples, seed=1)
        seconds = time.perf_counter() - start
        result[array_id] = {"samples": samples, "seconds": round(seconds, 2), "samples_per_s": round(samples / seconds)}
        if array_id == "a":
            result["_difficulty_a"] = difficulty(data.strain_counts, data.points_mm, quick)
    return result


def _features(x: np.ndarray, degree: int) -> np.ndarray:
    """Monomials of x (N, 6) up to a degree, with the constant: (N, F)."""
    columns = [np.ones(len(x))]
    for d in range(1, degree + 1):
        columns += [np.prod(x[:, c], axis=1) for c in itertools.combinations_with_replacement(range(x.shape[1]), d)]
    return np.stack(columns, axis=1)


def difficulty(counts: np.ndarray, points: np.ndarray, quick: bool = False) -> dict:
    """Held-out mean point error (mm) of ridge fits from scratch by degree and training size."""
    x = (counts - counts.mean(axis=0)) / counts.std(axis=0)  # (N, 6)
    y = points.reshape(len(points), -1).astype(np.float64)  # (N, 60)
    order = np.random.default_rng(0).permutation(len(x))
    held = order[: len(x) // 6]
    pool = order[len(x) // 6 :]

    def error(pred: np.ndarray) -> float:
        return float(np.linalg.norm((pred - y[held]).reshape(-1, 20, 3), axis=2).mean())

    out = {"mean_shape_mm": round(error(np.broadcast_to(y[pool].mean(axis=0), y[held].shape)), 4)}
    for degree in (1, 2):
        for n in (170, 512, len(pool) if quick else min(10_000, len(pool))):
            f, ft = _features(x[pool[:n]], degree), _features(x[held], degree)
            best = np.inf
            for alpha in (1e-4, 1e-3, 1e-2, 1e-1):
                penalty = alpha * n * np.eye(f.shape[1])
                penalty[0, 0] = 0.0
                best = min(best, error(ft @ np.linalg.solve(f.T @ f + penalty, f.T @ y[pool[:n]])))
            out[f"ridge_degree{degree}_{n}_mm"] = round(best, 4)
    return out


def summary(result: dict) -> str:
    """Human-readable lines for the terminal."""
    lines = [
        f"array {k}: {v['samples']} samples in {v['seconds']} s ({v['samples_per_s']}/s)"
        for k, v in result.items()
        if not k.startswith("_")
    ]
    if "_difficulty_a" in result:
        lines.append(
            "difficulty on a (held-out mean point error, mm): "
            + ", ".join(f"{k.removesuffix('_mm')} {v}" for k, v in result["_difficulty_a"].items())
        )
    return "\n".join(lines)
