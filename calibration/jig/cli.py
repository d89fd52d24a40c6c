"""``shapesense jig``: the printed bending jig: its formers, and STL files to print them."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    sub = parser.add_subparsers(dest="action", required=True)
    stl = sub.add_parser("stl", help="write one printable STL file per former")
    stl.add_argument("--out", type=Path, required=True, help="folder to write")
    stl.add_argument("--jig", type=Path, help="jig file (default: the shipped calibration/jig/jig.json)")
    info = sub.add_parser("info", help="list the formers and how long a session takes")
    info.add_argument("--jig", type=Path, help="jig file (default: the shipped calibration/jig/jig.json)")


def run(args: argparse.Namespace) -> int:
    """Runs the chosen action."""
    from shapesense.calibration.jig.formers import Jig

    try:
        jig = Jig.load(args.jig)
        if args.action == "stl":
            from shapesense.calibration.jig.stl import write_stl

            for path in write_stl(jig, args.out):
                print(path)
            return 0
        for f in jig.formers:
            shape = "flat" if f.flat else f"R {abs(f.radius_mm):g} mm {'trough' if f.radius_mm > 0 else 'ridge'}"
            band = "" if f.arc_from_mm is None else f", arc from {f.arc_from_mm:g} mm"
            print(f"former {f.id:2d}: {f.name:22s} {shape}, across {f.direction_deg:g}°{band}")
        print(
            f"{len(jig.formers)} formers × {jig.presses} presses, hold {jig.hold_s:g} s, move {jig.move_s:g} s:"
            f" about {jig.session_s() / 60:.1f} min; placement within {jig.tolerance['offset_mm']:g} mm /"
            f" {jig.tolerance['rotation_deg']:g}° (fingerprint {jig.fingerprint()})"
        )
        return 0
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
