"""The daemon benchmark's virtual patch, in a process of its own (``python -m shapesense.sim.bench_device``).

Usage: bench_device LINK RATE_HZ HISTORY. Prints "ready", then answers one line per request on stdin:
"sequence" → frames sent so far; "sent" → JSON [[sequence, monotonic time of the frame's last byte], …];
"stop" or end of input → exits.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from shapesense.sim.virtual_device import VirtualPatch


def main(argv: list[str]) -> int:
    """Streams until stopped, answering the benchmark's questions."""
    link, rate, history = Path(argv[0]), float(argv[1]), int(argv[2])
    with VirtualPatch(link, rate_hz=rate, history=history) as patch:
        print("ready", flush=True)
        for line in sys.stdin:
            request = line.strip()
            if request == "sequence":
                print(patch.sequence, flush=True)
            elif request == "sent":
                print(json.dumps([[s.sequence, s.sent_monotonic] for s in list(patch.sent)]), flush=True)
            else:
                break
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
