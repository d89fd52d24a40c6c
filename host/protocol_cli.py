"""``shapesense protocol``: decode a captured device byte stream and print its messages and counters."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("capture", type=Path, help="raw bytes as read from the serial port")
    parser.add_argument("--json", action="store_true", help="one JSON object per message")
    parser.add_argument("--limit", type=int, default=0, help="print at most this many messages")


def run(args: argparse.Namespace) -> int:
    """Decodes the capture; exits 1 when it held bad frames."""
    from shapesense.host.protocol import FrameDecoder, FrameError

    if not args.capture.is_file():
        print(f"error: no such capture file: {args.capture}", file=sys.stderr)
        return 2
    decoder = FrameDecoder()
    shown = 0
    for item in decoder.feed(args.capture.read_bytes()):
        if args.limit and shown >= args.limit:
            continue
        shown += 1
        if args.json:
            body = (
                {"error": str(item)} if isinstance(item, FrameError) else {"class": type(item).__name__, **asdict(item)}
            )
            print(json.dumps(body, default=lambda b: b.hex()))
        else:
            print(item)
    print(json.dumps({"stats": asdict(decoder.stats)}), file=sys.stderr)
    return 1 if decoder.stats.bad_frames else 0
