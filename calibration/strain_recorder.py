"""Records the patch's strain stream for commissioning, with each sample's time on the host's monotonic clock.

Two sources, one log:
- `DaemonStrainRecorder(socket)`: a client of the running daemon (the one owner of the serial port, as
  gpsd is): it watches raw counts with the firmware's timestamps and asks the daemon for its device→host
  clock mapping (CLOCK, host/SOCKET_API.md) every half second. Apps keep their shapes meanwhile.
- `StrainRecorder(port)`: the serial port itself, through the daemon's `PatchLink`, pinging every 0.2 s
  (a bench with no daemon).

Each sample's host time is its MCU timestamp mapped through the clock mapping of the connection it came in
(the board's clock restarts with every reconnection, so each connection has its own), so USB and OS latency
jitter do not enter the pairing with camera frames.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapesense.host import protocol as p
from shapesense.host.clock_sync import ClockMapping, ClockSync, Pinger
from shapesense.host.errors import ShapeSenseError
from shapesense.host.serial_link import PatchLink

CLOCK_PERIOD_S = 0.5  # how often the daemon client asks for the clock mapping
STALL_S = 2.0  # no strain frame for this long: the patch is gone (unplugged, reset, the daemon lost it)


class StreamLostError(ShapeSenseError, OSError):
    """The strain stream stopped mid-collection (an unplug): what was collected so far is saved."""


@dataclass
class StrainLog:
    """A recorded stream: host times (N,) s (monotonic clock), counts (N, 6), sequence numbers, status masks."""

    times_s: np.ndarray
    counts: np.ndarray
    sequence: np.ndarray
    ok: np.ndarray  # (N,) bool: all channels (but the ignored ones) fresh, none saturated or timed out
    arrival_s: np.ndarray  # host arrival times, for comparison
    mcu_s: np.ndarray  # the firmware's timestamps, unwrapped within each connection, s
    patch_id: str
    sync_uncertainty_s: float
    saturated: np.ndarray | None = None  # (N,) bool: a channel (but the ignored ones) at the ADC's limit


class _Samples:
    """Samples by connection and each connection's clock mapping; appended by one thread, read by another."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._rows: list[tuple[int, int, float, float, tuple[int, ...], int, bool, bool]] = []
        self._columns: tuple | None = None  # the rows converted so far, as arrays (log)
        self._unwrap: dict[int, ClockSync] = {}
        self.mappings: dict[int, ClockMapping] = {}
        self.patch_id = ""
        self.check = None  # a GaugeCheck (calibration/gauge_check.py) fed every sample, when set
        self.ignored_mask = 0  # channels left out (excluded gauges): their status does not make a sample bad
        self.last_arrival: float | None = None  # host monotonic time of the latest sample

    def stalled(self, limit_s: float = STALL_S) -> str | None:
        """Why the stream has stopped (no sample for limit_s), or None while it flows."""
        if self.last_arrival is None:
            return None
        silent = time.monotonic() - self.last_arrival
        if silent <= limit_s:
            return None
        return f"no strain frame from the patch for {silent:.1f} s (unplugged, reset or powered off?)"

    def add(self, connection: int, mcu_us: int, arrival: float, counts, sequence: int, masks: tuple) -> None:
        """One sample of `connection`; masks: its (fresh, timeout, saturated) channel masks. The sample is good
        (`ok`) when every channel not ignored is fresh, answered and not saturated."""
        fresh, timeout, saturated = masks
        if self.check is not None:
            self.check.add(counts, timeout, saturated, arrival)
        self.last_arrival = arrival
        used = 0x3F & ~self.ignored_mask
        ok = fresh & used == used and not (timeout | saturated) & used
        with self._lock:
            unwrap = self._unwrap.get(connection)
            if unwrap is None:  # a new connection (not setdefault: that builds a ClockSync for every sample)
                unwrap = self._unwrap[connection] = ClockSync()
            mcu_s = unwrap.unwrap(mcu_us)
            self._rows.append((connection, mcu_us, mcu_s, arrival, tuple(counts), sequence, ok, bool(saturated & used)))

    def log(self) -> StrainLog:
        """The samples whose connection has a clock mapping, in time order (ValueError when none has).

        Rows become arrays once each (a session's log grows to tens of thousands of rows, and collection asks
        for it every frame); only the times are mapped again each call, through the latest clock mappings."""
        with self._lock:
            new, mappings = self._rows[len(self._columns[0]) if self._columns else 0 :], dict(self.mappings)
            if new:
                self._columns = _append_columns(self._columns, new)
            columns = self._columns
        if columns and len(columns[0]) and not mappings:
            raise ValueError("clock sync needs at least two PING/PONG round trips")
        if not columns:
            columns = _append_columns(None, [])
        connection, raw, mcu_s, arrival, counts, sequence, ok, saturated = columns
        mapped = np.isin(connection, list(mappings))
        times = np.zeros(int(mapped.sum()))
        for c, mapping in mappings.items():
            times[connection[mapped] == c] = mapping.to_host(raw[mapped][connection[mapped] == c])
        order = np.argsort(times, kind="stable")
        uncertainty = max((m.uncertainty_s for m in mappings.values()), default=float("inf"))
        return StrainLog(
            times[order],
            counts[mapped][order],
            sequence[mapped][order],
            ok[mapped][order],
            arrival[mapped][order],
            mcu_s[mapped][order],
            self.patch_id,
            uncertainty,
            saturated[mapped][order],
        )


