"""``shapesense sim``: the digital twin's command line (datasets, array parameter files)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    sub = parser.add_subparsers(dest="action", required=True)
    ds = sub.add_parser("dataset", help="write a simulated dataset (.npz, models/DATASET.md)")
    source = ds.add_mutually_exclusive_group()
    source.add_argument("--array", default="a", help="built-in array: a (reference), b, c or d")
    source.add_argument("--array-params", type=Path, help="JSON parameter file of a custom array")
    ds.add_argument("--samples", type=int, default=6400)
    ds.add_argument("--seed", type=int, default=1)
    ds.add_argument("--out", type=Path, required=True)
    ap = sub.add_parser("array", help="write a built-in array's parameters as JSON, to edit into a custom one")
    ap.add_argument("array_id", help="a, b, c or d")
    ap.add_argument("--out", type=Path, help="file to write (default: stdout)")


def run(args: argparse.Namespace) -> int:
    """Runs the chosen action."""
    from shapesense.sim import dataset_gen
    from shapesense.sim.sensor_array import ArrayParams, builtin_array

    try:
        if args.action == "array":
            text = builtin_array(args.array_id).to_json()
            if args.out:
                args.out.write_text(text + "\n")
            else:
                print(text)
            return 0
        params = ArrayParams.load(args.array_params) if args.array_params else builtin_array(args.array)
    except (ValueError, TypeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.samples < 1:
        print("error: --samples must be at least 1", file=sys.stderr)
        return 2
    start = time.perf_counter()
    dataset = dataset_gen.generate(params, args.samples, args.seed)
    dataset.save(args.out)
    print(f"{args.out}: {len(dataset)} samples of array {params.array_id} in {time.perf_counter() - start:.1f} s")
    return 0
