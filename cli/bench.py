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
    "firmware": "shapesense.sim.firmware_bench",
    "twin": "shapesense.sim.twin_bench",
    "daemon": "shapesense.sim.daemon_bench",
    "daemon_soak": "shapesense.sim.daemon_soak_bench",
    "model_runtime": "shapesense.models.runtime_bench",
    "paper_table": "shapesense.models.paper_bench",
    "adaptation": "shapesense.models.adaptation_bench",
    "adaptation_timing": "shapesense.models.adaptation_timing_bench",
    "meta_recal": "shapesense.models.meta_recal_bench",
    "labelling": "shapesense.calibration.labelling_bench",
}


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("--only", choices=sorted(BENCHMARKS), action="append", help="run just these")
    parser.add_argument("--out", type=Path, default=Path("bench/results"), help="folder for the JSON files")
    parser.add_argument("--quick", action="store_true", help="shorter runs, for a smoke test")


def run(args: argparse.Namespace) -> int:
    """Runs the selected benchmarks."""
    args.out.mkdir(parents=True, exist_ok=True)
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
        }
        path = args.out / f"{name}.json"
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"== {name} ({result['_meta']['seconds']} s) -> {path}")
        print(module.summary(result))
    return 0
