"""``shapesense port``: tells the running daemon to serve one more patch's serial port, or to stop serving one
(PORT), as a udev rule does when a patch is plugged in or out (packaging/, gpsd's gpsdctl)."""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("action", choices=("add", "remove"), help="serve the port, or stop serving it")
    parser.add_argument("port", help="the patch's serial port, e.g. /dev/ttyACM1")
    parser.add_argument("--socket", default=None, help="daemon socket path or HOST:PORT (default: the daemon's)")


def run(args: argparse.Namespace) -> int:
    """Sends PORT and prints what the daemon serves now."""
    from shapesense.host.client import ShapeClient
    from shapesense.host.run_cli import default_socket

    target = args.socket or str(default_socket())
    try:
        with ShapeClient(target, reconnect=False, timeout=5.0) as client:
            reply = client.request({"class": "PORT", args.action: args.port})
    except OSError as exc:
        print(f"error: cannot reach the daemon at {target}: {exc} (is `shapesense run` running?)", file=sys.stderr)
        return 2
    if reply.get("class") == "ERROR":
        print(f"error: {reply['message']}", file=sys.stderr)
        return 2
    print(f"{reply['status']} {reply['port']}; serving {' '.join(str(p) for p in reply['ports'])}")
    return 0
