"""`make bench` (many_patches): one daemon serving a garment of virtual patches (issue 38's targets).

PATCHES virtual patches at 80 Hz, each in its own process (shapesense.sim.devices.bench_device, its own id),
one real `shapesense run --port … --port …` with the shipped base model, and CLIENTS clients watching every
patch, read by one selector in this process. Per patch and client: the shapes that arrived of the frames
each patch sent in the window; latency from a frame's last byte leaving its patch to the SHAPE line
arriving (CLOCK_MONOTONIC); the daemon's CPU over the window. All of it shares this 2-core machine, so the
figures are the machine's as much as the daemon's: compare runs by the reference workload.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.benchmarks.daemon import BASE_MODEL, DeviceProcess, proc_cpu_s, request_reply, watching_socket
from shapesense.host.run_cli import spawn_daemon

RATE_HZ = 80
PATCHES = 8  # 3 in a quick run
CLIENTS = 50  # 5 in a quick run
RUN_S = 10.0  # 3 s in a quick run
TARGETS = {"cpu_percent_of_a_core": 60.0, "p99_ms": 5.0}


def _read(clients: list, selector: selectors.BaseSelector, seconds: float, chunks: dict) -> None:
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        for key, _ in selector.select(timeout=min(left, 0.05)):
            arrived = time.monotonic()
            try:
                chunks[key.fileobj].append((key.fileobj.recv(1 << 16), arrived))
            except BlockingIOError:
                continue


def _arrivals(chunks: list[tuple[bytes, float]]) -> dict[tuple[str, int], float]:
    """(patch id, seq) -> arrival of every SHAPE line in one client's chunks."""
    out, buffer = {}, b""
    for chunk, arrived in chunks:
        *lines, buffer = (buffer + chunk).split(b"\n")
        for line in lines:
            if line.startswith(b'{"class":"SHAPE"'):
                shape = json.loads(line)
                out[(shape["patch_id"], shape["seq"])] = arrived
    return out


def run_benchmark(quick: bool = False) -> dict:
    """The garment's figures and whether the targets hold."""
    patches, clients, seconds = (3, 5, 3.0) if quick else (PATCHES, CLIENTS, RUN_S)
    ids = [f"P{i + 1}" for i in range(patches)]
    with tempfile.TemporaryDirectory(prefix="shapesense-bench-") as tmp:
        tmp = Path(tmp)
        devices = [
            DeviceProcess(tmp / f"tty{i}", RATE_HZ, int(RATE_HZ * (seconds + 30)), patch_id=pid)
            for i, pid in enumerate(ids)
        ]
        daemon = None
        try:
            ports = [str(tmp / f"tty{i}") for i in range(patches)]
            extra = tuple(a for port in ports[1:] for a in ("--port", port))
            daemon = spawn_daemon(
                Path(ports[0]), tmp / "s.sock", BASE_MODEL, tmp, extra=extra, env={**os.environ, "OMP_NUM_THREADS": "1"}
            )
            selector = selectors.DefaultSelector()
            socks = [watching_socket(tmp / "s.sock", selector) for _ in range(clients)]
            chunks = {s: [] for s in socks}
            deadline = time.monotonic() + 30
            while not all(p["connected"] for p in request_reply(tmp / "s.sock", {"class": "INFO"})["patches"]):
                if time.monotonic() > deadline:
                    raise RuntimeError("not every patch connected")
                _read(socks, selector, 0.2, chunks)
            _read(socks, selector, 1.0, chunks)  # settle
            for s in socks:
                chunks[s].clear()
            cpu0, t0 = proc_cpu_s(daemon.pid), time.monotonic()
            _read(socks, selector, seconds, chunks)
            cpu1, t1 = proc_cpu_s(daemon.pid), time.monotonic()
            _read(socks, selector, 0.5, chunks)
            stats = request_reply(tmp / "s.sock", {"class": "STATS"})
            sent = {
                pid: {seq: t for seq, t in d.ask("sent").items() if t0 <= t <= t1}
                for pid, d in zip(ids, devices, strict=True)
            }
            latencies, missing, per_patch = [], 0, {pid: [] for pid in ids}
            for s in socks:
                got = _arrivals(chunks[s])
                for pid, frames in sent.items():
                    arrived = [got[(pid, seq)] - t for seq, t in frames.items() if (pid, seq) in got]
                    missing += len(frames) - len(arrived)
                    latencies += arrived
                    per_patch[pid].append(len(arrived) / (t1 - t0))
                s.close()
        finally:
            if daemon is not None:
                daemon.send_signal(signal.SIGTERM)
                daemon.wait(timeout=10)
            for d in devices:
                d.close()
    lat = np.array(latencies) * 1e3 if latencies else np.array([np.nan])
    result = {
        "patches": patches,
        "clients": clients,
        "rate_hz": RATE_HZ,
        "seconds": round(t1 - t0, 2),
        "sent_fps_per_patch": {pid: round(len(f) / (t1 - t0), 1) for pid, f in sent.items()},
        "shapes_per_s_to_each_client": {
            pid: round(float(np.min(r)), 1) for pid, r in per_patch.items()
        },  # slowest client
        "latency_ms": {"p50": round(float(np.median(lat)), 3), "p99": round(float(np.percentile(lat, 99)), 3)},
        "missing_at_clients": missing,
        "line_drops": [p["line_drops"] for p in stats["patches"]],
        "client_drops": stats["client_drops"],
        "cpu_percent_of_a_core": round(100 * (cpu1 - cpu0) / (t1 - t0), 1),
        "targets": TARGETS,
    }
    result["met"] = {
        "cpu": result["cpu_percent_of_a_core"] <= TARGETS["cpu_percent_of_a_core"],
        "p99": result["latency_ms"]["p99"] <= TARGETS["p99_ms"],
        "no_frame_lost": missing == 0 and not any(result["line_drops"]),
    }
    return result


def summary(result: dict) -> str:
    """The figures, a line each."""
    return "\n".join(
        [
            f"{result['patches']} patches at {result['rate_hz']} Hz, {result['clients']} clients watching all, "
            f"{result['seconds']} s:",
            f"  daemon CPU {result['cpu_percent_of_a_core']} % of a core (target ≤ "
            f"{TARGETS['cpu_percent_of_a_core']:g}: {'met' if result['met']['cpu'] else 'MISSED'})",
            f"  latency p50 {result['latency_ms']['p50']} ms, p99 {result['latency_ms']['p99']} ms (target ≤ "
            f"{TARGETS['p99_ms']:g}: {'met' if result['met']['p99'] else 'MISSED'})",
            f"  missing at clients {result['missing_at_clients']}, line drops {result['line_drops']}, "
            f"client drops {result['client_drops']} ({'met' if result['met']['no_frame_lost'] else 'MISSED'})",
            f"  sent per patch {result['sent_fps_per_patch']}; to the slowest client "
            f"{result['shapes_per_s_to_each_client']}",
        ]
    )
