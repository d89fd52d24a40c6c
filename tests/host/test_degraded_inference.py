"""Degraded inference: a failing gauge's input is filled from the others (host/imputation.py), in the daemon."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from daemon_helpers import DaemonThread, LineClient
from daemon_helpers import shapes as _shapes
from shapesense.host import model_card as mc
from shapesense.host.daemon import DaemonConfig
from shapesense.host.imputation import ImputationError, InputImputer, input_statistics
from shapesense.host.inference import ModelError, load_model
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import model_files
from shapesense.sim.devices.virtual_device import VirtualPatch
from shapesense.sim.physics.gauge_faults import GaugeFault


def test_the_fill_is_the_gaussian_conditional_mean_and_leaves_used_channels_alone():
    rng = np.random.default_rng(0)
    mixing = rng.normal(size=(6, 6))
    samples = rng.normal(size=(20000, 6)) @ mixing.T + np.arange(6)  # correlated, known mean
    stats = input_statistics(samples, "test")
    imputer = InputImputer(stats["mean"], stats["covariance"])
    x = samples[:500].astype(np.float32)
    assert imputer.fill(x, (True,) * 6) is x  # all six used: untouched
    used = (True, True, False, True, False, True)
    filled = imputer.fill(x, used)
    np.testing.assert_array_equal(filled[:, [0, 1, 3, 5]], x[:, [0, 1, 3, 5]])
    # the least-squares prediction of channels 2 and 4 from the others is the conditional mean
    design = np.c_[samples[:, [0, 1, 3, 5]], np.ones(len(samples))]
    coef = np.linalg.lstsq(design, samples[:, [2, 4]], rcond=None)[0]
    expected = np.c_[x[:, [0, 1, 3, 5]], np.ones(len(x))] @ coef
    np.testing.assert_allclose(filled[:, [2, 4]], expected, atol=2e-3 * np.abs(expected).max())
    # with nothing used, each channel is its mean
    np.testing.assert_allclose(imputer.fill(x, (False,) * 6), np.tile(stats["mean"], (len(x), 1)), atol=1e-5)


def test_a_card_with_unusable_statistics_is_refused_and_one_without_loads_without_an_imputer(tmp_path):
    with pytest.raises(ImputationError):
        input_statistics(np.zeros((5, 6)), "too few")
    model_dir = tmp_path / "m"
    shutil.copytree(SHIPPED_BASE_MODEL, model_dir)
    assert load_model(model_dir).imputer is not None  # the shipped base carries its training statistics
    card = json.loads((model_dir / "card.json").read_text())
    model_files.update_card(
        model_dir, {mc.INPUT_STATISTICS: {**card[mc.INPUT_STATISTICS], "covariance": np.zeros((6, 6)).tolist()}}
    )
    with pytest.raises(ModelError, match="positive definite"):
        load_model(model_dir)
    card.pop(mc.INPUT_STATISTICS)
    (model_dir / "card.json").write_text(json.dumps(card))
    model_files.update_card(model_dir, {})
    assert load_model(model_dir).imputer is None


@pytest.mark.slow
def test_the_daemon_leaves_a_stuck_gauge_out_and_its_shapes_stay_near_the_truth(tmp_path):
    norm = json.loads((SHIPPED_BASE_MODEL / "card.json").read_text())["normalisation"]
    latched = norm["input_rest_counts"][2] + 2.0 * norm["input_scale_counts"][2]  # latched at a large reading
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "run" / "s.sock", SHIPPED_BASE_MODEL, None, tmp_path / "state")
    with VirtualPatch(tmp_path / "tty", seed=5) as patch, DaemonThread(cfg):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        healthy = [m for m in _shapes(client, 70) if m["health"] == ["ok"] * 6]
        assert healthy and all(m["inputs_used"] == [0, 1, 2, 3, 4, 5] for m in healthy)
        # the gauge latches once healthy shapes were seen (not at a fixed device time a loaded machine may miss)
        patch.inject(GaugeFault("stuck", 2, patch.clock_s(), latched))
        client.until(lambda m: m["class"] == "SHAPE" and m["health"][2] == "stuck", 15.0)
        degraded = _shapes(client, 400)
        client.send({"class": "INFO"})
        info = client.until(lambda m: m["class"] == "INFO")
        sent = {s.sequence: s for s in patch.sent}
    assert info["model"]["degraded_inference"] is True
    assert len(degraded) == 400 and all(m["degraded"] and m["inputs_used"] == [0, 1, 3, 4, 5] for m in degraded)
    model = load_model(SHIPPED_BASE_MODEL)
    truth = np.array([sent[m["seq"]].points_mm for m in degraded])  # (400, 20, 3)
    served = np.array([m["points"] for m in degraded])
    served_error = np.linalg.norm(served - truth, axis=-1).mean()
    # what the six-input model makes of the same frames, stuck reading included, and of the healthy readings
    counts = np.array([sent[m["seq"]].counts for m in degraded], np.float64)
    unmasked_error = np.linalg.norm(model.predict(model.normalise(counts)) - truth, axis=-1).mean()
    healthy_truth = np.array([sent[m["seq"]].points_mm for m in healthy])
    healthy_error = np.linalg.norm(np.array([m["points"] for m in healthy]) - healthy_truth, axis=-1).mean()
    assert served_error < 0.4 * unmasked_error, (served_error, unmasked_error)
    assert served_error < max(3.0 * healthy_error, 0.6), (served_error, healthy_error)


def test_watch_says_which_failing_gauge_was_left_out():
    from shapesense.host.watch_cli import describe

    shape = {"class": "SHAPE", "seq": 1, "status": "ok", "model_id": "m", "points": [[0.0, 0.0, 0.0]] * 20}
    healthy = describe({**shape, "health": ["ok"] * 6, "inputs_used": list(range(6))})
    assert "DEGRADED" not in healthy
    left_out = describe({**shape, "health": ["ok", "stuck", "ok", "ok", "ok", "ok"], "inputs_used": [0, 2, 3, 4, 5]})
    assert "DEGRADED: gauge 1 stuck (left out)" in left_out
    used = describe({**shape, "health": ["ok", "stuck", "ok", "ok", "ok", "ok"], "inputs_used": list(range(6))})
    assert "still used" in used
