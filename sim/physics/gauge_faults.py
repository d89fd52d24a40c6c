"""Gauge failures the twin injects: one channel, from a chosen time on (the virtual device and datasets).

Each kind is what a worn or handled patch does to one bridge and its HX711:

| kind | what the channel does from `start_s` | `value` |
|---|---|---|
| `open` | the chip stops answering (a broken lead): timeout bit set, fresh clear, last reading repeated | - |
| `stuck` | one count, fresh every frame (a latched bridge) | the count (None: the reading at the start) |
| `saturated` | the ADC's positive limit, saturated bit set (a short) | - |
| `noise` | Gaussian noise added, for `duration_s` (a noise burst: a cracked solder joint, EMI) | σ in counts |
| `drift` | a ramp added (a bridge heating, a creeping bond) | counts per second |
| `intermittent` | open for 40 ms at random moments, about `value` times a second (a loose contact) | rate, 1/s |
| `bond_loss` | the strain part fades towards zero, the offset stays (the glue letting go) | time constant, s |
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapesense.host import protocol_constants as pc

KINDS = ("open", "stuck", "saturated", "noise", "drift", "intermittent", "bond_loss")
ADC_MAX = pc.ADC_MAX_COUNTS
OPEN_GLITCH_S = 0.04  # how long one dropout of an intermittent contact lasts


@dataclass(frozen=True)
class GaugeFault:
    """One failure on one channel from `start_s` (device seconds) for `duration_s`; see the module table."""

    kind: str
    channel: int
    start_s: float = 0.0
    value: float | None = None
    duration_s: float = float("inf")

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown gauge fault {self.kind!r}: one of {', '.join(KINDS)}")
        if not 0 <= self.channel < 6:
            raise ValueError(f"gauge fault channel must be 0..5, got {self.channel}")

    def active(self, t_s: float) -> bool:
        """Whether the fault acts at device time t_s."""
        return self.start_s <= t_s < self.start_s + self.duration_s

    @staticmethod
    def parse(text: str) -> GaugeFault:
        """'KIND:CHANNEL@START[=VALUE][/DURATION]' (e.g. 'stuck:2@10', 'noise:4@5=20000/3') -> GaugeFault."""
        try:
            head, _, duration = text.partition("/")
            head, _, value = head.partition("=")
            kind, _, rest = head.partition(":")
            channel, _, start = rest.partition("@")
            return GaugeFault(
                kind,
                int(channel),
                float(start or 0.0),
                float(value) if value else None,
                float(duration) if duration else float("inf"),
            )
        except ValueError as exc:
            raise ValueError(f"gauge fault {text!r}: {exc} (KIND:CHANNEL@START[=VALUE][/DURATION])") from exc


class FaultState:
    """Applies a list of GaugeFaults to successive frames (it remembers stuck values and glitch times)."""

    def __init__(self, faults: list[GaugeFault], offsets: np.ndarray, rng: np.random.Generator):
        self.faults = list(faults)
        self.offsets = np.asarray(offsets, np.float64)  # (6,) the bridges' offsets: what a lost bond leaves
        self.rng = rng
        self._stuck: dict[int, float] = {}
        self._glitch_until: dict[int, float] = {}
        self._last_read: np.ndarray | None = None  # (6,) what the firmware repeats for a timed-out chip

    def apply(self, t_s: float, counts: np.ndarray) -> tuple[np.ndarray, int]:
        """Counts (6,) at device time t_s with the active faults applied, and the timeout mask."""
        counts = np.asarray(counts, np.float64).copy()
        timeout = 0
        for index, fault in enumerate(self.faults):
            if not fault.active(t_s):
                continue
            c, since = fault.channel, t_s - fault.start_s
            if fault.kind == "open":
                timeout |= 1 << c
            elif fault.kind == "stuck":
                stuck = self._stuck.setdefault(index, counts[c] if fault.value is None else fault.value)
                counts[c] = stuck
            elif fault.kind == "saturated":
                counts[c] = ADC_MAX
            elif fault.kind == "noise":
                counts[c] += self.rng.normal(0.0, fault.value or 20_000.0)
            elif fault.kind == "drift":
                counts[c] += (fault.value or 50_000.0) * since
            elif fault.kind == "intermittent":
                until = self._glitch_until.get(index, -1.0)
                if t_s >= until and self.rng.random() < (fault.value or 3.0) / 80.0:
                    until = self._glitch_until[index] = t_s + OPEN_GLITCH_S
                if t_s < until:
                    timeout |= 1 << c
            elif fault.kind == "bond_loss":
                fade = np.exp(-since / (fault.value or 2.0))
                counts[c] = self.offsets[c] + (counts[c] - self.offsets[c]) * fade
        counts = np.clip(np.rint(counts), pc.ADC_MIN_COUNTS, pc.ADC_MAX_COUNTS)
        if self._last_read is None:
            self._last_read = counts.copy()
        timed_out = np.array([timeout >> c & 1 for c in range(6)], bool)
        counts[timed_out] = self._last_read[timed_out]
        self._last_read = counts.copy()
        return counts.astype(np.int32), timeout
