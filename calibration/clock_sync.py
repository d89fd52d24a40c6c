"""Firmware clock → host clock, from PING/PONG round trips (the firmware's ping-based clock sync).

Each PING carries the host's send time; the PONG carries the MCU's µs counter when it answered. With the
host receive time, the MCU time corresponds to the host time at the middle of the round trip, within half
the round-trip time. The fit keeps the fastest quarter of the round trips (least queueing) and fits
host = a + b · mcu (b absorbs the crystal's ppm error). The 32-bit µs counter wraps every 71.6 min and is
unwrapped against the previous value.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

WRAP_US = 1 << 32


@dataclass
class ClockSync:
    """Collects (host send, host receive, mcu µs) round trips and maps MCU times to host seconds."""

    sends: list[float] = field(default_factory=list)
    receives: list[float] = field(default_factory=list)
    mcu_s: list[float] = field(default_factory=list)
    _last_raw: int | None = None
    _wraps: int = 0

    def unwrap(self, mcu_us: int) -> float:
        """A raw 32-bit µs reading as seconds on a continuous MCU clock (readings must come roughly in order)."""
        if self._last_raw is not None and mcu_us < self._last_raw - WRAP_US // 2:
            self._wraps += 1
        self._last_raw = mcu_us
        return (mcu_us + self._wraps * WRAP_US) / 1e6

    def add(self, host_send_s: float, host_receive_s: float, mcu_us: int) -> None:
        """One PING/PONG round trip."""
        self.sends.append(host_send_s)
        self.receives.append(host_receive_s)
        self.mcu_s.append(self.unwrap(mcu_us))

    def fit(self) -> tuple[float, float]:
        """(a, b) of host = a + b · mcu, from the fastest round trips; ValueError with fewer than 2."""
        if len(self.sends) < 2:
            raise ValueError("clock sync needs at least two PING/PONG round trips")
        send, receive, mcu = map(np.asarray, (self.sends, self.receives, self.mcu_s))
        rtt = receive - send
        keep = rtt <= np.quantile(rtt, 0.25) if len(rtt) >= 8 else np.ones(len(rtt), bool)
        middle = (send + receive)[keep] / 2
        if np.ptp(mcu[keep]) < 1.0:  # too short a span for a slope: offset only
            return float(np.mean(middle - mcu[keep])), 1.0
        b, a = np.polyfit(mcu[keep], middle, 1)
        return float(a), float(b)

    def uncertainty_s(self) -> float:
        """Half the fastest round trip: the bound on the offset error."""
        return float(np.min(np.asarray(self.receives) - np.asarray(self.sends)) / 2) if self.sends else float("inf")

    def to_host(self, mcu_s: np.ndarray) -> np.ndarray:
        """Unwrapped MCU seconds -> host seconds."""
        a, b = self.fit()
        return a + b * np.asarray(mcu_s, np.float64)
