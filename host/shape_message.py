"""The SHAPE line (host/SOCKET_API.md), encoded once per frame for every client.

Formatting with a fixed template is about 3× faster than json.dumps of nested lists and gives short,
fixed-precision numbers (points 0.1 µm, normalised strains 1e-5). A frame whose model output is not finite
is sent with `points: null` and status `invalid` rather than as invalid JSON.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc

ALL_OK = json.dumps(["ok"] * 6, separators=(",", ":"))
ALL_USED = json.dumps(list(range(6)), separators=(",", ":"))
_POINTS = "[" + ",".join(["[%.4f,%.4f,%.4f]"] * 20) + "]"
_STRAIN = "[" + ",".join(["%.5f"] * 6) + "]"
_TEMPLATE = (
    '{"class":"SHAPE","seq":%d,"mcu_time_us":%d,"host_time":%.6f,"points":%s,"strain_raw":[%d,%d,%d,%d,%d,%d],'
    '"strain":%s,"patch_id":%s,"model_id":%s,"status":"%s","flags":{"fresh":%d,"timeout":%d,"saturated":%d,"frozen":%d},'
    '"health":%s,"degraded":%s,"inputs_used":%s,"in_range":%s}\n'
)


@dataclass(frozen=True)
class ShapeContext:
    """What every SHAPE of one batch of frames shares: arrival time, patch, model and gauge health
    (`health_json` the six channels' states as a JSON list, host/gauge_health.py; `used_json` the channels
    whose readings the model used, the others filled from them, host/imputation.py)."""

    host_time: float
    patch_id: str
    model_id: str
    health_json: str = ALL_OK
    used_json: str = ALL_USED

    @property
    def degraded(self) -> bool:
        """Whether any gauge is not ok."""
        return self.health_json != ALL_OK


def frame_status(sample: p.Sample, frozen: int = 0) -> str:
    """Per-frame status word: ok, or the first problem (firmware/PROTOCOL.md, "Status masks"; `invalid`,
    for non-finite model output, is decided by shape_line)."""
    if sample.timeout_mask & sample.saturated_mask:
        return "stuck_low"
    if sample.timeout_mask:
        return "timeout"
    if sample.saturated_mask:
        return "saturated"
    if frozen:
        return "frozen"
    if sample.fresh_mask != (1 << pc.CHANNELS) - 1:
        return "stale"
    return "ok"


def shape_line(
    sample: p.Sample,
    points: np.ndarray,
    strain: np.ndarray,
    frozen: int,
    context: ShapeContext,
    in_range: bool | None = None,
) -> bytes:
    """One SHAPE line for one frame: points (20, 3) mm and strain (6,) normalised from the model, `frozen` the
    frame's mask of channels that stopped changing (host/frozen_channels.py), `in_range` whether the strain
    lies within the model's commissioned range (None: the card has none)."""
    finite = bool(np.isfinite(points).all() and np.isfinite(strain).all())
    point_text = _POINTS % tuple(points.ravel().tolist()) if finite else "null"
    strain_text = _STRAIN % tuple(strain.tolist()) if finite else "null"
    return (
        _TEMPLATE
        % (
            sample.sequence,
            sample.mcu_time_us,
            context.host_time,
            point_text,
            *sample.readings,
            strain_text,
            json.dumps(context.patch_id),
            json.dumps(context.model_id),
            frame_status(sample, frozen) if finite else "invalid",
            sample.fresh_mask,
            sample.timeout_mask,
            sample.saturated_mask,
            frozen,
            context.health_json,
            "true" if context.degraded else "false",
            context.used_json,
            "null" if in_range is None else "true" if in_range else "false",
        )
    ).encode()
