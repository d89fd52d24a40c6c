"""Adaptation methods, auto selection by cross-validation, export parity, and random twin patches."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from adaptation_fixtures import base, patch_c, torch_base, xy  # noqa: F401 (fixtures)
from shapesense.host import model_card as mc
from shapesense.host.inference import load_model
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.main import main
from shapesense.models.adapt import AdaptConfig, adapt_and_save, choose_samples
from shapesense.models.dataset import Dataset
from shapesense.models.evaluate import OnnxModel, metrics_of
from shapesense.models.export import InferenceForm
from shapesense.models.fits import fit_methods
from shapesense.models.method_names import AUTO_CANDIDATES, METHODS
from shapesense.models.selection import cross_validate, fold_of, parse_blend, select_and_fit
from shapesense.sim.physics.sensor_array import random_array


def _error(pred: np.ndarray, truth: np.ndarray) -> float:
    return metrics_of(pred, truth)["mean_distance_mm"]


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_every_method_beats_the_unadapted_base_on_a_strongly_different_patch(base, patch_c):
    x, y = xy(base, patch_c)
    xa, ya, xt, yt = x[:170], y[:170], x[200:], y[200:]
    fitted = fit_methods(METHODS, base, xa, ya)
    before = _error(base(xt), yt)
    errors = {name: _error(form.predict(xt), yt) for name, form in fitted.items()}
    assert before > 0.9  # c untared: the base alone is about 1.2 mm off
    assert all(e < 0.75 * before for e in errors.values()), errors
    # the recalibration undoes what the paper's decoder subset cannot: the input side of the difference
    assert errors["recal"] < 0.5 * errors["paper"]
    assert errors["recal+residual"] < errors["recal"]
    assert min(errors["recal"], errors["recal+residual"]) < min(errors["ridge"], errors["mlp"])


def test_the_base_is_never_modified_by_fitting(base, patch_c):
    x, y = xy(base, patch_c)
    net = base.torch_bundle.model  # the torch methods fine-tune copies of it
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    fit_methods(("paper", "recal+decoder"), base, x[:60], y[:60])
    assert all(torch.equal(p, before[n]) for n, p in net.named_parameters())


def test_recalibration_recovers_a_known_input_distortion(base):
    rng = np.random.default_rng(3)
    x_true = rng.normal(0, 1, (300, 6)).astype(np.float32)
    y = base(x_true)  # what the base says for the reference patch
    mix = np.eye(6) + 0.2 * rng.normal(0, 1, (6, 6)) * (1 - np.eye(6))
    x_seen = ((x_true - 0.4) @ np.linalg.inv(mix).T).astype(np.float32)  # cross-talk and an offset
    form = fit_methods(["recal"], base, x_seen, y)["recal"]
    assert _error(form.predict(x_seen), y) < 0.02 * _error(base(x_seen), y)
    recovered = form.matrix
    assert np.abs(recovered - mix).max() < 0.05


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_cross_validation_picks_a_from_scratch_fit_when_the_base_has_nothing_to_offer(base):
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1, (120, 6)).astype(np.float32)
    weights = rng.normal(0, 2, (6, 60))
    y = (x @ weights + 0.5 * (x[:, :1] * x[:, 1:2])).reshape(-1, 20, 3).astype(np.float32)  # quadratic, exact
    form, record = select_and_fit(base, x, y)
    assert record["winner"] == "ridge" or (parse_blend(record["winner"]) or ("",))[:2].count("ridge") == 1
    assert record["candidates"]["ridge"]["mean_mm"] < 0.5 * record["candidates"]["recal"]["mean_mm"]
    assert set(record["candidates"]) == set(AUTO_CANDIDATES)
    assert _error(form.predict(x), y) < 0.05


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_cross_validation_picks_the_recalibration_when_the_patch_is_the_base_behind_a_matrix(base):
    rng = np.random.default_rng(1)
    x_true = rng.normal(0, 1, (150, 6)).astype(np.float32)
    y = base(x_true)
    mix = np.eye(6) + 0.3 * rng.normal(0, 1, (6, 6)) * (1 - np.eye(6))
    x_seen = (x_true @ np.linalg.inv(mix).T).astype(np.float32)
    scores, _ = cross_validate(base, x_seen, y, METHODS, folds=5)  # every method, paper's included
    best = min(("paper", "recal", "ridge", "mlp"), key=lambda n: scores[n]["mean_mm"])
    assert best == "recal"
    assert scores["recal"]["mean_mm"] < 0.25 * scores["mlp"]["mean_mm"]


def test_folds_cover_every_sample_once_and_are_balanced():
    fold = fold_of(53, 5, seed=2)
    counts = np.bincount(fold)
    assert counts.sum() == 53 and counts.max() - counts.min() <= 1
    assert not np.array_equal(fold, fold_of(53, 5, seed=3))


def test_auto_needs_enough_samples(base, patch_c):
    x, y = xy(base, patch_c)
    with pytest.raises(ValueError, match="at least 10 samples"):
        select_and_fit(base, x[:6], y[:6])


@pytest.mark.slow  # training or fitting: not in make test-fast
@pytest.mark.parametrize("method", ["auto", "recal+residual", "mlp", "ridge", "paper"])
def test_the_adapted_model_is_one_onnx_graph_the_daemon_runs_as_evaluated(method, patch_c, tmp_path):
    cfg = AdaptConfig(method=method, samples=170)
    report = adapt_and_save(SHIPPED_BASE_MODEL, patch_c, tmp_path / "m", cfg)
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["card.json", "model.onnx"]  # no torch weights
    onnx = OnnxModel(tmp_path / "m")  # the daemon's runtime
    counts = patch_c.strain_counts[:1000]
    every = onnx.predict(counts)
    for batch in (1, 3):
        assert np.abs(onnx.predict(counts[:batch]) - every[:batch]).max() < 1e-4
    card = json.loads((tmp_path / "m" / "card.json").read_text())
    assert card["input"]["name"] == "strain" and card["output"]["shape"] == ["batch", 20, 3]
    assert card["kind"] == "adapted" and card["metrics"]["adaptation"]["installed"] == report["installed"]
    assert card[mc.MODEL_ID] == load_model(tmp_path / "m").model_id
    if method != "auto":
        assert report["installed"] == method
    _, test_idx = choose_samples(patch_c, cfg)  # the held-out split the report's `after` was measured on
    served = _error(onnx.predict(patch_c.strain_counts[test_idx]), patch_c.points_mm[test_idx])
    assert abs(served - report["after"]["mean_distance_mm"]) < 1e-3


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_shapesense_adapt_defaults_to_auto_and_records_every_candidate(patch_c, tmp_path, capsys):
    data = tmp_path / "c.npz"
    patch_c.save(data)
    common = ["adapt", "--data", str(data)]  # --base: the shipped base by default
    assert main([*common, "--samples", "170", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "held-out mean distance" in out and "best from-scratch fit" in out
    card = json.loads((tmp_path / "o" / "card.json").read_text())
    shipped = json.loads((SHIPPED_BASE_MODEL / "card.json").read_text())
    assert card[mc.BASE_MODEL_ID] == shipped[mc.MODEL_ID]  # adapted from the shipped base
    adaptation = card["metrics"]["adaptation"]
    selection = adaptation["selection"]
    assert adaptation["method"] == "auto" and selection["winner"] == adaptation["installed"]
    assert set(selection["candidates"]) == set(AUTO_CANDIDATES)
    assert all({"mean_mm", "std_mm"} <= set(v) for v in selection["candidates"].values())
    assert "cross-validated" in selection["why"]
    # the installed model beats what a sceptic fits from scratch on the same samples, on held-out data
    scratch = min(v["mean_distance_mm"] for v in adaptation["from_scratch"].values())
    assert adaptation["after"]["mean_distance_mm"] < scratch
    served = load_model(tmp_path / "o")  # the daemon's view: the samples it was adapted on are in range
    inside = served.in_range(served.normalise(patch_c.strain_counts, served.card_tare))
    assert inside is not None and inside.mean() > 0.95 and not served.in_range(np.full((1, 6), 50.0))[0]
    assert main([*common, "--samples", "170", "--out", str(tmp_path / "q"), "--base", str(tmp_path / "o")]) == 2
    assert "adapt from a base model" in capsys.readouterr().err
    assert main([*common, "--samples", "6", "--out", str(tmp_path / "r")]) == 2
    assert "at least 10 samples" in capsys.readouterr().err
    chosen = ["--samples", "60", "--candidates", "paper,recal", "--out", str(tmp_path / "s")]
    assert main([*common, *chosen]) == 0  # the paper's method can be put back among the candidates
    card = json.loads((tmp_path / "s" / "card.json").read_text())
    assert set(card["metrics"]["adaptation"]["selection"]["candidates"]) == {"paper", "recal"}
    assert main([*common, "--samples", "60", "--candidates", "recal,bogus", "--out", str(tmp_path / "t")]) == 2
    assert "bogus" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: an unknown method is a usage error
        main(
            [
                "adapt",
                "--base",
                str(SHIPPED_BASE_MODEL),
                "--data",
                str(data),
                "--out",
                str(tmp_path / "p"),
                "--method",
                "x",
            ]
        )


def test_random_arrays_are_reproducible_and_scale_with_severity():
    a1, a2, other = random_array(4, 1.2), random_array(4, 1.2), random_array(5, 1.2)
    assert a1 == a2 and a1.to_json() != other.to_json() and a1.array_id == "r4-s1.2"
    spread = [np.std(np.log(random_array(s, sev).gain)) for sev in (0.3, 2.0) for s in range(10)]
    assert np.mean(spread[10:]) > 3 * np.mean(spread[:10])
    offsets = [np.abs(random_array(s, sev).offset_counts).mean() for sev in (0.6, 1.8) for s in range(10)]
    assert np.mean(offsets[10:]) > 4 * np.mean(offsets[:10])
    with pytest.raises(ValueError, match="severity"):
        random_array(1, -1.0)


def test_sim_cli_writes_random_array_parameters_and_datasets(tmp_path):
    params = tmp_path / "r.json"
    assert main(["sim", "array", "--random", "7", "--severity", "0.9", "--out", str(params)]) == 0
    dataset = ["sim", "dataset", "--samples", "20", "--out"]
    assert main([*dataset, str(tmp_path / "d.npz"), "--random", "7", "--severity", "0.9"]) == 0
    assert main([*dataset, str(tmp_path / "e.npz"), "--array-params", str(params)]) == 0
    d, e = Dataset.load(tmp_path / "d.npz"), Dataset.load(tmp_path / "e.npz")
    assert d.array_id == "r7-s0.9" and np.array_equal(d.strain_counts, e.strain_counts)
    assert main(["sim", "array"]) == 2


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_the_verdict_fails_when_a_from_scratch_fit_beats_the_adapted_model(patch_c, tmp_path):
    from shapesense.calibration import commission

    paper = tmp_path / "paper"
    adapt_and_save(
        SHIPPED_BASE_MODEL, patch_c, paper, AdaptConfig(method="paper", data_ratio=1.0)
    )  # c: 0.6 mm, ridge 0.3 mm
    report = commission.verify(paper, tmp_path / "r1")
    assert report["verdict"] == "FAIL" and report["after"]["mean_distance_mm"] < 5.0
    assert any("not better than a" in r for r in report["verdict_reasons"])
    with pytest.raises(ValueError, match="not installed"):
        commission.install(paper, tmp_path / "registry", "P1", report)
    auto = tmp_path / "auto"
    adapt_and_save(SHIPPED_BASE_MODEL, patch_c, auto, AdaptConfig(data_ratio=1.0))
    assert commission.verify(auto, tmp_path / "r2")["verdict"] == "PASS"
    strict = commission.verify(auto, tmp_path / "r3", max_error_mm=0.05)  # a technician's tighter limit
    assert strict["verdict"] == "FAIL" and strict["threshold_mm"] == 0.05
    assert strict["verdict_reasons"] == [r for r in strict["verdict_reasons"] if "above the limit of 0.05 mm" in r]
    saved = json.loads((tmp_path / "r3" / "report.json").read_text())
    assert saved["verdict"] == "FAIL" and saved["method"] == strict["method"]


def test_judge_rules():
    from shapesense.calibration.commission import judge

    assert judge(0.2, {"ridge": 0.3, "mlp": 0.25}, 5.0) == ("PASS", [])
    verdict, reasons = judge(0.28, {"ridge": 0.3, "mlp": 0.25}, 5.0)
    assert verdict == "FAIL" and "mlp" in reasons[0]
    # closer than the labels' own error: not told apart by them (LABEL_RESOLUTION_MM, with no uncertainty known)
    assert judge(0.26, {"ridge": 0.3, "mlp": 0.25}, 5.0) == ("PASS", [])
    assert judge(0.015, {"ridge": 0.014, "mlp": 0.05}, 5.0, scratch_uncertainty_mm={"ridge": 1e-4})[0] == "PASS"
    verdict, reasons = judge(6.0, None, 5.0)
    assert verdict == "FAIL" and "above the limit" in reasons[0]
    assert judge(float("nan"), None, 5.0)[0] == "FAIL"
    assert judge(0.3, {"ridge": 0.3, "mlp": 0.35}, 5.0, installed="ridge") == ("PASS", [])  # the ridge installed
    assert judge(0.33, {"ridge": 0.3, "mlp": 0.35}, 5.0, installed="recal")[0] == "FAIL"
    assert judge(0.3, {"ridge": 0.3, "mlp": 0.25}, 5.0, installed="ridge")[0] == "FAIL"  # the MLP was better
    spans = [1.1e5, 4.4e5, 300.0, 4.9e5, 1.7e5, 1.4e5]  # gauge 2 (0..5, as the socket API) spans only its noise
    verdict, reasons = judge(0.2, None, 5.0, gauge_ranges=spans)
    assert verdict == "FAIL" and len(reasons) == 1 and reasons[0].startswith("gauge 2 barely moved")
    assert reasons[0].endswith("--exclude-gauge 2")  # the flag the message names leaves out that very gauge
    assert judge(0.2, None, 5.0, gauge_ranges=[1.1e5, 4.4e5, 6e6, 4.9e5, 1.7e5, 1.4e5]) == ("PASS", [])
    # a session of mild shapes: many samples of every family, none at the tighter levels, is not a PASS
    mild = {f: [40, 30, 2, 0, 0] for f in ("bend_long", "bend_short", "diagonal", "twist", "corner", "multi_corner")}
    verdict, reasons = judge(0.2, None, 5.0, mild | {"fold": [0] * 5}, 3)
    assert verdict == "FAIL" and len(reasons) == 1 and "bend long L3,4,5" in reasons[0] and "fold" not in reasons[0]
    full = {f: [3] * 5 for f in mild}
    assert judge(0.2, None, 5.0, full | {"fold": [0] * 5}, 3) == ("PASS", [])
    assert judge(0.2, None, 5.0, mild, 0) == ("PASS", [])  # no coverage rule: a rehearsal's choice
    # "better than from scratch" within what a few held-out stretches can tell apart
    assert judge(0.269, {"mlp": 0.264}, 5.0, scratch_uncertainty_mm={"mlp": 0.01}) == ("PASS", [])
    verdict, reasons = judge(0.30, {"mlp": 0.264}, 5.0, scratch_uncertainty_mm={"mlp": 0.01})
    assert verdict == "FAIL" and "by more than 0.020 mm: twice its uncertainty" in reasons[0]


def test_the_onednn_products_compute_torchs_products_and_step_aside_for_gradients(torch_base, monkeypatch):
    from shapesense.models import dense_products
    from torch.func import jvp

    form = InferenceForm(torch_base.model).eval()
    x = torch.from_numpy(np.random.default_rng(6).normal(0, 1, (120, 6)).astype(np.float32))  # 2400 node rows
    with torch.no_grad():
        fast = form(x)
        monkeypatch.setattr(dense_products, "_ONEDNN", None)  # torch's own products
        plain = form(x)
        monkeypatch.undo()
    assert torch.allclose(fast, plain, atol=1e-4)
    if dense_products._ONEDNN is None:
        pytest.skip("this torch build has no oneDNN linear")
    rows = torch.zeros(dense_products.ONEDNN_MIN_ROWS, 6)
    assert dense_products._onednn_allowed(rows, torch.ones(3, 6))
    assert not dense_products._onednn_allowed(rows[:-1], torch.ones(3, 6))  # small: torch's, no kernel to build
    x = torch.from_numpy(np.random.default_rng(7).normal(0, 1, (dense_products.ONEDNN_MIN_ROWS, 6)).astype(np.float32))
    weight = torch.randn(4, 6, requires_grad=True)
    dense_products.linear(x, weight).sum().backward()  # reverse mode: torch's product, which has a gradient
    assert torch.allclose(weight.grad, x.sum(dim=0).expand(4, 6), atol=1e-3)
    bias = torch.zeros(4, requires_grad=True)  # a bias that needs its gradient: torch's product too
    dense_products.linear(x, weight.detach(), bias).sum().backward()
    assert torch.allclose(bias.grad, torch.full((4,), float(len(x))))
    direction = torch.zeros_like(x)
    direction[:, 2] = 1.0  # forward mode along input 2: the tangent of x W^T is column 2 of W
    _, tangent = jvp(lambda z: dense_products.linear(z, weight.detach()), (x,), (direction,))
    assert torch.allclose(tangent, weight.detach()[:, 2].expand(len(x), 4), atol=1e-6)


def test_the_inference_form_decodes_as_the_network_at_every_stage(torch_base):

    base = torch_base
    form = InferenceForm(base.model).eval()
    x = torch.from_numpy(np.random.default_rng(5).normal(0, 1, (30, 6)).astype(np.float32))
    with torch.no_grad():
        for stop in (None, 2, 3, 4, 5):
            assert torch.allclose(form.decode(form.encode(x), stop=stop), base.model(x, stop=stop), atol=1e-4)


def test_light_adam_takes_torch_adams_steps():
    from shapesense.models.light_adam import LightAdam

    torch.manual_seed(3)
    start = [torch.randn(4, 3), torch.randn(3)]
    paths = []
    for make in (lambda ps: torch.optim.Adam(ps, lr=0.05, weight_decay=1e-3), lambda ps: LightAdam(ps, 0.05, 1e-3)):
        params = [p.clone().requires_grad_(True) for p in start]
        optimiser = make(params)
        for step in range(25):
            optimiser.zero_grad()
            (((torch.ones(2, 4) * step) @ params[0] + params[1]) ** 2).sum().backward()
            optimiser.step()
        paths.append([p.detach() for p in params])
    assert not torch.allclose(paths[1][0], start[0])
    for torch_adam, light in zip(*paths, strict=True):
        assert torch.allclose(light, torch_adam, atol=1e-6)


def test_an_adaptation_method_without_a_fit_is_an_error_never_an_mlp(monkeypatch):
    from shapesense.models import fits

    monkeypatch.setattr(fits, "METHODS", (*METHODS, "new-method"))
    x, y = np.zeros((30, 6), np.float32), np.zeros((30, 20, 3), np.float32)
    with pytest.raises(ValueError, match="'new-method' has no fit"):
        fit_methods(("new-method",), None, x, y)


def test_the_sceptics_ridge_is_the_adaptations_ridge_at_one_alpha(monkeypatch):
    from shapesense.models import baselines, fits

    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(120, 6)).astype(np.float32), rng.normal(size=(120, 20, 3)).astype(np.float32)
    xt = rng.normal(size=(30, 6)).astype(np.float32)
    monkeypatch.setattr(fits, "RIDGE_ALPHAS", (3e-2,))  # the leave-one-out choice among one alpha
    ours = fits.fit_ridge(x, y).predict(xt)
    np.testing.assert_allclose(baselines.ridge(x, y, alpha=3e-2)(xt), ours, atol=1e-4)


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_the_recalibration_ends_on_every_samples_jacobian_and_converges(base, patch_c):
    from shapesense.models.recalibration import recalibrated, recalibration_fit

    x, y = xy(base, patch_c)
    x, y = x[:510], y[:510]
    rows = []
    counted = lambda z: rows.append(len(z)) or base(z)  # noqa: E731

    def cost(fit) -> float:
        predicted = base(recalibrated(x, fit.matrix, fit.offset))  # (B, 20, 3)
        return float(((predicted - y) ** 2).mean())

    fit = recalibration_fit(counted, x, y)
    fast_rows = sum(rows)
    subsample_only = recalibration_fit(base, x, y, full_iterations=0)
    rows.clear()
    converged = recalibration_fit(counted, x, y, jacobian_samples=len(x), iterations=30)
    assert fit.jacobian is not None and fit.jacobian.shape == (len(x), 60, 6)
    assert cost(fit) < 1.01 * cost(converged)  # the full-sample iterations finish what the subsample's began
    assert cost(subsample_only) > cost(fit)
    assert fast_rows < 0.75 * sum(rows)  # fewer forwards than full Jacobians all the way


@pytest.mark.slow  # training or fitting: not in make test-fast
def test_each_folds_recalibration_step_lowers_its_own_training_cost(base, patch_c):
    from shapesense.models.selection import fold_recal_fits

    x, y = xy(base, patch_c)
    x, y = x[:300], y[:300]
    fold, out = fold_of(len(x), 5, 0), [None] * 5
    everything = fold_recal_fits(base, x, y, fold, 5, 0, out)
    for k, step in enumerate(out):
        train = fold != k
        assert _error(step.predict(x[train]), y[train]) <= _error(everything.predict(x[train]), y[train])
    assert sum(step is not everything for step in out) >= 3  # most folds take their step
