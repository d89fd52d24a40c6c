"""The held-out error over the range the model claims, not over what the session happened to hold.

A session's samples are mostly mild: every bend passes through L1 and L2 on its way to L5 and back, so a
plain mean of the held-out errors is weighted toward the easy shapes, while the card claims every level
alike (the independent test of a patch draws levels 1..5 uniformly). Here each held-out sample's level is
read from its labelled shape (coverage.classify), the mean error is taken per level and the levels are
weighted equally; its uncertainty is the spread of the same figure over held-out blocks drawn again with
replacement (BOOTSTRAP times). A level with no held-out sample is left out and named.
"""

from __future__ import annotations

import numpy as np
from shapesense.calibration.coverage import LEVELS, classify

BOOTSTRAP = 200


def _by_level(errors: np.ndarray, levels: np.ndarray) -> dict[int, float]:
    return {lv: float(errors[levels == lv].mean()) for lv in range(1, LEVELS + 1) if (levels == lv).any()}


def over_range(errors_mm: np.ndarray, points_mm: np.ndarray, blocks: np.ndarray, seed: int = 0) -> dict:
    """Level-weighted mean error of held-out samples (errors (T,), their labelled shapes (T, 20, 3), their
    time blocks (T,)), its bootstrap standard error over blocks, the per-level means and the levels missing."""
    levels = np.array([classify(p)[1] for p in points_mm])  # (T,) 0 = flat
    per_level = _by_level(errors_mm, levels)
    if not per_level:
        return {"mean_distance_mm": float(errors_mm.mean()), "standard_error_mm": None, "per_level": {}, "missing": []}
    names = np.unique(blocks)
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(BOOTSTRAP if len(names) > 1 else 0):
        chosen = np.concatenate([np.flatnonzero(blocks == b) for b in rng.choice(names, len(names))])
        drawn = _by_level(errors_mm[chosen], levels[chosen])
        if drawn.keys() == per_level.keys():
            draws.append(np.mean(list(drawn.values())))
    return {
        "mean_distance_mm": float(np.mean(list(per_level.values()))),
        "standard_error_mm": float(np.std(draws)) if len(draws) > 10 else None,
        "per_level": {f"L{lv}": round(v, 4) for lv, v in per_level.items()},
        "missing": [f"L{lv}" for lv in range(1, LEVELS + 1) if lv not in per_level],
    }
