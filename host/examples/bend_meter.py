"""A tiny app on the ShapeSense socket API: prints how much, and along which side, the patch is bent.

python host/examples/bend_meter.py [SOCKET] [--count N]
"""

from __future__ import annotations

import argparse

from shapesense.host.client import ShapeClient
from shapesense.host.run_cli import default_socket


def bend_of(points: list[list[float]]) -> tuple[float, str]:
    """Largest |z| of the 20 points (mm), and whether the long or the short side bends more."""
    z = [p[2] for p in points]
    long_side = abs(z[1] + z[17] - 2 * z[9])  # points 2, 18 against 10: along the 65 mm side
    short_side = abs(z[8] + z[11] - z[9] - z[10])  # column 3's outer points against its inner ones
    return max(abs(v) for v in z), "long" if long_side >= short_side else "short"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("socket", nargs="?", default=str(default_socket()))
    parser.add_argument("--count", type=int, default=0, help="stop after this many shapes (0: never)")
    args = parser.parse_args()
    seen = 0
    with ShapeClient(args.socket) as client:
        for message in client.watch(rate=10):
            if message["class"] != "SHAPE" or message["points"] is None:
                continue
            depth, side = bend_of(message["points"])
            print(f"bend {depth:5.2f} mm, mostly along the {side} side ({message['status']})", flush=True)
            seen += 1
            if args.count and seen >= args.count:
                return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
