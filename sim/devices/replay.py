"""A recorded session played back by the virtual patch (as gpsd's gpsfake): `shapesense sim device --replay FILE`.

A recording is newline-delimited JSON with the SHAPE lines of a session: `shapesense record`, `shapesense
watch --json` and the live view's Record (NDJSON) all write one. Every SHAPE has what the patch sent for that
frame: `seq`, `mcu_time_us`, `strain_raw` and the status masks (`flags`); other lines are skipped. The patch
replays the frames in order at the recording's frame rate, with its gaps (frames lost on the recorded line
are missing again) and its masks, round and round, under the recorded patch id.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapesense.host.errors import ShapeSenseError


class RecordingError(ShapeSenseError, ValueError):
    """A file that is not a recording of SHAPE lines with their raw strains."""


@dataclass(frozen=True)
class RecordedFrame:
    """One frame as the patch sent it; `step`: sequence numbers from the frame before (1, more after a gap)."""

    step: int
    readings: tuple[int, int, int, int, int, int]
    fresh: int
    timeout: int
    saturated: int
    points_mm: np.ndarray | None  # (20, 3) what the daemon served for it, when recorded


@dataclass(frozen=True)
class Recording:
    """The frames of a recorded session, its frame rate and patch id."""

    frames: tuple[RecordedFrame, ...]
    rate_hz: float
    patch_id: str

    @classmethod
    def load(cls, path: Path) -> Recording:
        """Reads a recording (RecordingError for a file with no usable SHAPE line)."""
        shapes = []
        for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
            if '"SHAPE"' not in line:
                continue
            try:
                shape = json.loads(line)
                shapes.append(
                    (int(shape["seq"]), int(shape["mcu_time_us"]), tuple(int(v) for v in shape["strain_raw"]), shape)
                )
            except (ValueError, KeyError, TypeError) as exc:
                raise RecordingError(
                    f"{path}:{number}: not a whole SHAPE line ({exc}): record without `fields`"
                ) from None
        if len(shapes) < 2:
            raise RecordingError(f"{path} has {len(shapes)} SHAPE lines with raw strains: nothing to replay")
        frames, steps, times = [], [], []
        for i, (seq, mcu_us, readings, shape) in enumerate(shapes):
            step = 1 if i == 0 else (seq - shapes[i - 1][0]) % 65536 or 1
            flags = shape.get("flags") or {}
            points = None if shape.get("points") is None else np.asarray(shape["points"], np.float32)
            frames.append(
                RecordedFrame(
                    step, readings, flags.get("fresh", 63), flags.get("timeout", 0), flags.get("saturated", 0), points
                )
            )
            if i:
                steps.append(step)
                times.append((mcu_us - shapes[i - 1][1]) % 2**32)
        period_us = float(np.median(np.array(times) / np.array(steps)))
        if not period_us > 0:
            raise RecordingError(f"{path}: the frames' mcu_time_us do not advance")
        return cls(tuple(frames), 1e6 / period_us, str(shapes[0][3].get("patch_id") or ""))

    def player(self) -> RecordingPlayer:
        """A source of frames for the virtual patch, from the first frame on, round and round."""
        return RecordingPlayer(self)


class RecordingPlayer:
    """The virtual patch's frame source (VirtualPatch(source=...)): `next_frame()` gives the frames in turn."""

    def __init__(self, recording: Recording):
        self.recording, self.index, self.rounds = recording, 0, 0

    def next_frame(self) -> RecordedFrame:
        """The next recorded frame (after the last, the first again)."""
        frame = self.recording.frames[self.index]
        self.index += 1
        if self.index == len(self.recording.frames):
            self.index, self.rounds = 0, self.rounds + 1
        return frame
