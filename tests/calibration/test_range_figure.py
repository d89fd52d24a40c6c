"""The held-out error over the claimed range (calibration/range_figure.py): every level weighted alike."""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.calibration.coverage import classify
from shapesense.calibration.range_figure import over_range
from shapesense.sim.physics import plate


def _shapes(levels, seed=0):
    rng = np.random.default_rng(seed)
    return np.array([plate.feature_points(plate.random_deformation(rng, "bend_long", lv)) for lv in levels])


def test_a_mild_session_is_not_reported_by_its_mild_majority():
    points = _shapes([1] * 60 + [3] * 30 + [5] * 10)
    levels = np.array([classify(p)[1] for p in points])
    errors = np.where(levels >= 4, 0.4, 0.05)  # what a model does: worse at the tight bends
    figure = over_range(errors, points, np.repeat(np.arange(10), 10))
    present = sorted(set(levels.tolist()))
    expected = np.mean([errors[levels == lv].mean() for lv in present])
    assert figure["mean_distance_mm"] == pytest.approx(expected)
    assert figure["mean_distance_mm"] > 1.5 * errors.mean()  # the plain mean hides the tight bends
    assert figure["standard_error_mm"] is not None and figure["standard_error_mm"] < 0.1
    assert figure["missing"] == [f"L{lv}" for lv in range(1, 6) if lv not in present]


def test_levels_with_no_held_out_sample_are_named_and_one_block_has_no_spread():
    points = _shapes([1] * 10)
    figure = over_range(np.full(10, 0.1), points, np.zeros(10))
    assert "L5" in figure["missing"] and figure["standard_error_mm"] is None


def test_the_reported_figure_pools_every_sample_scored_when_it_was_not_fitted_on():
    from shapesense.calibration.commission import reported_figure

    adaptation = {
        "samples": 900,
        "held_out": 100,
        "after": {"mean_distance_mm": 0.35, "by_block": {"standard_error_mm": 0.1, "blocks": 5}},
        "selection": {
            "winner": "0.5·recal | 0.5·mlp",
            "folds": 5,
            "candidates": {"recal": {"mean_mm": 0.3}},
            "blends_top": {"0.5·recal | 0.5·mlp": {"mean_mm": 0.2, "std_mm": 0.02}},
        },
    }
    figure = reported_figure(adaptation)
    assert figure["mean_distance_mm"] == pytest.approx((900 * 0.2 + 100 * 0.35) / 1000)
    assert 0.005 < figure["standard_error_mm"] < 0.02 and "cross-validation" in figure["from"]
    chosen = dict(adaptation, selection={"winner": "paper"})  # --method paper: nothing cross-validated
    assert reported_figure(chosen)["mean_distance_mm"] == 0.35


def test_the_reported_figure_weighs_every_level_alike_when_each_sample_error_is_at_hand():
    from shapesense.calibration.commission import reported_figure

    points = _shapes([1] * 60 + [3] * 30 + [5] * 10)  # 90 adaptation samples, then 10 held out
    levels = np.array([classify(p)[1] for p in points])
    errors = np.where(levels >= 4, 0.4, 0.05)
    adaptation = {
        "samples": 90,
        "held_out": 10,
        "after": {"mean_distance_mm": 0.4, "by_block": {"standard_error_mm": 0.01, "blocks": 2}},
        "selection": {"winner": "recal", "folds": 5, "candidates": {"recal": {"mean_mm": 0.05, "std_mm": 0.01}}},
    }
    figure = reported_figure(adaptation, (errors, points, np.repeat(np.arange(10), 10)))
    present = sorted(set(levels.tolist()))
    assert figure["mean_distance_mm"] == pytest.approx(np.mean([errors[levels == lv].mean() for lv in present]))
    assert figure["mean_distance_mm"] > 1.5 * errors.mean() and "every level" in figure["from"]
    unweighted = reported_figure(adaptation, (errors[:50], points[:50], np.zeros(50)))  # not every sample: pooled
    assert unweighted["mean_distance_mm"] == pytest.approx((90 * 0.05 + 10 * 0.4) / 100)
