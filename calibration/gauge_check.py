"""The gauge check of commissioning: no collection with a failing gauge unless the technician leaves it out.

The strain stream that commissioning records is fed, frame by frame, to the daemon's own gauge health
(host/gauge_health.py: open, intermittent, saturated, stuck, noisy, drifting). Before collection the patch
is held flat for CHECK_S and every channel must be `ok`; during collection a channel that fails stops it
(the samples already saved are kept, the last seconds' unsaved ones are dropped, and the session resumes
once the gauge is fixed). A channel that saturates while collecting is not a failure: a tight bend drives
a gauge of a patch with a large bridge offset to the ADC's limit (the flat hold has shown its bridge is
sound); those frames are not good strain samples, so they give no sample. While collecting, a failure
must also last CONFIRM_S: a healthy gauge far from a held fold or corner lift reads its rest for seconds
while the others move, which the health's lost-bond rule flags as `stuck` until the patch bends it again
(the rehearsal technician's sessions showed it); a lost bond stays stuck. A gauge excluded with
`--exclude-gauge N` (channel numbers 0..5, as in `shapesense watch` and the socket's `health`) is not
checked: its input is filled from the other gauges' in adaptation and in the daemon (host/imputation.py),
and the card says so (`excluded_gauges`).
"""

from __future__ import annotations

import threading

import numpy as np
from shapesense.host.errors import ShapeSenseError
from shapesense.host.gauge_health import GaugeHealth

CHECK_S = 2.0  # the flat hold before collection: enough for open, saturated, noisy and intermittent
DISCARD_S = 1.0  # unsaved samples this long before a failure was flagged are dropped (the detection time)
CONFIRM_S = 8.0  # while collecting, a failing state must last this long to stop the collection
ADVICE = {
    "open": "its HX711 does not answer: check the chip's wires and connector",
    "intermittent": "its HX711 answers only now and then: a loose contact in its wires or connector",
    "saturated": "its reading is at full scale: a shorted or broken bridge lead",
    "stuck": "its reading does not change while the others do: the gauge's bond or lead let go",
    "noisy": "its reading is far noisier than a gauge should be: a loose lead, or interference",
    "drifting": "its rest reading keeps moving: the glue or the bridge is not stable",
}


class GaugeCheckError(ShapeSenseError, ValueError):
    """A gauge failed the check; the message names it, says what is wrong and what to do."""


class GaugeCheck:
    """Gauge health of a recorded strain stream (fed one frame at a time from the recorder's thread)."""

    def __init__(self, excluded: tuple[int, ...] = ()):
        bad = [c for c in excluded if not 0 <= c < 6]
        if bad:
            raise ValueError(f"gauge channels are 0..5, not {bad}")
        self.excluded = tuple(sorted(set(excluded)))
        self.health = GaugeHealth()
        self.failures: dict[int, tuple[str, float]] = {}  # channel -> (first failing state, host time)
        self._pending: dict[int, tuple[str, float]] = {}  # while collecting: failing since, not yet for CONFIRM_S
        self.frames = 0
        self.collecting = False  # set once the flat hold passed: saturation is then a bend, not a short
        self._lock = threading.Lock()

    def add(self, counts, timeout_mask: int, saturated_mask: int, t: float) -> None:
        """One frame: counts (6,), the firmware's masks, host time (s)."""
        with self._lock:
            states = self.health.update(np.asarray([counts], np.float64), [timeout_mask], [saturated_mask], t)
            self.frames += 1
            for c, state in enumerate(states):
                failing = state != "ok" and not (state == "saturated" and self.collecting)
                if not failing or c in self.excluded or c in self.failures:
                    self._pending.pop(c, None)
                    continue
                first = self._pending.setdefault(c, (state, t))
                if not self.collecting or t - first[1] >= CONFIRM_S:
                    self.failures[c] = first

    def first_failure_s(self) -> float | None:
        """Host time of the first failure of a checked gauge, or None."""
        with self._lock:
            return min((t for _, t in self.failures.values()), default=None)

    def raise_if_failing(self) -> None:
        """GaugeCheckError naming every failing gauge that is not excluded."""
        with self._lock:
            failures = dict(self.failures)
        if failures:
            raise GaugeCheckError(
                "gauge check failed: "
                + "; ".join(f"gauge {c} is {state} ({ADVICE[state]})" for c, (state, _) in sorted(failures.items()))
                + ". Fix it and run the same command again (the session resumes), or leave it out with "
                + " ".join(f"--exclude-gauge {c}" for c in sorted(failures))
            )

    def summary(self) -> str:
        """One line for the technician: what was checked, what is left out."""
        left_out = f"; left out: {', '.join(map(str, self.excluded))}" if self.excluded else ""
        return f"gauge check: {6 - len(self.excluded)} gauges ok over {self.frames} frames{left_out}"
