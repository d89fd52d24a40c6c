"""Collecting labelled samples: camera frames → stereo ground truth, paired with the strain stream by time.

Camera frames carry host times (monotonic clock); strain samples carry MCU times mapped to host time by
the ping clock sync. Each used camera frame (every second one by default, as in the paper) is labelled
from the stereo pair and gets the strain counts interpolated at its time. Rejected, and counted by
reason: `detection` (the board was not found in a view), `gap` (no good strain sample within
MAX_GAP_S on either side), `motion` (the points moved faster than `max_speed_mm_s` since the last used frame:
the patch was not held still), `saturated` (the strain samples around it have a gauge at the ADC's limit:
no reading to label; counted per family × level cell, coverage.beyond_range), `before`
(earlier than the first strain sample), `duplicate` (within DISTINCT_COUNTS of a sample already taken:
a held shape gives one sample, not hundreds). Flat shapes are kept but do not count towards the target.
The strain of the flattest sample held still (the smallest largest |z|, under 0.2 mm, moving under
HOLD_SPEED_MM_S whatever `max_speed_mm_s` lets through) is the patch's rest reading:
adaptation tares with it, as the daemon does. (The first flat-looking sample is not enough: a gauge reads
hundreds of thousands of counts at a bend of 0.1 mm.) Samples are saved as they come, in chunks written
atomically, so an interrupted session loses at most the chunk in progress and resumes where it stopped.
"""

from __future__ import annotations

import json
import time
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapesense.calibration import ground_truth as gt
from shapesense.calibration import rig_check
from shapesense.calibration.camera_sources import CameraFrame
from shapesense.calibration.coverage import beyond_range, cell_name, classify
from shapesense.calibration.sample_rules import DISTINCT_COUNTS, HOLD_SPEED_MM_S, MAX_GAP_S, REST_FLAT_MM
from shapesense.calibration.strain_recorder import StrainLog, StreamLostError
from shapesense.host.gauge_health import fourth_difference_noise
from shapesense.models.dataset import Dataset

CHUNK = 50  # samples per saved chunk
NOISE_MIN_SAMPLES = 120  # 1.5 s of the strain stream (±15 % on the estimate) before its noise is kept
LIVE_LEAD_S = 5.0  # a frame up to this far ahead of the live strain stream is waited for


def strain_at(log: StrainLog, t: float) -> tuple[np.ndarray | None, str]:
    """Counts interpolated at host time t from the good samples around it, or (None, reason)."""
    good = np.flatnonzero(log.ok)
    times = log.times_s[good]
    i = int(np.searchsorted(times, t))
    if i == 0:
        return None, "before"
    if i >= len(times):
        return None, "saturated" if _saturated_near(log, t) else "gap"
    t0, t1 = times[i - 1], times[i]
    if t - t0 > MAX_GAP_S or t1 - t > MAX_GAP_S:
        return None, "saturated" if _saturated_near(log, t) else "gap"
    w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    c0, c1 = log.counts[good[i - 1]], log.counts[good[i]]
    return (1 - w) * c0 + w * c1, ""


def _saturated_near(log: StrainLog, t: float) -> bool:
    """Whether a sample within MAX_GAP_S of host time t has a gauge at the ADC's limit."""
    if log.saturated is None:
        return False
    lo, hi = np.searchsorted(log.times_s, [t - MAX_GAP_S, t + MAX_GAP_S])
    return bool(np.asarray(log.saturated[lo:hi]).any())


def stream_noise(log: StrainLog) -> np.ndarray | None:
    """Each gauge's white noise (6,) in counts over a strain log of at least 1.5 s at 80/s, the daemon's
    `noisy` baseline: fourth-difference noise (host/gauge_health.py) of every 0.5 s window, its quietest
    fifth per gauge; a moving gauge adds timing noise (its HX711 converts at its own moment), a still one
    does not, and every session holds the patch still now and then."""
    good = np.asarray(log.counts, np.float64)[np.asarray(log.ok, bool)]
    if len(good) < NOISE_MIN_SAMPLES:
        return None
    windows = [fourth_difference_noise(good[i : i + 40]) for i in range(0, len(good) - 39, 20)]  # (W, 6)
    return np.percentile(np.array(windows), 20, axis=0)


