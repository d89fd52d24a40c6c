"""Daemon benchmark on the twin (``make bench``): latency, highest drop-free rate, CPU and memory.

Three processes share the machine, as in the field: the virtual patch (its own process, so its physics
does not hold this one's interpreter lock), the daemon (a real `shapesense run` with the shipped base
model), and the clients (this process). Latency is from the frame's last byte leaving the virtual device
to the SHAPE line arriving at a client, both on CLOCK_MONOTONIC (time.monotonic is system-wide).
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.host import protocol_constants as pc
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.host.run_cli import spawn_daemon

BASE_MODEL = Path(os.environ.get("SHAPESENSE_BENCH_MODEL", SHIPPED_BASE_MODEL))
SERIAL_LIMIT_FPS = pc.BAUD_RATE / 10 / 32  # 8N1 at 250000 baud, 32-byte sample frames: 781 frames/s
RATE_HZ = 80
RUN_S = 10.0  # each run (3 s in a quick one)
RUNS = 3  # per case, the median reported (one in a quick run)
CLIENTS = (1, 50)  # the cases (1 and 5 in a quick run)
SWEEP_HZ = (200, 400, 600, 800, 1000, 1500)  # the rate sweep's frame rates (400 and 800 in a quick run)


class DeviceProcess:
    """The virtual patch in a child process (shapesense.sim.devices.bench_device), asked over a pipe."""

    def __init__(self, link: Path, rate: float, history: int, faulty: bool = False, patch_id: str = ""):
        args = [sys.executable, "-m", "shapesense.sim.devices.bench_device", str(link), str(rate), str(history)]
        args += (["faulty"] if faulty else []) + ([f"id={patch_id}"] if patch_id else [])
        self.process = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if self.process.stdout.readline().strip() != "ready":
            self.process.kill()
            raise RuntimeError("the virtual patch did not start")

    def ask(self, what: str):
        """'sequence' (frames sent so far) or 'sent' ({sequence: monotonic time its last byte was written})."""
        self.process.stdin.write(what + "\n")
        self.process.stdin.flush()
        answer = json.loads(self.process.stdout.readline())
        return {int(seq): t for seq, t in answer} if what.startswith("sent") else answer  # 'unplug', 'plug': "ok"

    def close(self) -> None:
        try:
            self.process.stdin.write("stop\n")
            self.process.stdin.close()
            self.process.wait(5)
        except (OSError, subprocess.TimeoutExpired):
            self.process.kill()


def watching_socket(path: Path, selector: selectors.BaseSelector) -> socket.socket:
    """A non-blocking client of the daemon's socket that has sent WATCH, registered for reading."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(path))
    s.sendall(b'{"class":"WATCH","enable":true}\n')
    s.setblocking(False)
    selector.register(s, selectors.EVENT_READ)
    return s


