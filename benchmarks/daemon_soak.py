"""Daemon soak (``make bench``, daemon_soak): 10 minutes at 80 Hz with 100 clients, line faults, a replug
every minute and a misbehaving client; lost frames, latency, memory and CPU over the whole run.

The virtual patch runs in its own process with line faults (flipped bits, garbage bursts) and is unplugged
for a second every minute; the daemon is a real `shapesense run` with the shipped base model; 100 clients
watch from this process (10 of them record every frame's sequence and arrival time, all 100 count their
shapes); one more client floods the daemon with 20 000 requests every 30 s and never reads a reply.
Reported: frames a watcher missed among those the daemon delivered to any watcher (must be 0), intact
frames the patch sent while plugged that no watcher got, p99 latency of intact frames, the daemon's RSS
growth after the first minute, CPU.
"""

from __future__ import annotations

import os
import selectors
import signal
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.benchmarks.daemon import BASE_MODEL, DeviceProcess, proc_cpu_s, request_reply, rss_mb, watching_socket
from shapesense.host.run_cli import spawn_daemon

CLIENTS = 100
RECORDING = 10
RATE_HZ = 80.0
REPLUG_EVERY_S = 60.0
FLOOD_EVERY_S = 30.0
FLOOD_REQUESTS = 20000  # what the flooding client sends at once, never reading a reply
SOAK_S = 600.0  # the run (70 s in a quick one)
SHAPE_PREFIX = b'{"class":"SHAPE","seq":'


class _Watchers:
    """CLIENTS watching sockets on one selector: all count SHAPE lines, the first RECORDING keep (seq, t)."""

    def __init__(self, path: Path):
        self.selector = selectors.DefaultSelector()
        self.sockets, self.rest, self.counts = [], {}, {}
        self.records: dict[socket.socket, list[tuple[int, float]]] = {}
        for i in range(CLIENTS):
            s = watching_socket(path, self.selector)
            self.sockets.append(s)
            self.rest[s], self.counts[s] = b"", 0
            if i < RECORDING:
                self.records[s] = []

    def pump(self, seconds: float) -> None:
        """Reads every client for `seconds`."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            for key, _ in self.selector.select(timeout=min(left, 0.05)):
                arrived = time.monotonic()
                s = key.fileobj
                try:
                    chunk = s.recv(1 << 17)
                except BlockingIOError:
                    continue
                self.counts[s] += chunk.count(SHAPE_PREFIX)
                if s in self.records:
                    *lines, self.rest[s] = (self.rest[s] + chunk).split(b"\n")
                    for line in lines:
                        if line.startswith(SHAPE_PREFIX):
                            seq = int(line[len(SHAPE_PREFIX) : line.index(b",", len(SHAPE_PREFIX))])
                            self.records[s].append((seq, arrived))

    def close(self) -> None:
        for s in self.sockets:
            s.close()


def _flood(path: Path) -> socket.socket:
    """A client that sends 20 000 requests at once and never reads."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(path))
    s.setblocking(False)
    try:
        s.send(b'{"class":"STATS"}\n' * FLOOD_REQUESTS)
    except BlockingIOError:
        pass
    return s


def run_benchmark(quick: bool = False) -> dict:
    """The soak; quick: 70 s with one replug."""
    duration = 70.0 if quick else SOAK_S
    with tempfile.TemporaryDirectory(prefix="shapesense-soak-") as tmp:
        tmp_path = Path(tmp)
        link, sock = tmp_path / "tty", tmp_path / "s.sock"
        patch = DeviceProcess(link, RATE_HZ, history=int(RATE_HZ * (duration + 30)), faulty=True)
        daemon = spawn_daemon(link, sock, BASE_MODEL, tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"})
        floods, rss, unplugged = [], [], []
        try:
            watchers = _Watchers(sock)
            watchers.pump(3.0)
            start, cpu0 = time.monotonic(), proc_cpu_s(daemon.pid)
            next_replug, next_flood, next_rss = start + REPLUG_EVERY_S, start + 5.0, start
            while (now := time.monotonic()) < start + duration:
                if now >= next_replug:
                    patch.ask("unplug")
                    unplugged.append([now, None])
                    watchers.pump(1.0)
                    patch.ask("plug")
                    unplugged[-1][1] = time.monotonic() + 2.0  # reconnect and HELLO/START
                    next_replug += REPLUG_EVERY_S
                if now >= next_flood:
                    floods.append(_flood(sock))
                    next_flood += FLOOD_EVERY_S
                if now >= next_rss:
                    rss.append((now - start, rss_mb(daemon.pid)))
                    next_rss += 10.0
                watchers.pump(0.2)
            end, cpu1 = time.monotonic(), proc_cpu_s(daemon.pid)
            watchers.pump(1.0)
            stats = request_reply(sock, {"class": "STATS"})
            sent = patch.ask("sent_intact")
        finally:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(timeout=10)
            patch.close()
            for s in floods:
                s.close()
    window = {seq: t for seq, t in sent.items() if start <= t <= end}
    delivered = set()
    for record in watchers.records.values():
        delivered |= {seq for seq, t in record}
    delivered &= set(window)
    missed_by_a_watcher = sum(len(delivered - {seq for seq, _ in rec}) for rec in watchers.records.values())
    counts = list(watchers.counts.values())
    plugged = [seq for seq, t in window.items() if not any(a <= t <= b for a, b in unplugged)]
    latencies = [t - window[seq] for rec in watchers.records.values() for seq, t in rec if seq in window]
    lat = np.array(latencies) * 1e3
    watchers.close()
    after_warmup = [mb for t, mb in rss if t >= 60.0] or [rss[-1][1]]
    return {
        "duration_s": round(end - start, 1),
        "clients": CLIENTS,
        "replugs": len(unplugged),
        "floods": len(floods),
        "intact_frames_sent": len(window),
        "frames_delivered": len(delivered),
        "missed_by_a_watcher": missed_by_a_watcher,
        "shape_count_spread": int(max(counts) - min(counts)),
        "intact_frames_no_watcher_got_while_plugged": len(set(plugged) - delivered),
        "line": {k: stats[k] for k in ("frames", "drops", "crc_errors", "bad_frames", "resyncs", "connects")},
        "client_drops": stats["client_drops"],
        "latency_ms": {"p50": round(float(np.median(lat)), 3), "p99": round(float(np.percentile(lat, 99)), 3)},
        "rss_mb": {"after_1_min": round(after_warmup[0], 1), "end": round(rss[-1][1], 1)},
        "rss_growth_mb": round(rss[-1][1] - after_warmup[0], 1),
        "cpu_percent_of_a_core": round(100 * (cpu1 - cpu0) / (end - start), 1),
    }


def summary(result: dict) -> str:
    """The soak's figures."""
    r = result
    return (
        f"{r['duration_s']} s, {r['clients']} clients, {r['replugs']} replugs, {r['floods']} floods: "
        f"{r['intact_frames_sent']} intact frames sent, {r['frames_delivered']} delivered, missed by a watcher "
        f"{r['missed_by_a_watcher']}, intact and plugged but undelivered "
        f"{r['intact_frames_no_watcher_got_while_plugged']}; line {r['line']}; client drops {r['client_drops']}; "
        f"latency p50 {r['latency_ms']['p50']} ms, p99 {r['latency_ms']['p99']} ms; RSS {r['rss_mb']} "
        f"(growth {r['rss_growth_mb']} MB); CPU {r['cpu_percent_of_a_core']} % of a core"
    )