@dataclass
class Session:
    """A commissioning session folder: rest frame, saved sample chunks, rejection counts."""

    folder: Path
    patch_id: str = ""
    rotation: np.ndarray | None = None  # patch frame -> rig frame, from the rest capture
    rest_counts: np.ndarray | None = None  # (6,) the strain of the flattest sample: the patch's tare
    rest_flatness_mm: float = float("inf")  # that sample's largest |z|
    noise_counts: np.ndarray | None = None  # (6,) each gauge's white noise in the strain stream (host/gauge_health.py)
    rejected: dict[str, int] = field(
        default_factory=lambda: {"detection": 0, "gap": 0, "motion": 0, "saturated": 0, "before": 0, "duplicate": 0}
    )
    saturated_cells: Counter = field(default_factory=Counter)  # held-still frames read saturated, per cell
    read_cells: Counter = field(default_factory=Counter)  # held-still frames with a reading, per cell
    counts: list[np.ndarray] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    saved: int = 0
    next_chunk: int = 0
    warnings: list[str] = field(default_factory=list)  # what opening the folder found wrong (and did about it)
    excluded_gauges: list[int] = field(default_factory=list)  # left out by the technician (gauge_check.py)
    flat: list[bool] = field(default_factory=list)  # per sample: its shape is flat (coverage.classify)

    @property
    def distinct(self) -> int:
        """The samples that count towards the target: every saved one is distinct, the flat ones do not count."""
        return len(self.flat) - sum(self.flat)

    def is_duplicate(self, counts: np.ndarray) -> bool:
        """Whether counts (6,) lie within DISTINCT_COUNTS of a sample already taken (excluded gauges ignored)."""
        if not self.counts:
            return False
        used = [c for c in range(6) if c not in self.excluded_gauges]
        taken = np.asarray(self.counts, np.float64)[:, used]  # (N, used)
        return bool(np.linalg.norm(taken - np.asarray(counts, np.float64)[used], axis=1).min() < DISTINCT_COUNTS)

    def beyond_range(self) -> list[tuple[str, int]]:
        """The cells beyond the patch's range so far (coverage.beyond_range)."""
        return beyond_range(self.saturated_cells, self.read_cells)

    @staticmethod
    def open(folder: Path) -> Session:
        """Opens (resumes) a session folder, creating it if needed."""
        folder.mkdir(parents=True, exist_ok=True)
        session = Session(folder)
        state = folder / "session.json"
        if state.exists():
            doc = json.loads(state.read_text())
            session.patch_id = doc["patch_id"]
            session.rotation = np.asarray(doc["rotation"]) if doc.get("rotation") else None
            session.rest_counts = np.asarray(doc["rest_counts"]) if doc.get("rest_counts") else None
            flatness = doc.get("rest_flatness_mm")
            session.rest_flatness_mm = (
                flatness if flatness is not None else REST_FLAT_MM if doc.get("rest_counts") else np.inf
            )
            session.rejected.update(doc["rejected"])
            session.noise_counts = np.asarray(doc["noise_counts"]) if doc.get("noise_counts") else None
            session.excluded_gauges = list(doc.get("excluded_gauges") or [])
            for name, kept in (("saturated_cells", session.saturated_cells), ("read_cells", session.read_cells)):
                kept.update({(f, int(lv)): n for f, lv, n in doc.get(name) or []})
        for chunk in sorted(folder.glob("chunk-*.npz")):
            try:
                with np.load(chunk) as z:
                    counts, points, times = z["counts"], z["points"], z["times"]
                if (
                    counts.shape[1:] != (6,)
                    or points.shape[1:] != (20, 3)
                    or not len(counts) == len(points) == len(times)
                ):
                    raise ValueError("arrays of the wrong shape")
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
                aside = chunk.with_name(chunk.name + ".corrupt")
                chunk.replace(aside)  # kept for inspection, never overwritten, no longer loaded
                session.warnings.append(f"{chunk.name} is corrupt ({exc}); moved to {aside.name}, the rest is kept")
                continue
            session.counts += list(counts)
            session.points += list(points)
            session.times += list(times)
        session.saved = len(session.counts)
        session.flat = [classify(p)[0] == "flat" for p in session.points]
        numbers = [int(f.name[6:12]) for f in folder.glob("chunk-*") if f.name[6:12].isdigit()]
        session.next_chunk = max(numbers, default=-1) + 1  # past every chunk file, corrupt ones included
        return session

    def add(self, counts: np.ndarray, points: np.ndarray, t: float) -> None:
        """One labelled sample; a full chunk is written at once."""
        self.counts.append(counts)
        self.points.append(points)
        self.times.append(t)
        self.flat.append(classify(points)[0] == "flat")
        if len(self.counts) - self.saved >= CHUNK:
            self.flush()

    def discard_since(self, t: float) -> int:
        """Drops the unsaved samples taken at or after host time t (a gauge failed then); returns how many."""
        keep = self.saved + sum(1 for time_s in self.times[self.saved :] if time_s < t)
        dropped = len(self.counts) - keep
        del self.counts[keep:], self.points[keep:], self.times[keep:], self.flat[keep:]
        return dropped

    def flush(self) -> None:
        """Writes the unsaved samples as a chunk and the session state, both atomically."""
        if len(self.counts) > self.saved:
            chunk = self.folder / f"chunk-{self.next_chunk:06d}.npz"
            self.next_chunk += 1
            tmp = chunk.with_name(chunk.name + ".tmp")
            with open(tmp, "wb") as f:
                np.savez(
                    f,
                    counts=np.array(self.counts[self.saved :]),
                    points=np.array(self.points[self.saved :]),
                    times=np.array(self.times[self.saved :]),
                )
            tmp.replace(chunk)
            self.saved = len(self.counts)
        state = {
            "patch_id": self.patch_id,
            "rotation": None if self.rotation is None else self.rotation.tolist(),
            "rest_counts": None if self.rest_counts is None else self.rest_counts.tolist(),
            "rest_flatness_mm": None if self.rest_counts is None else self.rest_flatness_mm,
            "rejected": self.rejected,
            "noise_counts": None if self.noise_counts is None else np.round(self.noise_counts, 1).tolist(),
            "samples": self.saved,
            "distinct": self.distinct,
            "excluded_gauges": self.excluded_gauges,
            "saturated_cells": [[f, lv, n] for (f, lv), n in sorted(self.saturated_cells.items())],
            "read_cells": [[f, lv, n] for (f, lv), n in sorted(self.read_cells.items())],
        }
        tmp = self.folder / "session.json.tmp"
        tmp.write_text(json.dumps(state, indent=1))
        tmp.replace(self.folder / "session.json")

    def dataset(self) -> Dataset:
        """The collected samples in the one dataset format (counts rounded to integers)."""
        return Dataset(
            np.rint(np.array(self.counts)).astype(np.int32).reshape(-1, 6),
            np.array(self.points, np.float32).reshape(-1, 20, 3),
            np.array(self.times),
            self.patch_id,
            metadata={
                "source": "stereo",
                "rejected": self.rejected,
                "beyond_range": [cell_name(f, lv) for f, lv in self.beyond_range()],
            },
        )


