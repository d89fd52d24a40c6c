"""Training, resuming, DDP, adaptation and evaluation, end to end on small twin datasets."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from shapesense.main import main
from shapesense.models import bundle
from shapesense.models.adapt import AdaptConfig, adapt_and_save, choose_samples, finetune
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.dataset import Dataset
from shapesense.models.train import learning_rate, preset, train
from shapesense.sim import dataset_gen
from shapesense.sim.physics.sensor_array import builtin_array

pytestmark = pytest.mark.slow  # trains models, renders or drives a browser: not in make test-fast


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("data")
    paths = {}
    for array_id, n in (("a", 640), ("c", 400)):
        paths[array_id] = root / f"{array_id}.npz"
        dataset_gen.generate(builtin_array(array_id), n, seed=5).save(paths[array_id])
    return paths


@pytest.fixture(scope="module")
def base(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("base")
    assert main(["train", "--data", str(data["a"]), "--out", str(out), "--preset", "ci", "--quiet"]) == 0
    return out


def test_train_writes_weights_onnx_card_and_checkpoint(base, data):
    card = json.loads((base / "card.json").read_text())
    assert {"model.pt", "model.onnx", "card.json", "checkpoint.pt"} <= {p.name for p in base.iterdir()}
    assert card["training_data_sha256"] == Dataset.load(data["a"]).content_hash()
    assert card["training"]["meta"]["tasks"] == 3 and len(card["metrics"]["history"]) == 4
    assert card["input"]["name"] == "strain" and card["output"]["name"] == "points"
    assert len(card["normalisation"]["input_offset_counts"]) == 6
    checkpoint = torch.load(base / "checkpoint.pt", weights_only=False)
    assert checkpoint["epoch"] == 4 and checkpoint["data_sha256"] == card["training_data_sha256"]
    assert card["training"]["lr_schedule"] == "cosine"


def test_resume_continues_from_the_checkpoint(base, data, tmp_path):
    run = tmp_path / "run"
    dataset = Dataset.load(data["a"])
    cfg = preset("ci", meta=False)
    cfg.epochs = 1
    train(dataset, run, cfg, progress=False)
    cfg.epochs = 3
    card = train(dataset, run, cfg, resume=True, progress=False)
    assert [h["epoch"] for h in card["metrics"]["history"]] == [1, 2, 3]
    other = dataset.subset(np.arange(100))
    with pytest.raises(ValueError, match="other data"):
        train(other, run, cfg, resume=True, progress=False)


def test_the_learning_rate_follows_the_schedule_into_the_optimiser(base, data, tmp_path):
    cfg = preset("ci", meta=False)
    assert cfg.lr_schedule == "cosine"
    assert learning_rate(cfg, 0, 100) == pytest.approx(cfg.lr)
    assert learning_rate(cfg, 50, 100) == pytest.approx(cfg.lr / 2)
    assert learning_rate(cfg, 100, 100) == pytest.approx(0.0, abs=1e-12)
    cfg.lr_schedule = "constant"
    assert learning_rate(cfg, 99, 100) == cfg.lr
    cfg.lr_schedule = "linear"
    with pytest.raises(ValueError, match="unknown lr_schedule"):
        learning_rate(cfg, 0, 10)
    cfg = preset("ci", meta=False)
    cfg.epochs = 1
    dataset = Dataset.load(data["a"]).subset(np.arange(320))  # 256 training samples: 4 batches of 64
    train(dataset, tmp_path / "run", cfg, progress=False)
    used = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["optimiser"]["param_groups"][0]["lr"]
    assert used == pytest.approx(learning_rate(cfg, 3, 4)) and used < cfg.lr / 2


def test_training_lowers_the_error_below_the_mean_shape(base, data):
    dataset = Dataset.load(data["a"])
    mean_shape = np.linalg.norm(dataset.points_mm - dataset.points_mm.mean(0), axis=-1).mean()
    card = json.loads((base / "card.json").read_text())
    assert card["metrics"]["test"]["mean_distance_mm"] < mean_shape


def test_ddp_with_two_gloo_processes_keeps_ranks_in_step(data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_port",
            "29533",
            "-m",
            "shapesense",
            "train",
            "--data",
            str(data["a"]),
            "--out",
            str(out),
            "--preset",
            "ci",
            "--epochs",
            "1",  # ranks in step after one epoch's all-reduces as after four
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert ranks[0]["world"] == 2 and ranks[0]["checksum"] == pytest.approx(ranks[1]["checksum"], abs=1e-9)
    assert (out / "model.onnx").exists()


def test_adapt_command_writes_an_adapted_model_with_before_and_after(base, data, tmp_path):
    out = tmp_path / "adapted"
    assert main(["adapt", "--base", str(base), "--data", str(data["c"]), "--out", str(out), "--samples", "200"]) == 0
    card = json.loads((out / "card.json").read_text())
    report = card["metrics"]["adaptation"]
    assert (
        card["kind"] == "adapted"
        and card["base_model_sha256"] == json.loads((base / "card.json").read_text())["onnx_sha256"]
    )
    assert report["samples"] == 200 and report["held_out"] == 40
    assert report["after"]["mean_distance_mm"] < report["before"]["mean_distance_mm"]
    result = tmp_path / "eval.json"
    assert main(["evaluate", "--model", str(out / "model.onnx"), "--data", str(data["c"]), "--json", str(result)]) == 0
    assert json.loads(result.read_text())["mean_distance_mm"] > 0


def test_adaptation_runs_the_encoder_once_and_trains_only_the_chosen_tensors(base, data):
    loaded = bundle.load(base)
    dataset = Dataset.load(data["c"])
    idx, _ = choose_samples(dataset, AdaptConfig(samples=64))
    x = torch.from_numpy(loaded.norm.inputs(dataset.strain_counts[idx]))
    y = torch.from_numpy(dataset.points_mm[idx])
    calls = []
    loaded.model.encoder.embed.register_forward_hook(lambda *_: calls.append(1))
    before = {n: p.detach().clone() for n, p in loaded.model.named_parameters()}
    finetune(loaded.model, x, y, AdaptConfig(steps=20))
    assert len(calls) == 1
    changed = {n for n, p in loaded.model.named_parameters() if not torch.equal(p, before[n])}
    assert changed == {"decoder.gat2.bias", "decoder.head.weight", "decoder.head.bias"}


def test_broken_inputs_are_clear_errors(base, data, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "model.pt").write_bytes(b"not a model")
    (broken / "card.json").write_text("{}")
    with pytest.raises(ValueError, match="not a loadable model"):
        bundle.load(broken)
    assert main(["adapt", "--base", str(broken), "--data", str(data["c"]), "--out", str(tmp_path / "x")]) == 2
    (tmp_path / "bad.onnx").write_bytes(b"\x00garbage")
    assert main(["evaluate", "--model", str(tmp_path / "bad.onnx"), "--data", str(data["c"])]) == 2
    assert (
        main(
            [
                "adapt",
                "--base",
                str(base),
                "--data",
                str(data["c"]),
                "--out",
                str(tmp_path / "y"),
                "--samples",
                "100000",
            ]
        )
        == 2
    )
    assert "cannot adapt on 100000 samples" in capsys.readouterr().err
    report = adapt_and_save(base, Dataset.load(data["c"]), tmp_path / "all", AdaptConfig(use_all=True))
    assert report["held_out"] == 0 and report["samples"] == 400


def test_a_tared_adaptation_does_not_see_the_bridge_offsets(tmp_path):
    from daemon_helpers import train_tiny_model

    base = train_tiny_model(tmp_path / "base")
    data = dataset_gen.generate(builtin_array("b"), 300, seed=4)
    rest = data.strain_counts[data.level == 0].mean(axis=0)
    offset = np.array([2.0e6, -1.5e6, 0.5e6, 3.0e6, -2.5e6, 1.0e6])  # bonding pre-strain of another patch
    shifted = Dataset(data.strain_counts + offset.astype(np.int32), data.points_mm, data.timestamps_s, "b2")
    plain = adapt_and_save(base, data, tmp_path / "a", AdaptConfig(data_ratio=1.0), rest)
    moved = adapt_and_save(base, shifted, tmp_path / "b", AdaptConfig(data_ratio=1.0), rest + offset)
    assert abs(plain["after"]["mean_distance_mm"] - moved["after"]["mean_distance_mm"]) < 1e-3
    assert abs(plain["before"]["mean_distance_mm"] - moved["before"]["mean_distance_mm"]) < 1e-3
    assert moved["before_untared"]["mean_distance_mm"] > moved["before"]["mean_distance_mm"] + 0.1


def test_linear_recalibration_undoes_cross_talk_that_per_channel_gains_cannot(base):
    from shapesense.models import baselines

    model = BaseRuntime(base)
    rng = np.random.default_rng(3)
    x_true = rng.normal(0, 1, (96, 6)).astype(np.float32)  # 42 parameters: 96 samples pin them (and cost a third)
    y = model(x_true)  # what the base says for the reference patch
    mix = np.eye(6) + 0.25 * rng.normal(0, 1, (6, 6)) * (1 - np.eye(6))  # another patch's cross-talk
    x_seen = (x_true @ np.linalg.inv(mix).T + 0.3).astype(np.float32)

    def error(predict) -> float:
        return float(np.linalg.norm(predict(x_seen) - y, axis=-1).mean())

    untouched = float(np.linalg.norm(model(x_seen) - y, axis=-1).mean())
    linear = error(baselines.linear_recalibration(model, x_seen, y))
    affine = error(baselines.affine_recalibration(model, x_seen, y))
    assert linear < 0.2 * untouched and linear < 0.5 * affine and affine < untouched


def test_the_per_channel_recalibration_moves_only_gains_and_offsets(base):
    from shapesense.models.recalibration import fit_recalibration

    model = BaseRuntime(base)
    rng = np.random.default_rng(4)
    x_true = rng.normal(0, 1, (64, 6)).astype(np.float32)
    y = model(x_true)
    gains = rng.uniform(0.7, 1.3, 6).astype(np.float32)
    a, b = fit_recalibration(model, x_true / gains - 0.2, y, diagonal=True)
    assert np.count_nonzero(a - np.diag(np.diag(a))) == 0  # no cross-talk term was fitted
    np.testing.assert_allclose(np.diag(a), gains, rtol=0.1)  # the gains it undoes
