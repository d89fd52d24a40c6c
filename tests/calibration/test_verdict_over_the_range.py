"""The verdict's sceptic comparison weighs the held-out samples as the card claims the range (every level alike):
a session's many mild shapes, where a fit from scratch does as well as any, do not outvote its few large bends."""

from __future__ import annotations

import numpy as np
from shapesense.calibration.commission import judge, over_the_range
from shapesense.host import point_grid

MILD, LARGE = 0.003, 0.02  # peak curvatures (1/mm) of a long bend that classify as L1 and L5


def _bends(curvatures: np.ndarray) -> np.ndarray:
    """Long bends (T, 20, 3) mm relative to point 11, one per curvature."""
    flat = point_grid.flat_points()
    x = flat[:, 0] - flat[:, 0].mean()
    points = np.repeat(flat[None], len(curvatures), axis=0)
    points[:, :, 2] = 0.5 * curvatures[:, None] * x**2
    return points - points[:, 10:11]


def _session(installed_large: float, scratch_large: float):
    """95 mild and 5 large held-out bends in 10 blocks; the installed model 0.14 mm on the mild ones, a
    from-scratch MLP 0.08 mm; on the large ones as given."""
    curvatures = np.r_[np.full(95, MILD), np.full(5, LARGE)]
    installed = np.r_[np.full(95, 0.14), np.full(5, installed_large)]
    scratch = np.r_[np.full(95, 0.08), np.full(5, scratch_large)]
    blocks = np.arange(100) % 10
    adaptation = {"from_scratch": {"mlp": {"per_sample_mm": scratch.tolist()}}}
    plain = {"mlp": float(scratch.mean())}
    return (installed, _bends(curvatures), blocks), adaptation, plain, float(installed.mean())


def test_a_fit_from_scratch_that_wins_only_on_mild_shapes_does_not_fail_the_patch():
    held_out, adaptation, plain, installed_mean = _session(installed_large=0.2, scratch_large=0.45)
    assert plain["mlp"] + 0.02 < installed_mean  # by the plain mean, the sceptic's fit wins
    assert judge(installed_mean, plain, 5.0)[0] == "FAIL"
    compared, weighted, spread = over_the_range(held_out, adaptation, plain, {"mlp": None})
    assert abs(compared - 0.17) < 1e-9 and abs(weighted["mlp"] - 0.265) < 1e-9  # (0.14 + 0.2) / 2, (0.08 + 0.45) / 2
    assert judge(installed_mean, weighted, 5.0, scratch_uncertainty_mm=spread, compared_mm=compared)[0] == "PASS"


def test_a_fit_from_scratch_that_wins_over_the_range_still_fails_it():
    held_out, adaptation, plain, installed_mean = _session(installed_large=0.45, scratch_large=0.2)
    compared, weighted, spread = over_the_range(held_out, adaptation, plain, {"mlp": None})
    verdict, reasons = judge(installed_mean, weighted, 5.0, scratch_uncertainty_mm=spread, compared_mm=compared)
    assert verdict == "FAIL" and "every level weighted alike" in reasons[0]


def test_without_per_sample_errors_the_plain_figures_are_judged():
    held_out, _, plain, _ = _session(0.2, 0.45)
    assert over_the_range(held_out, {"from_scratch": {"mlp": {}}}, plain, {"mlp": 0.01}) == (None, plain, {"mlp": 0.01})
