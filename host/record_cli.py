"""``shapesense record``: a session from a running daemon into a file, every line as the daemon sent it
(newline-delimited JSON: VERSION, whole SHAPEs with their raw strains, events), for `shapesense sim device
--replay` to play back to an app under development."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("out", type=Path, help="the recording to write (NDJSON)")
    parser.add_argument("--socket", help="daemon socket path or host:port (default: the daemon's default)")
    parser.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: at Ctrl-C)")


def run(args: argparse.Namespace) -> int:
    """Records until --seconds or Ctrl-C; the file appears whole (written beside it, then renamed)."""
    import json

    from shapesense.host.client import ShapeClient
    from shapesense.host.run_cli import default_socket

    target = args.socket or str(default_socket())
    partial = args.out.with_name(args.out.name + ".partial")
    shapes, start, lost = 0, time.monotonic(), None
    client = ShapeClient(target, reconnect=False, timeout=5.0)
    try:
        with open(partial, "w") as out:
            out.write(json.dumps(client.connect(), separators=(",", ":")) + "\n")
            for message in client.watch():
                out.write(json.dumps(message, separators=(",", ":")) + "\n")
                shapes += message.get("class") == "SHAPE"
                if args.seconds and time.monotonic() - start >= args.seconds:
                    break
    except KeyboardInterrupt:
        pass
    except (ConnectionError, OSError) as exc:
        lost = exc
        if shapes == 0:
            partial.unlink(missing_ok=True)
            print(f"error: cannot record from the daemon at {target}: {exc}", file=sys.stderr)
            return 2
    finally:
        client.close()
    os.replace(partial, args.out)
    print(f"{shapes} shapes in {time.monotonic() - start:.1f} s recorded to {args.out}", file=sys.stderr)
    if lost is not None:  # what came is kept; the recording stopped early
        print(f"error: the daemon connection ended: {lost}; the recording stops there", file=sys.stderr)
        return 1
    return 0
