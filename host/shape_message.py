"""The SHAPE line (host/SOCKET_API.md), encoded once per frame for every client.

Formatting with a fixed template is about 3× faster than json.dumps of nested lists and gives short,
fixed-precision numbers (points 0.1 µm, normalised strains 1e-5). A frame whose model output is not finite
is sent with `points: null` and status `invalid` rather than as invalid JSON.
"""

from __future__ import annotations

import json

import numpy as np

ALL_OK = json.dumps(["ok"] * 6, separators=(",", ":"))
ALL_USED = json.dumps(list(range(6)), separators=(",", ":"))
_POINTS = "[" + ",".join(["[%.4f,%.4f,%.4f]"] * 20) + "]"
_STRAIN = "[" + ",".join(["%.5f"] * 6) + "]"
_TEMPLATE = (
    '{"class":"SHAPE","seq":%d,"mcu_time_us":%d,"host_time":%.6f,"points":%s,"strain_raw":[%d,%d,%d,%d,%d,%d],'
    '"strain":%s,"patch_id":%s,"model_id":%s,"status":"%s","flags":{"fresh":%d,"timeout":%d,"saturated":%d,"frozen":%d},'
    '"health":%s,"degraded":%s,"inputs_used":%s}\n'
)


def shape_line(
    seq: int,
    mcu_time_us: int,
    host_time: float,
    points: np.ndarray,
    strain_raw: tuple[int, ...],
    strain: np.ndarray,
    patch_id: str,
    model_id: str,
    status: str,
    flags: tuple[int, int, int, int],
    health_json: str = ALL_OK,
    degraded: bool = False,
    used_json: str = ALL_USED,
) -> bytes:
    """One SHAPE line: points (20, 3) mm, strain (6,) normalised; flags are (fresh, timeout, saturated, frozen);
    health_json the six channels' health as a JSON list (host/gauge_health.py), degraded whether any is not ok;
    used_json the channels whose readings the model used, as a JSON list (the others were imputed)."""
    finite = bool(np.isfinite(points).all() and np.isfinite(strain).all())
    point_text = _POINTS % tuple(points.ravel().tolist()) if finite else "null"
    strain_text = _STRAIN % tuple(strain.tolist()) if finite else "null"
    return (
        _TEMPLATE
        % (
            seq,
            mcu_time_us,
            host_time,
            point_text,
            *strain_raw,
            strain_text,
            json.dumps(patch_id),
            json.dumps(model_id),
            status if finite else "invalid",
            *flags,
            health_json,
            "true" if degraded else "false",
            used_json,
        )
    ).encode()
