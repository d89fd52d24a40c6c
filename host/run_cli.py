"""``shapesense run``: the daemon's command line, and structured logging."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

from shapesense.host.registry import SHIPPED_BASE_MODEL


def spawn_daemon(
    port: Path,
    socket_path: Path,
    base_model: Path,
    state_dir: Path,
    log: Path | None = None,
    env: dict | None = None,
    registry: Path | None = None,
    extra: tuple[str, ...] = (),
) -> subprocess.Popen:
    """Starts `shapesense run` as a child process (stderr to `log`) and waits for its socket; extra: more of
    its arguments (e.g. --tcp PORT).

    RuntimeError, with the log's contents, when it exits or does not open its socket within 20 s.
    """
    args = (
        [
            sys.executable,
            "-m",
            "shapesense",
            "run",
            "--port",
            str(port),
            "--socket",
            str(socket_path),
            "--base-model",
            str(base_model),
            "--state-dir",
            str(state_dir),
        ]
        + (["--registry", str(registry)] if registry else [])
        + list(extra)
    )
    with open(log or os.devnull, "w") as stderr:
        proc = subprocess.Popen(args, stderr=stderr, env=env)
    deadline = time.monotonic() + 20
    while not Path(socket_path).exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            output = Path(log).read_text() if log else ""
            raise RuntimeError(f"the daemon did not start\n{output}".strip())
        time.sleep(0.05)
    return proc


def default_socket() -> Path:
    """$XDG_RUNTIME_DIR/shapesense/shapesense.sock, else /run/shapesense/shapesense.sock."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    return Path(runtime) / "shapesense" / "shapesense.sock" if runtime else Path("/run/shapesense/shapesense.sock")


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument(
        "--port",
        action="append",
        help="serial port of a patch; again for each further patch, all served at once (default: auto-detect one)",
    )
    parser.add_argument("--socket", type=Path, default=None, help=f"Unix socket (default: {default_socket()})")
    parser.add_argument("--tcp", type=int, metavar="PORT", help="also serve TCP on 127.0.0.1:PORT")
    parser.add_argument("--tcp-host", default="127.0.0.1", help="TCP address (anything else needs --allow-remote)")
    parser.add_argument("--allow-remote", action="store_true", help="allow a TCP address other than loopback")
    parser.add_argument("--tcp-control", action="store_true", help="let TCP clients TARE (TCP is read-only without it)")
    parser.add_argument("--max-clients", type=int, default=256, help="connections served at once (default 256)")
    parser.add_argument(
        "--idle-timeout", type=float, default=300.0, help="close a client that neither watches nor asks (s)"
    )
    parser.add_argument(
        "--request-rate", type=float, default=2000.0, help="requests per second per client, beyond it they wait"
    )
    parser.add_argument("--base-model", type=Path, default=SHIPPED_BASE_MODEL, help="fallback model directory or .onnx")
    parser.add_argument("--registry", type=Path, help="model registry: one directory per patch id")
    parser.add_argument("--state-dir", type=Path, help="where tares are stored (default: next to the socket)")
    parser.add_argument("--log-json", action="store_true", help="one JSON object per log line")
    parser.add_argument("--verbose", "-v", action="store_true")


class JsonFormatter(logging.Formatter):
    """Structured log lines: time, level, component, message."""

    def format(self, record: logging.LogRecord) -> str:
        return json.dumps(
            {
                "ts": round(record.created, 3),
                "level": record.levelname.lower(),
                "component": record.name,
                "message": record.getMessage(),
            }
        )


def run(args: argparse.Namespace) -> int:
    """Runs the daemon until SIGTERM/SIGINT."""
    from shapesense.host.daemon import Daemon, DaemonConfig

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        JsonFormatter() if args.log_json else logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    )
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if args.verbose else logging.INFO)
    if args.tcp is not None and args.tcp_host not in ("127.0.0.1", "::1", "localhost") and not args.allow_remote:
        print(
            f"error: --tcp-host {args.tcp_host} exposes the patch beyond this machine; add --allow-remote",
            file=sys.stderr,
        )
        return 2
    socket_path = args.socket or default_socket()
    ports = args.port or [None]
    if len(set(ports)) < len(ports):
        print(f"error: a port is given twice: {' '.join(map(str, ports))}", file=sys.stderr)
        return 2
    cfg = DaemonConfig(
        ports[0],
        socket_path,
        args.base_model,
        args.registry,
        args.state_dir or socket_path.parent,
        args.tcp,
        args.tcp_host,
        args.tcp_control,
        _client_limit(args.max_clients),
        args.idle_timeout,
        args.request_rate,
        tuple(ports[1:]),
    )
    daemon = Daemon(cfg)
    started = time.time()
    try:
        asyncio.run(daemon.serve())
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    logging.getLogger("shapesense.daemon").info("ran %.1f s", time.time() - started)
    return daemon.exit_code  # 1 after an internal failure, so that Restart=on-failure restarts the service


RESERVED_DESCRIPTORS = 32  # the patch's port, the model, logs, the registry: always available


def _client_limit(requested: int) -> int:
    """--max-clients, lowered so that clients can never take the descriptors the patch needs."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return requested
    limit = max(1, min(requested, soft - RESERVED_DESCRIPTORS))
    if limit < requested:
        logging.getLogger("shapesense.daemon").warning(
            "serving at most %d clients: the descriptor limit is %d (raise LimitNOFILE)", limit, soft
        )
    return limit
