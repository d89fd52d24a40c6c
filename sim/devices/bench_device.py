"""The daemon benchmark's virtual patch, in a process of its own (``python -m shapesense.sim.devices.bench_device``).

Usage: bench_device LINK RATE_HZ HISTORY [faulty] [id=PATCH_ID]. Prints "ready", then answers one line per request on
stdin: "sequence" → frames sent so far; "sent" → JSON [[sequence, monotonic time of the frame's last
byte], …]; "sent_intact": the same for the frames fault injection left whole; "unplug" / "plug" → "ok"
(the port goes away and comes back); "stop" or end of input → exits. "faulty": line faults on the
stream (a flipped bit per 20 000 bytes, a burst of garbage every 7 s).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from shapesense.sim.devices.virtual_device import Faults, VirtualPatch


def main(argv: list[str]) -> int:
    """Streams until stopped, answering the benchmark's questions."""
    link, rate, history = Path(argv[0]), float(argv[1]), int(argv[2])
    faults = Faults(corrupt_rate=5e-5, garbage_every_s=7.0) if "faulty" in argv[3:] else None
    patch_id = next((a.split("=", 1)[1] for a in argv[3:] if a.startswith("id=")), "")
    with VirtualPatch(link, rate_hz=rate, history=history, faults=faults, patch_id=patch_id) as patch:
        print("ready", flush=True)
        for line in sys.stdin:
            request = line.strip()
            if request == "sequence":
                print(patch.sequence, flush=True)
            elif request == "sent":
                print(json.dumps([[s.sequence, s.sent_monotonic] for s in list(patch.sent)]), flush=True)
            elif request == "sent_intact":  # only the frames fault injection left whole
                print(json.dumps([[s.sequence, s.sent_monotonic] for s in list(patch.sent) if s.intact]), flush=True)
            elif request in ("unplug", "plug"):
                patch.unplug() if request == "unplug" else patch.plug()
                print('"ok"', flush=True)
            else:
                break
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
