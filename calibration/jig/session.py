"""The guided jig session: former by former, press by press, each press detected, checked and saved.

`PressDetector` finds holds in the strain stream: after the patch has moved (a reading MOVED_COUNTS away
from the last press), a press is a stretch of STEADY_FRACTION of the hold time in which no channel's
readings span more than STEADY_RANGE_COUNTS over any STEADY_WINDOW_S; its reading is the mean of the
stretch's second half. `check_press` rejects a reading that does not fit the former the guide asked for
(the reasons are what a technician can fix); `JigSession` keeps the accepted presses in the session
folder (jig_presses.json, written atomically after every press), so an interrupted session resumes.
"""

from __future__ import annotations

import collections
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapesense.calibration.jig.fit import Presses, fit_map
from shapesense.calibration.jig.formers import Jig, pressed_points

STEADY_WINDOW_S = 0.25
STEADY_RANGE_COUNTS = 3000.0  # HX711 noise is ~60 counts rms; a press loads the gauges by 10⁵–10⁷
STEADY_FRACTION = 0.75  # of the jig's hold time: the guide asks for 2 s, a press counts after 1.5 s steady
MOVED_COUNTS = 30000.0  # the patch left the last press (lifted) when a reading is this far from it
NOT_PRESSED_RATIO = (
    0.5  # of the reference patch's strain on the former: lying on it, not pressed (twin: ≥ 0.64 pressed)
)
PATTERN_COSINE = 0.75  # a pressed patch's strain pattern matches the reference's on its former (twin: > 0.85)
MAP_CHECK_FORMERS = 6  # with this many bent formers accepted, a press is also checked through the map so far
MAP_CHECK_MM = 1.5  # ... and rejected when it misses its former by more and another fits better
SESSION_FILE = "jig_presses.json"
FLAT_RATIO = 0.2  # a flat press within this fraction of the gentlest former's strain of the earlier flat ones
RAIL_MARGIN_COUNTS = 1000  # a press this near the ADC's limit on a channel is saturated there


def saturated_channels(counts: np.ndarray) -> list[int]:
    """Channels (0..5) of a press reading at the ADC's limit: its bridge offset leaves no room for this former."""
    from shapesense.host.protocol_constants import ADC_MAX_COUNTS, ADC_MIN_COUNTS

    counts = np.asarray(counts, np.float64)
    near = (counts >= ADC_MAX_COUNTS - RAIL_MARGIN_COUNTS) | (counts <= ADC_MIN_COUNTS + RAIL_MARGIN_COUNTS)
    return [int(c) for c in np.flatnonzero(near)]


