"""``shapesense bench``: runs the benchmarks, prints their figures and writes them as JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import time
from pathlib import Path

# name -> module with run_benchmark(quick) -> dict and summary(dict) -> str
BENCHMARKS = {
    "firmware": "shapesense.benchmarks.firmware",
    "twin": "shapesense.benchmarks.twin",
    "daemon": "shapesense.benchmarks.daemon",
    "daemon_soak": "shapesense.benchmarks.daemon_soak",
    "model_runtime": "shapesense.benchmarks.model_runtime",
    "paper_table": "shapesense.benchmarks.paper_table",
    "adaptation": "shapesense.benchmarks.adaptation",
    "adaptation_timing": "shapesense.benchmarks.adaptation_timing",
    "meta_recal": "shapesense.benchmarks.meta_recal",
    "labelling": "shapesense.benchmarks.labelling",
    "gauge_health": "shapesense.benchmarks.gauge_health",
    "jig_commissioning": "shapesense.benchmarks.jig_commissioning",
    "commissioning": "shapesense.benchmarks.commissioning",
    "camera_session": "shapesense.benchmarks.camera_session",
    "collect_soak": "shapesense.benchmarks.collect_soak",
    "degraded_inference": "shapesense.benchmarks.degraded_inference",
    "view": "shapesense.benchmarks.view",
}


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("--only", choices=sorted(BENCHMARKS), action="append", help="run just these")
    parser.add_argument("--out", type=Path, default=Path("bench/results"), help="folder for the JSON files")
    parser.add_argument("--quick", action="store_true", help="shorter runs, for a smoke test")


def reference_ms() -> float:
    """Median time (ms) of a fixed CPU workload (numpy matrix products and a Python loop): this machine's
    speed at the time, for comparing figures measured on different days (it varied 2-3x here)."""
    import numpy as np

    a = np.random.default_rng(0).normal(size=(256, 256))
    times = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(20):
            a = np.tanh(a @ a.T / 256)
        sum(i * i for i in range(200_000))
        times.append(time.perf_counter() - start)
    return round(1e3 * sorted(times)[2], 1)


def run(args: argparse.Namespace) -> int:
    """Runs the selected benchmarks."""
    args.out.mkdir(parents=True, exist_ok=True)
    reference = reference_ms()
    print(f"reference workload: {reference} ms (this machine's speed now; lower is faster)")
    for name in args.only or BENCHMARKS:
        module = importlib.import_module(BENCHMARKS[name])
        start = time.perf_counter()
        result = module.run_benchmark(quick=args.quick)
        result["_meta"] = {
            "benchmark": name,
            "seconds": round(time.perf_counter() - start, 1),
            "machine": platform.machine(),
            "python": platform.python_version(),
            "quick": args.quick,
            "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "reference_ms": reference,
        }
        path = args.out / f"{name}.json"
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"== {name} ({result['_meta']['seconds']} s) -> {path}")
        print(module.summary(result))
    return 0
