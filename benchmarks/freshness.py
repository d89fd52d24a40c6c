"""Freshness benchmark (``make bench``): how old the shape an app reads is, for apps that read slower than the
patch streams.

A real `shapesense run` on the Unix socket and TCP, the virtual patch at 80 Hz in its own process, and plain
socket clients (no project code but the last kind), each on its own connection, reading at 25 or 12 reads a
second, full or compact (`fields` seq, host_time) shapes, WATCH at the full rate:
- "newest waiting": at each read, everything waiting on the socket, the newest SHAPE kept (SOCKET_API.md,
  "Freshness");
- "POLL": a POLL request at each read, its reply's shape;
- "client latest()": `ShapeClient.start()` then `latest()` (host/client.py);
- "one line a read": the naive reader, one line from a buffered file per read (what the doc says not to do):
  shown for its bound, it has no target.
Age = the wall clock at the read minus the shape's `host_time` (when its frame reached the host); the readers
are threads of one Python process, so the age also holds their wait for the interpreter. Targets (issue 35):
p99 ≤ 45 ms for the first and third kinds, POLL ≤ 15 ms (a POLL's shape is at most about half a frame period
old when the daemon sends it: SOCKET_API.md); none grows.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from shapesense.benchmarks.daemon import BASE_MODEL, DeviceProcess
from shapesense.host.client import ShapeClient
from shapesense.host.run_cli import spawn_daemon

RATE_HZ = 80.0
READ_RATES = (25.0, 12.0)
COMPACT = ["seq", "host_time"]
KINDS = ("newest waiting", "POLL", "client latest()", "one line a read")
TARGET_P99_MS = {"newest waiting": 45.0, "POLL": 15.0, "client latest()": 45.0}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _connect(address) -> socket.socket:
    family = socket.AF_UNIX if isinstance(address, str) else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.settimeout(10)
    sock.connect(address)
    return sock


def _line(file) -> dict:
    line = file.readline()
    if not line:
        raise ConnectionError("the daemon closed the connection")
    return json.loads(line)


def _watch(fields) -> bytes:
    return (json.dumps({"class": "WATCH", **({"fields": fields} if fields else {})}) + "\n").encode()


class _Reader(threading.Thread):
    """One app: reads at `rate` per second for `seconds`, noting the age of the shape each read gave."""

    def __init__(self, kind: str, address, fields, rate: float, seconds: float):
        super().__init__(daemon=True)
        self.kind, self.address, self.fields, self.rate, self.seconds = kind, address, fields, rate, seconds
        self.ages_s: list[float] = []
        self.error: str | None = None

    def run(self) -> None:
        try:
            read = self._open()
            start = next_read = time.monotonic()
            while (now := time.monotonic()) - start < self.seconds:
                if next_read > now:
                    time.sleep(next_read - now)
                next_read += 1.0 / self.rate
                shape = read()
                if shape is not None:
                    self.ages_s.append(time.time() - shape["host_time"])
        except (OSError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def _open(self):
        """Connects as this kind of app does; returns its read(), the shape that read gives the app."""
        if self.kind == "client latest()":
            host_port = self.address if isinstance(self.address, str) else f"{self.address[0]}:{self.address[1]}"
            client = ShapeClient(host_port)
            client.connect()
            client.start(fields=self.fields)
            return client.latest
        sock = _connect(self.address)
        file = sock.makefile("rb")
        _line(file)  # VERSION
        if self.kind == "POLL":
            poll = (json.dumps({"class": "POLL", **({"fields": self.fields} if self.fields else {})}) + "\n").encode()

            def read_poll():
                sock.sendall(poll)
                while (message := _line(file))["class"] != "POLL":
                    pass
                return message["shape"]

            return read_poll
        sock.sendall(_watch(self.fields))
        if self.kind == "one line a read":

            def read_line():
                while (message := _line(file))["class"] != "SHAPE":
                    pass
                return message

            return read_line
        while _line(file)["class"] != "WATCH":
            pass
        sock.setblocking(False)
        state = {"buffer": b"", "newest": None}

        def read_newest():
            while select.select([sock], [], [], 0)[0]:
                chunk = sock.recv(1 << 16)
                if not chunk:
                    raise ConnectionError("the daemon closed the connection")
                *lines, state["buffer"] = (state["buffer"] + chunk).split(b"\n")
                for line in lines:
                    if line.startswith(b'{"class":"SHAPE"'):
                        state["newest"] = line
            return None if state["newest"] is None else json.loads(state["newest"])

        return read_newest


def _case_name(kind: str, transport: str, fields, rate: float) -> str:
    return f"{kind}, {transport}, {'compact' if fields else 'full'}, {rate:g}/s"


def _summary_of(reader: _Reader) -> dict:
    ages = np.array(reader.ages_s) * 1e3  # ms
    if len(ages) < 8:
        return {"reads": len(ages), "error": reader.error or "too few reads"}
    quarter = len(ages) // 4
    return {
        "reads": len(ages),
        "age_ms": {"p50": round(float(np.median(ages)), 1), "p99": round(float(np.percentile(ages, 99)), 1)},
        "first_quarter_median_ms": round(float(np.median(ages[:quarter])), 1),
        "last_quarter_median_ms": round(float(np.median(ages[-quarter:])), 1),
        "error": reader.error,
    }


def run_benchmark(quick: bool = False) -> dict:
    """Every kind of reader, both transports, full and compact shapes, at 25 and 12 reads a second, at once."""
    seconds = 15.0 if quick else 60.0
    with tempfile.TemporaryDirectory(prefix="shapesense-fresh-") as name:
        tmp = Path(name)
        port = _free_port()
        patch = DeviceProcess(tmp / "tty", RATE_HZ, history=int(RATE_HZ * (seconds + 30)))
        try:
            daemon = spawn_daemon(
                tmp / "tty",
                tmp / "s.sock",
                BASE_MODEL,
                tmp,
                env={**os.environ, "OMP_NUM_THREADS": "1"},
                extra=("--tcp", str(port)),
            )
            try:
                with ShapeClient(str(tmp / "s.sock"), timeout=20) as probe:  # the stream is up
                    probe.start()
                    if probe.latest(wait_s=20) is None:
                        raise RuntimeError("the daemon sent no shapes")
                readers = {}
                for transport, address in (("Unix", str(tmp / "s.sock")), ("TCP", ("127.0.0.1", port))):
                    for fields in (None, COMPACT):
                        for rate in READ_RATES:
                            for kind in KINDS:
                                name = _case_name(kind, transport, fields, rate)
                                readers[name] = _Reader(kind, address, fields, rate, seconds)
                for reader in readers.values():
                    reader.start()
                for reader in readers.values():
                    reader.join(seconds + 30)
            finally:
                daemon.send_signal(signal.SIGTERM)
                daemon.wait(timeout=10)
        finally:
            patch.close()
    cases = {name: _summary_of(reader) for name, reader in readers.items()}
    return {"seconds": seconds, "rate_hz": RATE_HZ, "cases": cases, "met": _targets(cases)}


def _targets(cases: dict) -> dict:
    """Per kind with a target: every case's p99 within it; and no case's age growing (last quarter's median
    at most twice the first quarter's plus a frame period)."""
    met = {}
    for kind, limit in TARGET_P99_MS.items():
        p99s = [c["age_ms"]["p99"] for n, c in cases.items() if n.startswith(kind + ",") and "age_ms" in c]
        met[f"{kind} p99 within {limit:g} ms"] = len(p99s) == len(READ_RATES) * 4 and max(p99s) <= limit
    growing = [
        n
        for n, c in cases.items()
        if n.split(",")[0] in TARGET_P99_MS
        and "age_ms" in c
        and c["last_quarter_median_ms"] > 2 * c["first_quarter_median_ms"] + 1e3 / RATE_HZ
    ]
    met["no age grows over the run (the readers with a target)"] = not growing
    return met


def summary(result: dict) -> str:
    """The table (a results file renders it) and the targets."""
    lines = [
        f"{result['seconds']:g} s at {result['rate_hz']:g} Hz, every reader at once; age of the shape each read"
        " gave the app (ms):",
        "",
        "| reader | transport | shape | reads/s | reads | p50 | p99 | median, first quarter → last |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, c in result["cases"].items():
        kind, transport, shape, rate = name.split(", ")
        if "age_ms" not in c:
            lines.append(f"| {kind} | {transport} | {shape} | {rate} | {c['reads']} | – | – | {c['error']} |")
            continue
        lines.append(
            f"| {kind} | {transport} | {shape} | {rate.removesuffix('/s')} | {c['reads']} | {c['age_ms']['p50']} |"
            f" {c['age_ms']['p99']} | {c['first_quarter_median_ms']} → {c['last_quarter_median_ms']} |"
        )
    lines.append("")
    lines += [f"- {name}: {'met' if ok else 'MISSED'}" for name, ok in result["met"].items()]
    return "\n".join(lines)