def _append_columns(columns: tuple | None, rows: list[tuple]) -> tuple:
    """The rows (connection, raw µs, mcu s, arrival, counts, sequence, ok, saturated) appended to the column
    arrays."""
    fresh = (
        np.array([r[0] for r in rows], np.int64),
        np.array([r[1] for r in rows], np.int64),
        np.array([r[2] for r in rows], np.float64),
        np.array([r[3] for r in rows], np.float64),
        np.array([r[4] for r in rows], np.int64).reshape(-1, 6),
        np.array([r[5] for r in rows], np.int64),
        np.array([r[6] for r in rows], bool),
        np.array([r[7] for r in rows], bool),
    )
    if columns is None:
        return fresh
    return tuple(np.concatenate([a, b]) for a, b in zip(columns, fresh, strict=True))


class StrainRecorder:
    """Records from the serial port itself until stop() (no daemon may hold the port)."""

    def __init__(self, port: str):
        self.samples = _Samples()
        self._stop = threading.Event()
        self.link = PatchLink(port, self._on_samples, self._on_event, on_reply=self._on_reply)
        self.pinger = Pinger(self.link.send)
        self.connected = threading.Event()
        self.synced = threading.Event()  # a clock mapping exists (two ping round trips)
        self.events: list[tuple[str, dict]] = []
        self._connection = 0
        self._thread = threading.Thread(target=self._run, name="strain-recorder", daemon=True)

    def start(self, timeout_s: float = 10.0) -> StrainRecorder:
        """Starts recording; waits until the patch is connected and its clock mapped (TimeoutError otherwise):
        a log asked for before the first two ping round trips could map no sample."""
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        if not self.connected.wait(timeout_s):
            self.stop()
            raise TimeoutError(f"no patch answered on {self.link.port_arg} within {timeout_s} s")
        if not self.synced.wait(max(0.0, deadline - time.monotonic())):
            self.stop()
            raise TimeoutError(f"the patch on {self.link.port_arg} answered no clock ping within {timeout_s} s")
        return self

    def stop(self) -> StrainLog:
        """Stops and returns the log (samples mapped to host time)."""
        self._stop.set()
        self._thread.join(timeout=5)
        return self.log()

    def log(self) -> StrainLog:
        """The samples so far, mapped to host time (ValueError before two ping round trips)."""
        return self.samples.log()

    def fault(self) -> str | None:
        """Why the strain stream has stopped, or None while it flows."""
        return self.samples.stalled()

    def _run(self) -> None:
        self.link.run(self._stop.is_set, self._idle)

    def _idle(self) -> None:
        self.pinger.poll(self.link.connected)

    def _on_event(self, kind: str, details: dict) -> None:
        self.events.append((kind, details))
        if kind == "connected":
            self._connection = details["connection"]
            self.pinger.restart()
            self.samples.patch_id = details["patch_id"]
            self.connected.set()

    def _on_reply(self, message: p.Message, arrival_mono: float) -> None:
        if self.pinger.on_reply(message, arrival_mono):
            try:
                self.samples.mappings[self._connection] = self.pinger.sync.mapping()
                self.synced.set()
            except ValueError:
                pass  # the first round trip of this connection

    def _on_samples(self, samples: list[p.Sample], _wall: float, arrival_mono: float) -> None:
        for s in samples:
            masks = (s.fresh_mask, s.timeout_mask, s.saturated_mask)
            self.samples.add(self._connection, s.mcu_time_us, arrival_mono, s.readings, s.sequence, masks)
        self._idle()


WATCH_FIELDS = ["seq", "mcu_time_us", "strain_raw", "flags", "patch_id"]


