"""Shared helpers for the daemon tests: a daemon in a thread, a tiny trained model, socket clients."""

from __future__ import annotations

import asyncio
import fcntl
import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

from conftest import RUN_FOLDER_ENV  # the run's folder, made by tests/conftest.py, shared by its workers
from shapesense.host.daemon import Daemon, DaemonConfig
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models.train import preset, train
from shapesense.sim import dataset_gen
from shapesense.sim.physics.sensor_array import builtin_array


def train_tiny_model(out: Path, seed: int = 0) -> Path:
    """A quickly trained base model (ci preset, 640 twin samples), copied to `out`.

    Training is deterministic for a seed, so each seed is trained once per test run, by whichever process
    (xdist worker) asks first, into the run's shared folder; the others wait on its lock and copy it (ten
    modules ask for one; each training costs 8-17 s here)."""
    root = Path(os.environ[RUN_FOLDER_ENV]) / f"tiny-model-seed{seed}"
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (root / "model").is_dir():
            data = dataset_gen.generate(builtin_array("a"), 640, seed=seed + 5)
            cfg = preset("ci", meta=False)
            cfg.seed = seed
            staging = root.with_name(root.name + ".partial")
            shutil.rmtree(staging, ignore_errors=True)
            train(data, staging / "model", cfg, progress=False)
            staging.rename(root)  # whole or absent: an interrupted training leaves only the .partial
    shutil.copytree(root / "model", out)
    return out


def shipped_base_copy(out: Path) -> Path:
    """A copy of the shipped base model (for tests that need a model, not a particular one)."""
    shutil.copytree(SHIPPED_BASE_MODEL, out)
    return out


class DaemonThread:
    """Runs Daemon.serve() on its own event loop in a thread."""

    def __init__(self, cfg: DaemonConfig):
        self.daemon = Daemon(cfg)
        self.thread = threading.Thread(target=lambda: asyncio.run(self.daemon.serve()), daemon=True)

    def __enter__(self) -> Daemon:
        self.thread.start()
        deadline = time.monotonic() + 10
        while not (self.daemon.cfg.socket_path and self.daemon.cfg.socket_path.exists()):
            assert time.monotonic() < deadline, "the daemon did not open its socket"
            time.sleep(0.02)
        return self.daemon

    def __exit__(self, *exc) -> None:
        self.daemon.stop()
        self.thread.join(timeout=10)


SENT_SCHEMA = None  # host/socket_api.schema.json's daemon-to-client part, loaded once


def sent_schema():
    """The compiled check of the daemon's lines (0.3 s to compile, once: before a client connects, so a
    test's first reads are not late enough for the daemon to hold shapes back as from a slow reader)."""
    global SENT_SCHEMA
    import fastjsonschema  # compiled: 0.2 ms a SHAPE where jsonschema takes 2 ms, too slow for a 200 Hz reader
    from shapesense.host.messages import SCHEMA_PATH

    if SENT_SCHEMA is None:
        schema = json.loads(SCHEMA_PATH.read_text())
        SENT_SCHEMA = fastjsonschema.compile({**schema, "anyOf": [{"$ref": "#/$defs/message"}]})
    return SENT_SCHEMA


def check_sent(message: dict) -> dict:
    """The message, after checking it against the shipped schema (AssertionError if it breaks it):
    every line the daemon sends the tests is one the schema describes."""
    import fastjsonschema

    try:
        sent_schema()(message)
    except fastjsonschema.JsonSchemaException as exc:
        raise AssertionError(f"the daemon sent a line the schema does not describe ({exc}): {message}") from None
    return message


class LineClient:
    """A raw socket client reading newline-delimited JSON; every line it reads is checked against the schema."""

    def __init__(self, path: Path, timeout: float = 5.0):
        sent_schema()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        self.sock.connect(str(path))
        self.buffer = b""

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def send(self, obj: dict) -> None:
        self.send_raw((json.dumps(obj) + "\n").encode())

    def receive(self) -> dict:
        while b"\n" not in self.buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\n", 1)
        return check_sent(json.loads(line))

    def until(self, predicate, timeout: float = 5.0) -> dict:
        """The first message satisfying predicate."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            message = self.receive()
            if predicate(message):
                return message
        raise TimeoutError("no matching message")

    def close(self) -> None:
        self.sock.close()


def shapes(client: LineClient, count: int, timeout: float = 10.0) -> list[dict]:
    """The next `count` SHAPE messages (fewer if `timeout` passes first), other messages skipped."""
    out, deadline = [], time.monotonic() + timeout
    while len(out) < count and time.monotonic() < deadline:
        message = client.receive()
        if message["class"] == "SHAPE":
            out.append(message)
    return out
