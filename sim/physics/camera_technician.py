"""A technician bending the patch in front of the stereo rig, as the camera flow's guide asks (a rehearsal).

The guide says: hold the patch flat for the first seconds, then bend it through every family (bend long,
bend short, diagonal, twist, corner, multi corner, and folds and two-way bends, which it does not count)
at every level, L1 to L5. This technician does that,
the way a person does: the cells in a shuffled order, round after round; each bend eased up from flat
(or straight from the last shape) over 0.8–2 s, sometimes with a pause on the way up, held 0.3–1.2 s, and
let go again; one bend in ten of another family than intended; the level reached within the twin's own
spread (plate.random_deformation: 75–100 % of the level's curvature). `at(t)` is the deformation at
time t on the patch's clock (random access, thread-safe: the virtual patch and the twin camera both read
it); the plan is drawn from the seed as time goes. It reads what the guide prints (`hear`): the cells
"still wanted" become its next bends, each tried once, until the guide says more.
"""

from __future__ import annotations

import bisect
import re
import threading

import numpy as np
from shapesense.sim.physics import plate

ASKED = plate.FAMILIES  # what the guide asks for: its six counted families, folds and two-way (combined) bends


class CameraTechnician:
    """A motion for the virtual device (`VirtualPatch(motion=...)`) and the twin camera: a guided session."""

    def __init__(self, seed: int, rest_s: float = 3.0):
        self.rng = np.random.default_rng(seed)
        self.rest_s = rest_s
        self._flat = plate.FieldCache(plate.FLAT)
        self._starts: list[float] = [0.0]  # each segment's start time
        self._segments: list[tuple] = [(rest_s, self._flat, self._flat, 0.0)]  # (duration, from, to, pause at)
        self._cells: list[tuple[str, int]] = []
        self._wanted: list[tuple[str, int]] = []
        self._lock = threading.Lock()

    def hear(self, text: str) -> None:
        """What the guide printed; its "still wanted: bend short L4,5; twist L5" become the next bends."""
        found = re.search(r"still wanted: ([^:(]*)", " ".join(text.split()))  # wrapped lines joined
        if not found:
            return
        wanted = []
        for part in found.group(1).split(";"):
            named = re.match(r"\s*([a-z ]+?) L([\d,]+)", part)
            if named and named.group(1).replace(" ", "_") in ASKED:
                wanted += [(named.group(1).replace(" ", "_"), int(lv)) for lv in named.group(2).split(",")]
        with self._lock:
            self._wanted = [wanted[i] for i in self.rng.permutation(len(wanted))]

    def _next_cell(self) -> tuple[str, int]:
        """The next cell: one the guide still wants, else the next of the round (a new shuffled round when
        one ends)."""
        if self._wanted:
            return self._wanted.pop()
        if not self._cells:
            cells = [(f, lv) for f in ASKED for lv in range(1, plate.LEVELS + 1)]
            self._cells = [cells[i] for i in self.rng.permutation(len(cells))]
        return self._cells.pop()

    def _plan_bend(self) -> None:
        """Appends one bend: up (from flat, or from the last shape), held, and let go (or not)."""
        family, level = self._next_cell()
        if self.rng.random() < 0.1:  # meant one family, made another
            family = ASKED[int(self.rng.integers(len(ASKED)))]
        target = plate.FieldCache(plate.random_deformation(self.rng, family, level))
        start = self._segments[-1][2]
        pause = float(self.rng.uniform(0.3, 0.7)) if self.rng.random() < 0.2 else 0.0
        self._append(float(self.rng.uniform(0.8, 2.0)), start, target, pause)  # up
        self._append(float(self.rng.uniform(0.3, 1.2)), target, target)  # held
        if self.rng.random() < 0.7:
            self._append(float(self.rng.uniform(0.6, 1.5)), target, self._flat)  # let go

    def _append(self, duration: float, first, second, pause: float = 0.0) -> None:
        self._starts.append(self._starts[-1] + self._segments[-1][0])
        self._segments.append((duration + pause, first, second, pause))

    def at(self, t_s: float) -> plate.Deformation:
        """The deformation at time t_s (s on the patch's clock)."""
        with self._lock:
            while self._starts[-1] + self._segments[-1][0] <= t_s:
                self._plan_bend()
            k = max(0, bisect.bisect_right(self._starts, t_s) - 1)
            duration, first, second, pause = self._segments[k]
            start = self._starts[k]
        if first is second:
            return first.deformation
        moving = duration - pause
        phase = min(max(t_s - start, 0.0), duration)
        if pause:  # halfway up, it stops a moment, then goes on
            phase = min(phase, moving / 2) if phase < moving / 2 + pause else phase - pause
        w = 0.5 - 0.5 * np.cos(np.pi * phase / moving)  # eased
        return plate.Blend.of(first, second, float(w))
