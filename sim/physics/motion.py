"""The patch's motion over time: what a wearer or a technician does with it (the virtual devices' default)."""

from __future__ import annotations

import numpy as np
from shapesense.sim.physics import plate

HOLD_S = 1.5  # a new random shape this often, blended into from the last


class DeformationSequence:
    """A smooth random sequence: blends from one random deformation to the next over `hold_s` seconds.

    rest_s: held flat this long first (what a technician does for the rest capture of commissioning)."""

    def __init__(self, rng: np.random.Generator, hold_s: float = HOLD_S, rest_s: float = 0.0):
        self.rng = rng
        self.hold_s = hold_s
        self._from, self._to = plate.FieldCache(plate.FLAT), plate.FieldCache(plate.random_deformation(rng))
        self._start = rest_s

    def at(self, t_s: float) -> plate.Deformation:
        """The deformation at time t_s (calls must not go back in time)."""
        if t_s < self._start:
            return plate.Blend.of(self._from, self._to, 0.0)
        while t_s - self._start >= self.hold_s:
            self._from, self._to = self._to, plate.FieldCache(plate.random_deformation(self.rng))
            self._start += self.hold_s
        a = 0.5 - 0.5 * np.cos(np.pi * (t_s - self._start) / self.hold_s)  # eased blend
        return plate.Blend.of(self._from, self._to, a)
