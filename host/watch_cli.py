"""``shapesense watch``: prints the shapes a running daemon serves (``--json`` passes them through)."""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("--socket", default=None, help="daemon socket path or HOST:PORT (default: the daemon's)")
    parser.add_argument("--json", action="store_true", help="print every object as the daemon sent it")
    parser.add_argument("--rate", type=float, help="at most this many shapes per second")
    parser.add_argument("--count", type=int, help="stop after this many shapes")
    parser.add_argument(
        "--patch", action="append", metavar="ID", help="only this patch's shapes (again for more; default: every patch)"
    )
    parser.add_argument("--no-reconnect", action="store_true", help="exit when the daemon goes away")


def describe(message: dict) -> str:
    """One human-readable line for a message."""
    kind = message.get("class")
    if kind == "SHAPE":
        points = message["points"]
        if points is None:
            return f"seq {message['seq']:5d} {message['status']:9s} (no shape: the model gave non-finite output)"
        z = [pt[2] for pt in points]
        corners = " ".join(f"{points[i][2]:+6.2f}" for i in (0, 3, 16, 19))
        health = message.get("health") or []
        bad = ", ".join(f"gauge {c} {state}" for c, state in enumerate(health) if state != "ok")
        used = message.get("inputs_used")
        if bad and used is not None:
            bad += " (left out)" if len(used) < 6 else " (still used: the model cannot leave it out)"
        return (
            f"seq {message['seq']:5d} {message['status']:9s} z min {min(z):+6.2f} max {max(z):+6.2f} mm; "
            f"corners 1/4/17/20 {corners} mm [{message.get('patch_id') or '-'}: {message['model_id']}]"
            + (f" DEGRADED: {bad}" if bad else "")
        )
    if kind in ("DEVICE", "MODEL"):
        rest = {k: v for k, v in message.items() if k not in ("class", "event")}
        return f"{kind.lower()} {message.get('event')}: {json.dumps(rest)}"
    return json.dumps(message)


def run(args: argparse.Namespace) -> int:
    """Watches until Ctrl-C or --count shapes."""
    from shapesense.host.client import ShapeClient
    from shapesense.host.run_cli import default_socket

    target = args.socket or str(default_socket())
    client = ShapeClient(target, reconnect=not args.no_reconnect, timeout=None)
    shapes = 0
    try:
        version = client.connect()
        print(
            json.dumps(version) if args.json else f"daemon {version.get('release')} (api {version.get('api')})",
            flush=True,
        )
        for message in client.watch(args.rate, patches=args.patch):
            if message.get("class") == "WATCH":
                continue
            print(json.dumps(message, separators=(",", ":")) if args.json else describe(message), flush=True)
            if message.get("class") == "SHAPE":
                shapes += 1
                if args.count and shapes >= args.count:
                    break
    except KeyboardInterrupt:
        pass
    except (ConnectionError, OSError) as exc:
        print(f"error: cannot read from the daemon at {target}: {exc}", file=sys.stderr)
        return 2
    finally:
        client.close()
    return 0
