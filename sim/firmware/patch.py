"""The real firmware in simavr, its emulated HX711s fed live by the digital twin: a patch on a pty.

The same interface as VirtualPatch where it matters (``link``, ``start``/``stop``, context manager), so
that the demo and the daemon's tests can use either source. The twin's motion and electronics are the
VirtualPatch's (DeformationSequence(seed + 2), Electronics(array, seed + 1)); a feeder thread pushes new
counts to the HX711 models every few milliseconds and keeps a short history of what it fed.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapesense.sim.firmware.board import SimulatedBoard
from shapesense.sim.physics import plate
from shapesense.sim.physics.motion import DeformationSequence
from shapesense.sim.physics.sensor_array import ArrayParams, Electronics, builtin_array, gauge_strains

FEED_PERIOD_S = 0.004  # faster than the fastest HX711 conversion (80 Hz = 12.5 ms)


@dataclass(frozen=True)
class FedValue:
    """What the twin fed the HX711s at one moment: host time, six counts, the 20 points (mm, rel. point 11)."""

    time_s: float
    counts: tuple[int, ...]
    points_mm: np.ndarray


class FirmwarePatch:
    """The firmware ELF in simavr on a pty at ``link``, fed by the twin's array and motion."""

    def __init__(self, link: Path, *, array: ArrayParams | None = None, rate_hz: float = 80, seed: int = 0):
        self.link = Path(link)
        self.array = array or builtin_array("a")
        self.rate_hz = rate_hz
        self.fed: collections.deque[FedValue] = collections.deque(maxlen=4096)
        self._electronics = Electronics(self.array, np.random.default_rng(seed + 1))
        self._motion = DeformationSequence(np.random.default_rng(seed + 2))
        self._board: SimulatedBoard | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()

    def start(self) -> FirmwarePatch:
        """Builds the firmware if needed, boots it in simavr and starts feeding."""
        self._board = SimulatedBoard(self.link, rate_hz=self.rate_hz)
        self._feed_once()
        self._stop.clear()
        self._thread = threading.Thread(target=self._feed_loop, name="firmware-patch-feed", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stops feeding and the simulation; the link goes away."""
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=5)
        if self._board:
            self._board.close()
            self._board = None

    @property
    def board(self) -> SimulatedBoard:
        """The running simulation (reset, dead chips)."""
        if self._board is None:
            raise RuntimeError("the firmware patch is not started")
        return self._board

    def _feed_once(self) -> None:
        """Computes the twin's counts now and hands them to the HX711 models."""
        t_s = time.monotonic() - self._t0
        deformation = self._motion.at(t_s)
        strain = gauge_strains(deformation, self.array)[None, :]
        counts = tuple(int(c) for c in self._electronics.counts(strain, FEED_PERIOD_S)[0])
        self.board.set_values(list(counts))
        self.fed.append(FedValue(t_s, counts, plate.feature_points(deformation)))

    def _feed_loop(self) -> None:
        """Feeds until stopped; a simulation that went away ends the loop."""
        while not self._stop.wait(FEED_PERIOD_S):
            try:
                self._feed_once()
            except (OSError, ValueError, RuntimeError):
                return

    def __enter__(self) -> FirmwarePatch:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
