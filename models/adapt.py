"""Few-shot adaptation: fine-tune a fraction of the decoder on a new patch's samples, on cached features.

The encoder and every decoder stage before the first trainable tensor are frozen; their output for the
adaptation samples is computed once. Then `steps` full-batch Adam steps (lr 0.003) train the unfrozen
tensors (the last `unfreeze_ratio` of the decoder's tensors, the same subset meta-learning's inner loop
trains). The base model's input normalisation is kept: the decoder absorbs the new patch's differences.
Given the patch's rest reading (a tare), inputs are tared first, as the daemon tares them, so that bridge
offsets never reach the model and the decoder only has to absorb gains, cross-talk and placement.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from shapesense.host.inference import tared_counts
from shapesense.models import bundle
from shapesense.models.dataset import Dataset
from shapesense.models.evaluate import metrics_of
from shapesense.models.meta import first_trainable_stage, trainable_names
from shapesense.models.network import ShapeNet, shape_loss
from shapesense.models.normalise import Normalisation, split


@dataclass
class AdaptConfig:
    """Adaptation settings; defaults are the paper's (20 steps, lr 0.003, unfreeze 0.3, 10 % of the split)."""

    steps: int = 20
    lr: float = 0.003
    unfreeze_ratio: float = 0.3
    data_ratio: float = 0.1  # fraction of the new data's training split used
    samples: int | None = None  # or an exact number of samples
    seed: int = 0
    use_all: bool = False  # adapt on every given sample (no held-out split), e.g. commissioning data


def choose_samples(data: Dataset, cfg: AdaptConfig) -> tuple[np.ndarray, np.ndarray]:
    """(adaptation indices, held-out test indices) of a new patch's dataset (8:1:1 split, seeded)."""
    if cfg.use_all:
        return np.arange(len(data)), np.arange(0)
    train_idx, _, test_idx = split(len(data), cfg.seed)
    count = cfg.samples if cfg.samples is not None else int(round(cfg.data_ratio * len(train_idx)))
    if not 1 <= count <= len(train_idx):
        raise ValueError(f"cannot adapt on {count} samples: the training split has {len(train_idx)}")
    return train_idx[:count], test_idx


def finetune(model: ShapeNet, x: torch.Tensor, y: torch.Tensor, cfg: AdaptConfig) -> ShapeNet:
    """Fine-tunes `model` in place on x (B, 6) normalised, y (B, 20, 3) mm; returns it."""
    torch.backends.mha.set_fastpath_enabled(False)
    names = trainable_names(model, cfg.unfreeze_ratio)
    start = first_trainable_stage(model, names)
    params = dict(model.named_parameters())
    for name, p in params.items():
        p.requires_grad_(name in names)
    model.eval()  # no dropout; the features are a fixed function of the frozen part
    with torch.no_grad():
        features = model(x, stop=start)  # (B, ...) computed once, not once per step
    optimiser = torch.optim.Adam([params[n] for n in names], lr=cfg.lr)
    for _ in range(cfg.steps):
        optimiser.zero_grad(set_to_none=True)
        loss = shape_loss(model(features, start=start), y)
        loss.backward()
        optimiser.step()
    for p in params.values():
        p.requires_grad_(True)
    return model


def predict(model: ShapeNet, norm: Normalisation, counts: np.ndarray) -> np.ndarray:
    """Points (B, 20, 3) mm from counts (B, 6), with torch."""
    with torch.no_grad():
        return model(torch.from_numpy(norm.inputs(counts))).numpy()


def tared(counts: np.ndarray, norm: Normalisation, rest_counts: np.ndarray | None) -> np.ndarray:
    """Counts (B, 6) as the daemon tares them: this patch's rest reading moved onto the training data's."""
    return tared_counts(counts, rest_counts, norm.rest if norm.rest is not None else norm.offset)


def adapt_and_save(
    base_dir: Path, data: Dataset, out: Path, cfg: AdaptConfig, rest_counts: np.ndarray | None = None
) -> dict:
    """Loads the base, adapts it on the new data, writes out/ (weights, ONNX, card); returns the report.

    rest_counts (6,), the patch's reading when flat (commissioning's rest capture), tares every input as
    the daemon does; it goes into the card as `tare_counts`, which the daemon applies to this model.
    """
    t0 = time.perf_counter()
    base = bundle.load(base_dir)
    adapt_idx, test_idx = choose_samples(data, cfg)
    train, test = data.subset(adapt_idx), data.subset(test_idx)
    test_counts = tared(test.strain_counts, base.norm, rest_counts)
    before = metrics_of(predict(base.model, base.norm, test_counts), test.points_mm) if len(test) else None
    untared = None
    if rest_counts is not None and len(test):
        untared = metrics_of(predict(base.model, base.norm, test.strain_counts), test.points_mm)
    x = torch.from_numpy(base.norm.inputs(tared(train.strain_counts, base.norm, rest_counts)))
    y = torch.from_numpy(train.points_mm)
    t1 = time.perf_counter()
    model = finetune(base.model, x, y, cfg)
    finetune_s = time.perf_counter() - t1
    after = metrics_of(predict(model, base.norm, test_counts), test.points_mm) if len(test) else None
    report = {
        "samples": len(train),
        "held_out": len(test),
        "before": before,
        "before_untared": untared,
        "after": after,
        "finetune_s": finetune_s,
        "config": asdict(cfg),
        "array_id": data.array_id,
        "tared": rest_counts is not None,
    }
    card = bundle.make_card(
        model,
        base.norm,
        kind="adapted",
        data_hash=data.content_hash(),
        base_hash=base.card.get("onnx_sha256"),
        metrics={"adaptation": report},
        extra={
            "array_id": data.array_id,
            "base_model_id": base.card.get("model_id"),
            "tare_counts": None if rest_counts is None else np.asarray(rest_counts, np.float64).round(1).tolist(),
        },
    )
    bundle.save(out, model, base.norm, card)
    report["total_s"] = time.perf_counter() - t0
    return report
