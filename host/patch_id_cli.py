"""``shapesense patch-id``: shows the connected patch's id, or sets it through the running daemon (PATCH_ID)."""

from __future__ import annotations

import argparse
import sys
import time

STORED_TIMEOUT_S = 5.0  # the patch acknowledges SET_PATCH_ID within a few frames


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("id", nargs="?", help="the new id: 1-16 of A-Z a-z 0-9 . _ - (without it: show the id)")
    parser.add_argument("--socket", default=None, help="daemon socket path or HOST:PORT (default: the daemon's)")


def run(args: argparse.Namespace) -> int:
    """Prints the patch's id, or sets it and waits for the patch to store it."""
    from shapesense.host.client import ShapeClient
    from shapesense.host.run_cli import default_socket

    target = args.socket or str(default_socket())
    try:
        with ShapeClient(target, reconnect=False, timeout=STORED_TIMEOUT_S) as client:
            if args.id is None:
                info = client.request({"class": "INFO"})
                patch = info.get("patch")
                if not info.get("connected") or patch is None:
                    print("no patch connected", file=sys.stderr)
                    return 1
                print(patch["patch_id"] or "(no id: set one with `shapesense patch-id NAME`)")
                return 0
            reply = client.request({"class": "PATCH_ID", "set": args.id})
            deadline = time.monotonic() + STORED_TIMEOUT_S
            while reply.get("class") == "PATCH_ID" and reply.get("status") != "stored":
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the patch did not acknowledge the id within {STORED_TIMEOUT_S:g} s")
                reply = client.receive()
    except (OSError, TimeoutError) as exc:
        print(f"error: cannot reach the daemon at {target}: {exc} (is `shapesense run` running?)", file=sys.stderr)
        return 2
    if reply.get("class") == "ERROR":
        print(f"error: {reply.get('message')}", file=sys.stderr)
        return 2
    print(f"patch id {reply['patch_id']} stored in the patch; the daemon serves it under that id")
    return 0
