"""`shapesense view`: the live 3-D view of the patch in a browser, served from the daemon's shapes."""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("--socket", help="the daemon's socket (a path, or HOST:PORT); default: its default socket")
    parser.add_argument("--http", default="127.0.0.1:8765", help="HOST:PORT to serve the page on (127.0.0.1:8765)")
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow an --http address other than loopback (anyone on that network then sees the patch)",
    )


def parse_http(text: str, allow_remote: bool) -> tuple[str, int]:
    """(host, port) of --http; ValueError for a malformed one, or a non-loopback one without allow_remote."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(f"--http wants HOST:PORT, got {text!r}")
    if not allow_remote:
        try:
            loopback = host == "localhost" or ipaddress.ip_address(host.strip("[]")).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ValueError(f"{host} is not a loopback address: the view serves loopback only unless --allow-remote")
    return host, int(port)


async def serve(target: str, host: str, port: int, started=None) -> None:
    """Serves the view until cancelled; `started(url)` is called once it listens."""
    from aiohttp import web
    from shapesense.view.server import check_assets, make_app

    check_assets()
    runner = web.AppRunner(make_app(target), access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    url = f"http://{host}:{port}/"
    if started:
        started(url)
    try:
        await asyncio.Event().wait()
    finally:
        await runner.cleanup()


def run(args: argparse.Namespace) -> int:
    """Runs the view server until Ctrl-C."""
    from shapesense.host.run_cli import default_socket

    try:
        host, port = parse_http(args.http, args.allow_remote)
        from shapesense.view.server import AssetsMissingError
    except ImportError as exc:
        print(f"error: the view needs aiohttp ({exc}): pip install 'shapesense[view]'", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    target = args.socket or str(default_socket())
    try:
        asyncio.run(serve(target, host, port, lambda url: print(f"view: {url} (shapes from {target})", flush=True)))
    except AssetsMissingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot serve on {host}:{port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    return 0