class DaemonStrainRecorder:
    """Records through the running daemon's socket until stop(): raw counts and the daemon's clock mapping."""

    def __init__(self, socket_path: str | Path):
        self.path = str(socket_path)
        self.samples = _Samples()
        self._stop = threading.Event()
        self.connected = threading.Event()  # the daemon has a patch, a clock mapping and a first sample
        self.events: list[dict] = []
        self.error: str | None = None
        self._connection: int | None = None
        self._pending: list[tuple[dict, float]] = []
        self._sock: socket.socket | None = None
        self._thread = threading.Thread(target=self._run, name="daemon-strain-recorder", daemon=True)

    def start(self, timeout_s: float = 10.0) -> DaemonStrainRecorder:
        """Connects and starts recording; waits for a patch and a clock mapping (TimeoutError otherwise)."""
        try:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self._sock.settimeout(2.0)
            self._sock.connect(self.path)
        except OSError as exc:
            raise OSError(f"cannot reach the daemon at {self.path}: {exc} (is `shapesense run` running?)") from exc
        self._thread.start()
        if not self.connected.wait(timeout_s):
            self.stop()
            raise TimeoutError(
                f"the daemon at {self.path} gave no clock mapping within {timeout_s} s: "
                f"{self.error or 'is a patch connected?'}"
            )
        return self

    def stop(self) -> StrainLog:
        """Stops and returns the log."""
        self._stop.set()
        self._thread.join(timeout=5)
        if self._sock is not None:
            self._sock.close()
        return self.log()

    def log(self) -> StrainLog:
        """The samples so far, mapped to host time."""
        return self.samples.log()

    def fault(self) -> str | None:
        """Why the strain stream has stopped (the daemon lost the patch, or the daemon is gone), or None."""
        if self.error and not self._thread.is_alive():
            return self.error
        stalled = self.samples.stalled()
        lost = [e for e in self.events if e.get("event") == "disconnected"]
        if stalled and lost:
            return f"{stalled}; the daemon reports the patch disconnected from {lost[-1].get('port', 'its port')}"
        return stalled

    def _add(self, message: dict, arrival: float) -> None:
        flags = message["flags"]
        masks = (flags["fresh"], flags["timeout"], flags["saturated"])
        raw, seq = message["strain_raw"], message["seq"]
        self.samples.add(self._connection, message["mcu_time_us"], arrival, raw, seq, masks)
        if self._connection in self.samples.mappings:
            self.connected.set()  # a patch, a clock mapping and a first sample

    def _send(self, request: dict) -> None:
        self._sock.sendall((json.dumps(request) + "\n").encode())

    def _run(self) -> None:
        sock, rest, next_clock = self._sock, b"", 0.0
        try:
            self._send({"class": "WATCH", "enable": True, "fields": WATCH_FIELDS})
            while not self._stop.is_set():
                if time.monotonic() >= next_clock:  # quickly until the first mapping, then every 0.5 s
                    next_clock = time.monotonic() + (CLOCK_PERIOD_S if self.samples.mappings else 0.1)
                    self._send({"class": "CLOCK"})
                try:
                    chunk = sock.recv(1 << 16)
                except TimeoutError:
                    continue
                if not chunk:
                    self.error = "the daemon closed the connection"
                    return
                arrival = time.monotonic()
                *lines, rest = (rest + chunk).split(b"\n")
                for line in lines:
                    self._handle(json.loads(line), arrival)
        except (OSError, ValueError) as exc:
            self.error = f"connection to the daemon failed: {exc}"

    def _handle(self, message: dict, arrival: float) -> None:
        kind = message.get("class")
        if kind == "SHAPE":
            self.samples.patch_id = message.get("patch_id", "")
            if self._connection is None:  # which connection is not known before the first CLOCK reply
                self._pending.append((message, arrival))
            else:
                self._add(message, arrival)
        elif kind == "CLOCK":
            if self._connection is None or message["connection"] > self._connection:
                self._connection = message["connection"]
            fields = ("mcu_ref_us", "host_ref_s", "rate", "uncertainty_s", "round_trips")
            self.samples.mappings[message["connection"]] = ClockMapping(*(message[f] for f in fields))
            for shape, arrived in self._pending:  # no DEVICE connected came between: the same connection
                self._add(shape, arrived)
            self._pending = []
        elif kind == "DEVICE":
            self.events.append(message)
            if message.get("event") == "connected":
                self._connection, self._pending = message["connection"], []  # those were the previous one's
        elif kind == "ERROR":
            self.error = message.get("message")
