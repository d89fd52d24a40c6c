"""Firmware clock → host clock, from PING/PONG round trips: what the daemon keeps and serves (CLOCK), and
what commissioning pairs camera frames with.

Each PING carries the host's send time; the PONG carries the MCU's µs counter when it answered. With the
host receive time, the MCU time corresponds to the host time at the middle of the round trip, within half
the round-trip time. The fit keeps the fastest quarter of the round trips (least queueing; of fewer than 8,
those within FAST_MARGIN_S of the fastest) and fits
host = a + b · mcu (b absorbs the resonator's error). The 32-bit µs counter wraps every 71.6 min and is
unwrapped against the previous value. One ClockSync is one connection: the MCU clock restarts with the
board, so a reconnection needs a new one.

Thread-safe: the link thread adds round trips while another thread fits (a fit that read the three lists
one after the other while they grew crashed a commissioning run with mismatched shapes).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from shapesense.host import protocol as p
from shapesense.host.socket_json import error

WRAP_US = 1 << 32
PING_PERIOD_S = 0.2
FAST_MARGIN_S = 0.001  # with fewer than 8 round trips, those this close to the fastest are fitted


@dataclass(frozen=True)
class ClockMapping:
    """host seconds = host_ref_s + rate · (mcu_time_us − mcu_ref_us, as a signed 32-bit difference) · 1e-6."""

    mcu_ref_us: int  # a raw 32-bit firmware timestamp (the latest PONG's)
    host_ref_s: float  # its time on the host clock the round trips were timed with
    rate: float  # host seconds per MCU second
    uncertainty_s: float  # half the fastest round trip
    round_trips: int

    def to_host(self, mcu_time_us: np.ndarray | int) -> np.ndarray:
        """Raw 32-bit firmware timestamps within ±35 min of the reference -> host seconds."""
        raw = np.asarray(mcu_time_us, np.int64)
        delta = (raw - self.mcu_ref_us + (1 << 31)) % WRAP_US - (1 << 31)
        return self.host_ref_s + self.rate * delta * 1e-6


class ClockSync:
    """Collects (host send, host receive, mcu µs) round trips of one connection and maps MCU times to host.

    window: keep only the latest round trips (a daemon runs for months); None keeps all.
    """

    def __init__(self, window: int | None = None):
        self._lock = threading.Lock()
        self._trips: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=window)
        self._last_raw: int | None = None
        self._wraps = 0

    def unwrap(self, mcu_us: int) -> float:
        """A raw 32-bit µs reading as seconds on a continuous MCU clock (readings must come roughly in order)."""
        with self._lock:
            return self._unwrap(mcu_us)

    def _unwrap(self, mcu_us: int) -> float:
        if self._last_raw is not None and mcu_us < self._last_raw - WRAP_US // 2:
            self._wraps += 1
        self._last_raw = mcu_us
        return (mcu_us + self._wraps * WRAP_US) / 1e6

    def add(self, host_send_s: float, host_receive_s: float, mcu_us: int) -> None:
        """One PING/PONG round trip."""
        with self._lock:
            self._trips.append((host_send_s, host_receive_s, self._unwrap(mcu_us)))

    def __len__(self) -> int:
        return len(self._trips)

    def _snapshot(self) -> np.ndarray:
        """(K, 3) send, receive, unwrapped mcu: one consistent copy."""
        with self._lock:
            return np.array(self._trips, np.float64).reshape(-1, 3)

    def fit(self) -> tuple[float, float]:
        """(a, b) of host = a + b · mcu, from the fastest round trips; ValueError with fewer than 2."""
        return _fit(self._snapshot())

    def uncertainty_s(self) -> float:
        """Half the fastest round trip: the bound on the offset error."""
        trips = self._snapshot()
        return float(np.min(trips[:, 1] - trips[:, 0]) / 2) if len(trips) else float("inf")

    def mapping(self) -> ClockMapping:
        """The current fit as a mapping of raw firmware timestamps; ValueError with fewer than 2 round trips."""
        with self._lock:
            trips = np.array(self._trips, np.float64).reshape(-1, 3)
            last_raw, wraps = self._last_raw, self._wraps
        a, b = _fit(trips)
        ref_s = (last_raw + wraps * WRAP_US) / 1e6
        return ClockMapping(last_raw, a + b * ref_s, b, float(np.min(trips[:, 1] - trips[:, 0]) / 2), len(trips))


def _fit(trips: np.ndarray) -> tuple[float, float]:
    if len(trips) < 2:
        raise ValueError(f"clock sync needs at least two PING/PONG round trips (has {len(trips)})")
    send, receive, mcu = trips.T
    rtt = receive - send
    # a late answer is late on both legs' clocks at once (the PONG is stamped late): the middle of a slow round
    # trip is not its MCU time, so only the fast ones are fitted: the fastest quarter, or, of the few trips of
    # a connection's first seconds, those within 1 ms of the fastest (queueing only ever adds)
    keep = rtt <= np.quantile(rtt, 0.25) if len(rtt) >= 8 else rtt <= rtt.min() + FAST_MARGIN_S
    middle = (send + receive)[keep] / 2
    if np.ptp(mcu[keep]) < 1.0:  # too short a span for a slope: offset only
        return float(np.mean(middle - mcu[keep])), 1.0
    b, a = np.polyfit(mcu[keep], middle, 1)
    return float(a), float(b)


class Pinger:
    """Sends a PING every `period_s` while the link is connected and fits the PONGs: the current connection's
    ClockSync (a new one on every connection: the board's clock restarts with it)."""

    def __init__(self, send: Callable[[bytes], None], period_s: float = PING_PERIOD_S, window: int | None = None):
        self.send, self.period_s, self.window = send, period_s, window
        self.sync = ClockSync(window)
        self._pending: dict[int, float] = {}  # PING payload -> send time (monotonic)
        self._next = 0.0

    def restart(self) -> ClockSync:
        """A new connection: forget the round trips of the previous one."""
        self.sync, self._pending, self._next = ClockSync(self.window), {}, 0.0
        return self.sync

    def poll(self, connected: bool) -> None:
        """Sends a PING when one is due (call it often)."""
        now = time.monotonic()
        if connected and now >= self._next:
            self._next = now + self.period_s
            stamp = time.monotonic_ns()
            if len(self._pending) > 64:  # answers that never came (a replug, a corrupted frame)
                self._pending.clear()
            self._pending[stamp] = now
            self.send(p.encode_frame(p.ping_command(stamp)))

    def on_reply(self, message: p.Message, arrival_mono: float) -> bool:
        """Takes a PONG to one of our PINGs (True), ignores anything else (False)."""
        if isinstance(message, p.Pong) and message.host_time in self._pending:
            self.sync.add(self._pending.pop(message.host_time), arrival_mono, message.mcu_time_us)
            return True
        return False


def clock_reply(sync: ClockSync, connection: int) -> dict:
    """The socket API's CLOCK reply (host/SOCKET_API.md) for the current connection, or an ERROR."""
    try:
        m = sync.mapping()
    except ValueError as exc:
        return error("not_ready", f"no clock mapping yet: {exc}; ask again in a second")
    return {
        "class": "CLOCK",
        "connection": connection,
        "mcu_ref_us": m.mcu_ref_us,
        "host_ref_s": round(m.host_ref_s, 6),
        "rate": round(m.rate, 9),
        "uncertainty_s": round(m.uncertainty_s, 6),
        "round_trips": m.round_trips,
        "clock": "monotonic",
        "wall_minus_monotonic_s": round(time.time() - time.monotonic(), 6),
    }
