"""Frozen-channel detection: a gauge whose reading stops changing while the others still move.

A bond that lets go or a bridge that latches keeps delivering fresh conversions of one value; the
firmware cannot see it (the chip answers), so the daemon does: a channel is frozen when its reading has
not changed for `hold_s` (0.5 s) while some other channel changed within that time. Real readings carry
a few counts of noise, so an unchanged 24-bit value for 40 frames is not a still patch.
"""

from __future__ import annotations

import numpy as np

CHANNELS = 6
HOLD_S = 0.5


class FrozenChannels:
    """Tracks the last change of every channel; `update` gives the frozen mask per sample."""

    def __init__(self, hold_s: float = HOLD_S):
        self.hold_s = hold_s
        self.last_value: np.ndarray | None = None  # (6,)
        self.last_change = np.zeros(CHANNELS)  # (6,) host monotonic seconds

    def reset(self) -> None:
        """Forgets everything (a new connection)."""
        self.last_value = None

    def update(self, readings: np.ndarray, now: float) -> list[int]:
        """Frozen masks (bit c: channel c) for a batch of readings (B, 6) that arrived at `now`."""
        masks = []
        for row in np.asarray(readings):
            if self.last_value is None:
                self.last_value = row.copy()
                self.last_change[:] = now
            changed = row != self.last_value
            self.last_change[changed] = now
            self.last_value = row.copy()
            still = now - self.last_change > self.hold_s  # (6,)
            moving = ~still
            mask = 0
            for c in np.flatnonzero(still):
                if moving[np.arange(CHANNELS) != c].any():
                    mask |= 1 << int(c)
            masks.append(mask)
        return masks
