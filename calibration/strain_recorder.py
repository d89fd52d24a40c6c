"""Records the patch's strain stream for commissioning, with host timestamps from the ping clock sync.

Uses the daemon's link (`shapesense.host.serial_link.PatchLink`) in a thread; a PING goes out every
0.2 s. Each sample's time on the host's monotonic clock is its MCU timestamp mapped through the clock sync,
so USB and OS latency jitter do not enter the pairing with camera frames.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from shapesense.calibration.clock_sync import ClockSync
from shapesense.host import protocol as p
from shapesense.host.serial_link import PatchLink

PING_PERIOD_S = 0.2


@dataclass
class StrainLog:
    """A recorded stream: host times (N,) s (monotonic clock), counts (N, 6), sequence numbers, status masks."""

    times_s: np.ndarray
    counts: np.ndarray
    sequence: np.ndarray
    ok: np.ndarray  # (N,) bool: all channels fresh, none saturated or timed out
    arrival_s: np.ndarray  # host arrival times, for comparison
    mcu_s: np.ndarray  # the firmware's timestamps, unwrapped, s
    patch_id: str
    sync_uncertainty_s: float


class StrainRecorder:
    """Connects to the patch and records until stop()."""

    def __init__(self, port: str):
        self.sync = ClockSync()
        self._samples: list[tuple[float, float, tuple[int, ...], int, bool]] = []
        self._pings: dict[int, float] = {}
        self._stop = threading.Event()
        self._mcu = ClockSync()  # only its unwrapping, for the samples' MCU times
        self.link = PatchLink(port, self._on_samples, self._on_event, on_reply=self._on_reply)
        self.connected = threading.Event()
        self.events: list[tuple[str, dict]] = []
        self._next_ping = 0.0
        self._thread = threading.Thread(target=self._run, name="strain-recorder", daemon=True)

    def start(self, timeout_s: float = 10.0) -> StrainRecorder:
        """Starts recording; waits until the patch is connected (TimeoutError otherwise)."""
        self._thread.start()
        if not self.connected.wait(timeout_s):
            self.stop()
            raise TimeoutError(f"no patch answered on {self.link.port_arg} within {timeout_s} s")
        return self

    def stop(self) -> StrainLog:
        """Stops and returns the log (samples mapped to host time)."""
        self._stop.set()
        self._thread.join(timeout=5)
        return self.log()

    def _run(self) -> None:
        self.link.run(self._stop.is_set, self._idle)

    def _idle(self) -> None:
        now = time.monotonic()
        if self.link.connected and now >= self._next_ping:
            self._next_ping = now + PING_PERIOD_S
            stamp = time.monotonic_ns()
            self._pings[stamp] = now
            self.link.send(p.encode_frame(p.ping_command(stamp)))

    def _on_event(self, kind: str, details: dict) -> None:
        self.events.append((kind, details))
        if kind == "connected":
            self.connected.set()

    def _on_reply(self, message, arrival_mono: float) -> None:
        if isinstance(message, p.Pong) and message.host_time in self._pings:
            self.sync.add(self._pings.pop(message.host_time), arrival_mono, message.mcu_time_us)

    def _on_samples(self, samples: list[p.Sample], _wall: float, arrival_mono: float) -> None:
        for s in samples:
            ok = s.fresh_mask == 0x3F and not s.timeout_mask and not s.saturated_mask
            self._samples.append((self._mcu.unwrap(s.mcu_time_us), arrival_mono, s.readings, s.sequence, ok))
        self._idle()

    def log(self) -> StrainLog:
        """The samples so far, mapped to host time (ValueError before two ping round trips)."""
        samples = self._samples[: len(self._samples)]  # one snapshot: the link thread keeps appending
        mcu = np.array([s[0] for s in samples])
        hello = self.link.hello
        return StrainLog(
            self.sync.to_host(mcu) if len(mcu) else mcu,
            np.array([s[2] for s in samples], np.int64).reshape(-1, 6),
            np.array([s[3] for s in samples], np.int64),
            np.array([s[4] for s in samples], bool),
            np.array([s[1] for s in samples]),
            mcu,
            hello.patch_id if hello else "",
            self.sync.uncertainty_s(),
        )