class PressDetector:
    """Feeds on (time s, counts (6,)) readings; `add` returns a press's mean counts (6,) when one completes."""

    def __init__(self, hold_s: float, last_press: np.ndarray | None = None):
        self.need_s = STEADY_FRACTION * hold_s
        self.last_press = None if last_press is None else np.asarray(last_press, np.float64)
        self.moved = last_press is None
        self._window: collections.deque = collections.deque()  # (t, counts) of the last STEADY_WINDOW_S
        self._stretch: list[np.ndarray] = []  # readings since the patch became steady
        self._steady_since: float | None = None

    def add(self, t_s: float, counts: np.ndarray) -> np.ndarray | None:
        """Takes one reading; the press's mean reading when a steady hold has just lasted long enough."""
        counts = np.asarray(counts, np.float64)
        if not self.moved:
            self.moved = bool(np.abs(counts - self.last_press).max() > MOVED_COUNTS)
            return None
        self._window.append((t_s, counts))
        while self._window[0][0] < t_s - STEADY_WINDOW_S:
            self._window.popleft()
        if np.ptp(np.array([c for _, c in self._window]), axis=0).max() > STEADY_RANGE_COUNTS:
            self._steady_since, self._stretch = None, []  # moving
            return None
        if self._steady_since is None:
            self._steady_since = self._window[0][0]
            self._stretch = [c for _, c in self._window]
        else:
            self._stretch.append(counts)
        if t_s - self._steady_since < self.need_s:
            return None
        stretch = np.array(self._stretch)
        press = stretch[len(stretch) // 2 :].mean(axis=0)
        self.reset(press)
        return press

    def reset(self, last_press: np.ndarray) -> None:
        """After a press (accepted or rejected): the next one needs the patch lifted first."""
        self.last_press, self.moved = np.asarray(last_press, np.float64), False
        self._window.clear()
        self._stretch, self._steady_since = [], None


def check_press(
    jig: Jig,
    former_id: int,
    x: np.ndarray,
    x_flat: np.ndarray | None,
    reference: dict,
    accepted: list,
    base_form=None,
    channels: list[int] | None = None,
) -> str | None:
    """Why the press (normalised, tared input x (6,)) does not fit former `former_id`, or None when it does.

    x_flat: this session's flat press so far (None before the first); reference: the reference patch's inputs
    per former (jig/fit.py reference_inputs); accepted: [(former_id, x)] so far; base_form: the frozen base
    (B, 6) -> (B, 20, 3), for the map check once MAP_CHECK_FORMERS bent formers are accepted; channels: the
    gauges (0..5) to judge the pattern on (a saturated gauge's reading says nothing about the former).
    """
    former = jig.former(former_id)
    flat_ref = reference[jig.flat_former.id]
    if former.flat:
        return None if x_flat is None else _check_flat(jig, x, x_flat, reference)
    use = np.array(sorted(set(range(6)) if channels is None else set(channels)), int)
    delta, delta_ref = (x - x_flat)[use], (reference[former_id] - flat_ref)[use]
    ratio = float(np.linalg.norm(delta) / max(np.linalg.norm(delta_ref), 1e-9))
    if ratio < NOT_PRESSED_RATIO:
        return (
            f"not pressed: it reads {ratio:.0%} of the strain a patch pressed on {former.name} reads; press it down"
            " fully against the former and hold"
        )
    cosine = _cosine(delta, delta_ref)
    if cosine < -PATTERN_COSINE:
        return (
            f"upside down? it reads the opposite of {former.name}: turn the patch gauge side down, the checkerboard"
            " up, and press again"
        )
    if cosine < PATTERN_COSINE:
        bent = [f for f in jig.formers if not f.flat]
        like = max(bent, key=lambda f: _cosine(delta, (reference[f.id] - flat_ref)[use]))
        return f"wrong former? it reads like {like.name} (former {like.id}), not {former.name} (former {former.id})"
    bent_ids = {k for k, _ in accepted if not jig.former(k).flat}
    if base_form is not None and len(bent_ids) >= MAP_CHECK_FORMERS and channels is None:
        return _map_check(jig, former_id, x, reference, accepted, base_form)
    return None


def _check_flat(jig: Jig, x: np.ndarray, x_flat: np.ndarray, reference: dict) -> str | None:
    """A later flat press must read what the first ones read: within FLAT_RATIO of the gentlest former's strain."""
    flat_ref = reference[jig.flat_former.id]
    bent = [f for f in jig.formers if not f.flat]
    gentlest = min(float(np.linalg.norm(reference[f.id] - flat_ref)) for f in bent)
    ratio = float(np.linalg.norm(x - x_flat)) / max(gentlest, 1e-9)
    if ratio <= FLAT_RATIO:
        return None
    like = max(bent, key=lambda f: _cosine(x - x_flat, reference[f.id] - flat_ref))
    return (
        f"not flat: it reads {ratio:.0%} of the gentlest former's strain away from the earlier flat presses (like"
        f" {like.name}, former {like.id}); lay the patch on {jig.flat_former.name} (former {jig.flat_former.id})"
        " without bending it"
    )


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine of the angle between two readings."""
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))


def _map_check(jig: Jig, former_id: int, x: np.ndarray, reference: dict, accepted: list, base_form) -> str | None:
    """The press through the map fitted on the presses so far: does it land nearer another former's shape?"""
    xs = np.array([xa for _, xa in accepted])
    a, b = fit_map(xs, np.array([reference[k] for k, _ in accepted]))
    pred = np.asarray(base_form((x @ a.T + b)[None].astype(np.float32)))[0]
    errors = {
        f.id: float(np.linalg.norm(pred - pressed_points(f, jig.patch_mm[2]), axis=-1).mean()) for f in jig.formers
    }
    nearest = min(errors, key=errors.get)
    if errors[former_id] > MAP_CHECK_MM and nearest != former_id:
        return (
            f"wrong former? through this session's map it is {errors[former_id]:.1f} mm from"
            f" {jig.former(former_id).name} but {errors[nearest]:.1f} mm from {jig.former(nearest).name}"
        )
    return None


@dataclass
class JigSession:
    """The accepted presses of one patch's session and the rejections by reason, saved in its folder."""

    folder: Path
    former_ids: list[int] = field(default_factory=list)
    counts: list[list[float]] = field(default_factory=list)
    rejected: list[dict] = field(default_factory=list)
    patch_id: str = ""
    skipped: list[int] = field(default_factory=list)  # formers a gauge saturates on: left out of the fit

    @staticmethod
    def open(folder: Path) -> JigSession:
        """Resumes the session in `folder` (a new one when it has no presses yet)."""
        folder = Path(folder)
        path = folder / SESSION_FILE
        if not path.exists():
            return JigSession(folder)
        try:
            doc = json.loads(path.read_text())
            fields = (list(doc["former_ids"]), list(doc["counts"]), list(doc["rejected"]), doc["patch_id"])
            return JigSession(folder, *fields, list(doc.get("skipped", [])))
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path} is damaged ({exc}): move it away to start the session again") from exc

    def add(self, former_id: int, counts: np.ndarray) -> None:
        """Keeps an accepted press and saves the session."""
        self.former_ids.append(int(former_id))
        self.counts.append([round(float(c), 1) for c in counts])
        self.save()

    def reject(self, former_id: int, reason: str) -> None:
        """Notes a rejected press and saves the session."""
        self.rejected.append({"former_id": int(former_id), "reason": reason})
        self.save()

    def save(self) -> None:
        """Writes jig_presses.json atomically."""
        self.folder.mkdir(parents=True, exist_ok=True)
        doc = {"former_ids": self.former_ids, "counts": self.counts, "rejected": self.rejected}
        doc |= {"patch_id": self.patch_id, "skipped": self.skipped}
        tmp = self.folder / (SESSION_FILE + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
        os.replace(tmp, self.folder / SESSION_FILE)

    def skip(self, former_id: int, reason: str) -> None:
        """Leaves a former out of this session (a gauge saturates on it) and saves the session."""
        self.skipped.append(int(former_id))
        self.reject(former_id, reason)

    def drop(self, former_id: int) -> int:
        """Forgets the presses on one former (to press them again); returns how many were dropped."""
        keep = [i for i, k in enumerate(self.former_ids) if k != former_id]
        dropped = len(self.former_ids) - len(keep)
        self.former_ids = [self.former_ids[i] for i in keep]
        self.counts = [self.counts[i] for i in keep]
        self.skipped = [k for k in self.skipped if k != former_id]
        self.save()
        return dropped

    def presses(self) -> Presses:
        """The accepted presses."""
        return Presses(np.array(self.former_ids, int), np.array(self.counts, np.float64).reshape(-1, 6))

    def plan(self, jig: Jig, presses: int) -> list[int]:
        """The former ids still to press, in the guide's order (Jig.press_order), skipped formers left out."""
        wanted = [f.id for f in jig.press_order(presses) if f.id not in self.skipped]
        for k in self.former_ids:
            if k in wanted:
                wanted.remove(k)
        return wanted
