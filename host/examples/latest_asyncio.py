"""An asyncio app on the ShapeSense socket API: draws (prints) the newest shape ten times a second, whatever the
patch's rate, and says when a gauge is left out.

python host/examples/latest_asyncio.py [SOCKET] [--count N]
"""

from __future__ import annotations

import argparse
import asyncio

from shapesense.host.client import AsyncShapeClient
from shapesense.host.run_cli import default_socket


async def run(target: str, count: int) -> int:
    """Prints the newest shape's centre-row heights every 0.1 s, `count` times (0: for ever)."""
    async with AsyncShapeClient(target, wait_s=10) as client:  # waits for a daemon that is starting
        await client.start(fields=["seq", "points", "degraded", "inputs_used"])
        drawn = 0
        while not count or drawn < count:
            await asyncio.sleep(0.1)  # the app's own pace: a frame of its UI
            shape = client.latest()
            for event in client.events():
                print(f"event: {event['class']} {event.get('event', '')}", flush=True)
            if shape is None or shape.get("points") is None:
                continue
            heights = " ".join(f"{p[2]:+.2f}" for p in shape["points"][8:12])
            note = f" (gauges used: {shape['inputs_used']})" if shape["degraded"] else ""
            print(f"seq {shape['seq']:5d}: z of column 3 {heights} mm{note}", flush=True)
            drawn += 1
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("socket", nargs="?", default=str(default_socket()))
    parser.add_argument("--count", type=int, default=0, help="stop after this many shapes (0: never)")
    args = parser.parse_args()
    return asyncio.run(run(args.socket, args.count))


if __name__ == "__main__":
    raise SystemExit(main())