def _raise_on_fault(fault: Callable[[], str | None] | None, session: Session) -> None:
    """Saves the session and raises StreamLostError when the recorder reports a fault."""
    reason = fault() if fault else None
    if reason:
        session.flush()
        raise StreamLostError(
            f"{reason}: collection stopped; {session.distinct} samples are saved in {session.folder}. Plug the"
            " patch in again and run the same command: it resumes"
        )


def collect(
    frames: Iterator[CameraFrame],
    log: StrainLog | Callable[[], StrainLog],
    rig: gt.RigGeometry,
    session: Session,
    target: int = 500,
    every: int = 2,
    progress: Callable[[Session], None] | None = None,
    check_rig: bool = True,
    enough: Callable[[Session], bool] | None = None,
    fault: Callable[[], str | None] | None = None,
    max_speed_mm_s: float = HOLD_SPEED_MM_S,
) -> Session:
    """Labels camera frames and pairs them with strain until `enough(session)` (default: `target` samples);
    the first frame is the rest.

    `log` is a recorded StrainLog, or a callable returning the live one (then each frame waits up to
    0.1 s for the strain sample after it). fault: the live recorder's `fault`; when it names one (the patch
    unplugged) the samples are saved and StreamLostError says so. The rest capture must pass the rig check (spacing and
    flatness, shapesense.calibration.rig_check) unless check_rig is False; RigCheckError says why.
    max_speed_mm_s: a frame whose points moved faster since the last used frame is rejected (`motion`): only a
    patch held still is labelled (DECISIONS.md: a moving frame's shape is one on the way between the bends,
    and its picture and strain are taken at slightly different instants).
    """
    live = callable(log)
    current = log() if live else log
    session.patch_id = session.patch_id or current.patch_id
    previous: tuple[float, np.ndarray] | None = None
    log_start: float | None = None
    seen = found = 0
    enough = enough or (lambda s: s.distinct >= target)
    for k, frame in enumerate(frames):
        seen += 1
        _raise_on_fault(fault, session)
        if enough(session):
            break
        if k % every:
            continue
        if log_start is None and len(current.times_s):
            log_start = float(current.times_s[0])  # the stream's first sample: no frame before it has strain
        if session.rotation is not None and log_start is not None and frame.time_s < log_start:
            session.rejected["before"] += 1  # not labelled: a resumed recording catches up at decoding speed
            continue
        points = frame.points if frame.measured else gt.measure(rig, frame.left, frame.right)
        if points is None:
            session.rejected["detection"] += 1
            continue
        found += 1
        if session.rotation is None:  # the first good frame: the patch at rest, which also checks the rig
            if check_rig:
                rig_check.check_rest(points)
            session.rotation = gt.rest_frame(points)
        labels = gt.to_patch_frame(points, session.rotation)
        speed = 0.0  # the rest capture, and a frame at the same time as the last: held still
        if previous is not None and frame.time_s > previous[0]:
            speed = np.linalg.norm(labels - previous[1], axis=1).max() / (frame.time_s - previous[0])
            if speed > max_speed_mm_s:
                session.rejected["motion"] += 1
                previous = (frame.time_s, labels)
                continue
        previous = (frame.time_s, labels)
        if live:  # wait for the strain sample after the frame (a frame of a recording may be ahead of it)
            deadline = time.monotonic() + 0.1 + min(max(frame.time_s - time.monotonic(), 0.0), LIVE_LEAD_S)
            current = log()
            while (not len(current.times_s) or current.times_s[-1] < frame.time_s) and time.monotonic() < deadline:
                time.sleep(0.01)
                _raise_on_fault(fault, session)
                current = log()
        counts, reason = strain_at(current, frame.time_s)
        if counts is None:
            session.rejected[reason] += 1
            if reason == "saturated":
                session.saturated_cells[classify(labels)] += 1
            continue
        session.read_cells[classify(labels)] += 1
        flatness = float(np.abs(labels[:, 2]).max())
        still = speed <= HOLD_SPEED_MM_S  # (also with a larger --max-speed) a patch passing flat is not at rest
        if still and flatness < min(REST_FLAT_MM, session.rest_flatness_mm):  # the flattest still sample: the tare
            session.rest_counts, session.rest_flatness_mm = np.asarray(counts, np.float64), flatness
        if session.is_duplicate(counts):  # a held or repeated shape: one sample of it is enough
            session.rejected["duplicate"] += 1
            continue
        session.add(counts, labels, frame.time_s)
        if progress:
            progress(session)
    noise = stream_noise(log() if live else current)
    if noise is not None:
        session.noise_counts = noise
    session.flush()
    if seen == 0:
        raise ValueError("the camera source gave no frames: is the camera connected, or the file readable?")
    if found == 0 and len(session.counts) < target:
        raise ValueError(
            f"the patch's checker was not found in any of the {(seen + every - 1) // every} frames used: check "
            "that both cameras see the whole patch, the focus and the lighting"
        )
    return session