class _Clients:
    """N watching socket clients read by one selector; records (seq, arrival) per client."""

    def __init__(self, path: Path, count: int):
        self.selector = selectors.DefaultSelector()
        self.buffers: dict[socket.socket, bytes] = {}
        self.arrivals: dict[socket.socket, list[tuple[int, float]]] = {}
        self.chunks: dict[socket.socket, list[tuple[bytes, float]]] = {}
        for _ in range(count):
            s = watching_socket(path, self.selector)
            self.buffers[s], self.arrivals[s], self.chunks[s] = b"", [], []

    def pump(self, seconds: float) -> None:
        """Reads every client for `seconds`."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            ready = self.selector.select(timeout=min(left, 0.05))
            arrived = time.monotonic()  # the bytes are in these clients' buffers and the reader is awake
            for key, _ in ready:
                s = key.fileobj
                try:
                    chunk = s.recv(1 << 16)
                except BlockingIOError:
                    continue
                self.chunks[s].append((chunk, arrived))  # parsed later: reading stays cheap

    def pump_until_streaming(self, timeout_s: float) -> None:
        """Reads until every client has had a SHAPE (RuntimeError after timeout_s)."""
        deadline = time.monotonic() + timeout_s
        while not all(self.arrivals.values()):
            if time.monotonic() > deadline:
                raise RuntimeError("the daemon sent no shapes")
            self.pump(0.1)
            self.parse()

    def parse(self) -> None:
        """Turns received chunks into (seq, arrival) pairs, each line timed by the chunk that completed it."""
        for s, chunks in self.chunks.items():
            for chunk, arrived in chunks:
                *lines, self.buffers[s] = (self.buffers[s] + chunk).split(b"\n")
                for line in lines:
                    if line.startswith(b'{"class":"SHAPE"'):
                        self.arrivals[s].append((json.loads(line)["seq"], arrived))
            chunks.clear()

    def close(self) -> None:
        for s in self.buffers:
            s.close()


def request_reply(path: Path, request: dict) -> dict:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5)
        s.connect(str(path))
        s.sendall((json.dumps(request) + "\n").encode())
        buffer = b""
        while True:
            buffer += s.recv(1 << 16)
            for line in buffer.split(b"\n")[:-1]:
                message = json.loads(line)
                if message.get("class") == request["class"]:
                    return message


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _session(tmp: Path, rate: float, clients: int, seconds: float) -> dict:
    """One daemon run at a frame rate with N clients; latency, drops, CPU, memory."""
    link, sock = tmp / f"tty{rate:.0f}-{clients}", tmp / f"s{rate:.0f}-{clients}.sock"
    patch = DeviceProcess(link, rate, history=int(rate * (seconds + 10)))
    try:
        daemon = spawn_daemon(link, sock, BASE_MODEL, tmp, env={**os.environ, "OMP_NUM_THREADS": "1"})
        try:
            readers = _Clients(sock, clients)
            readers.pump_until_streaming(20.0)
            readers.pump(1.0)  # settle: the frames queued while the daemon connected are drained
            readers.parse()
            for arrivals in readers.arrivals.values():
                arrivals.clear()
            cpu0, t0 = proc_cpu_s(daemon.pid), time.monotonic()
            readers.pump(seconds)
            cpu1, t1 = proc_cpu_s(daemon.pid), time.monotonic()
            readers.pump(0.5)
            readers.parse()
            stats = request_reply(sock, {"class": "STATS"})
            maps = Path(f"/proc/{daemon.pid}/maps").read_text()
            rss = rss_mb(daemon.pid)
            # the window: frames whose last byte left the patch while every client was being read
            sent = {seq: t for seq, t in patch.ask("sent").items() if t0 <= t <= t1}
            latencies, missing = [], 0
            for arrivals in readers.arrivals.values():
                got = dict(arrivals)
                for seq, t in sent.items():
                    if seq in got:
                        latencies.append(got[seq] - t)
                    else:
                        missing += 1
            readers.close()
        finally:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(timeout=10)
    finally:
        patch.close()
    lat = np.array(latencies) * 1e3 if latencies else np.array([np.nan])
    return {
        "rate_hz": rate,
        "clients": clients,
        "frames": len(sent),
        "achieved_fps": round(len(sent) / (t1 - t0), 1),  # what the patch really sent (it can fall behind)
        "latency_ms": {"p50": round(float(np.median(lat)), 3), "p99": round(float(np.percentile(lat, 99)), 3)},
        "missing_at_clients": missing,
        "line_drops": stats["line_drops"],
        "client_drops": stats["client_drops"],
        "cpu_percent_of_a_core": round(100 * (cpu1 - cpu0) / (t1 - t0), 1),
        "rss_mb": round(rss, 1),
        "torch_loaded": "libtorch" in maps,
        "opencv_loaded": "cv2" in maps,
    }


def _median_run(runs: list[dict]) -> dict:
    """The run with the median p99 latency, with every run's p99 and CPU (the machine's noise shows there)."""
    ordered = sorted(runs, key=lambda r: r["latency_ms"]["p99"])
    return {
        **ordered[len(ordered) // 2],
        "p99_ms_of_runs": [r["latency_ms"]["p99"] for r in runs],
        "cpu_percent_of_runs": [r["cpu_percent_of_a_core"] for r in runs],
    }


def run_benchmark(quick: bool = False) -> dict:
    """80 Hz with 1 and 50 clients (three runs each, the median run reported); a rate sweep for drops."""
    seconds, runs = (3.0, 1) if quick else (RUN_S, RUNS)
    few, many = (1, 5) if quick else CLIENTS
    with tempfile.TemporaryDirectory(prefix="shapesense-bench-") as tmp:
        tmp_path = Path(tmp)
        result = {
            "at_80hz_1_client": _median_run([_session(tmp_path, RATE_HZ, few, seconds) for _ in range(runs)]),
            "at_80hz_50_clients": _median_run([_session(tmp_path, RATE_HZ, many, seconds) for _ in range(runs)]),
        }
        sweep = {}
        for rate in (400, 800) if quick else SWEEP_HZ:
            run = _session(tmp_path, rate, 1, 2.0 if quick else 5.0)
            sweep[str(rate)] = run
        result["rate_sweep"] = sweep
    clean = [v["achieved_fps"] for v in sweep.values() if v["missing_at_clients"] == 0 and v["line_drops"] == 0]
    result["highest_rate_without_drops_hz"] = max(clean) if clean else None
    result["serial_line_limit_fps"] = round(SERIAL_LIMIT_FPS, 1)
    return result


def summary(result: dict) -> str:
    """Human-readable lines for the terminal."""
    lines = []
    for key in ("at_80hz_1_client", "at_80hz_50_clients"):
        r = result[key]
        lines.append(
            f"{r['clients']:2d} client(s) at 80 Hz: latency p50 {r['latency_ms']['p50']:.2f} ms, p99 "
            f"{r['latency_ms']['p99']:.2f} ms (runs: {r['p99_ms_of_runs']}); CPU {r['cpu_percent_of_a_core']} % of a "
            f"core (runs: {r['cpu_percent_of_runs']}), RSS {r['rss_mb']} MB, "
            f"missing {r['missing_at_clients']}, torch loaded: {r['torch_loaded']}"
        )
    for rate, r in result["rate_sweep"].items():
        lines.append(
            f"{rate:>5} frames/s asked, {r['achieved_fps']} sent: missing {r['missing_at_clients']}, "
            f"line drops {r['line_drops']}, "
            f"p99 {r['latency_ms']['p99']:.2f} ms, CPU {r['cpu_percent_of_a_core']} %"
        )
    lines.append(
        f"highest rate sent without drops: {result['highest_rate_without_drops_hz']} frames/s "
        f"(serial line at 250000 baud: {result['serial_line_limit_fps']} frames/s)"
    )
    return "\n".join(lines)
