"""Few-shot adaptation of the base model to a new patch: `shapesense adapt`, and commissioning's adapt step.

A method (models/adapt_methods.py) is fitted on the new patch's samples: the paper's decoder fine-tuning
(`paper`, the reproduction), an input recalibration in front of the frozen base and its combinations, or a
from-scratch fit. `auto` (the default) picks among them by K-fold cross-validation on the same samples
(models/selection.py) and records every candidate's error in the card. Whatever wins is written as one
ONNX graph with the base's card contract (input `strain` normalised with the base's normalisation, output
`points` in mm), so the daemon runs it unchanged. Given the patch's rest reading (a tare), inputs are
tared first, as the daemon tares them, so that bridge offsets never reach the model.

No torch here: the base runs in onnxruntime (models/base_runtime.py), the fits are numpy
(models/fits.py), the graph is composed (models/onnx_compose.py); torch is imported only by the methods
that fine-tune the network (`paper`, `recal+decoder`, models/adapt_methods.py).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from shapesense.host.imputation import InputImputer, input_statistics
from shapesense.host.inference import tared_counts
from shapesense.models import baselines, model_files
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.dataset import Dataset
from shapesense.models.evaluate import metrics_of
from shapesense.models.fits import fit_methods
from shapesense.models.method_names import AUTO_CANDIDATES, METHODS
from shapesense.models.normalise import Normalisation, split
from shapesense.models.selection import select_and_fit
from shapesense.models.time_blocks import block_errors, block_length, block_split, blocks_of


@dataclass
class AdaptConfig:
    """Adaptation settings: the method (default `auto`), the samples, and the paper's fine-tuning settings
    (20 steps, lr 0.003, unfreeze 0.3; used by `paper` and `recal+decoder`)."""

    method: str = "auto"  # auto, or one of adapt_methods.METHODS
    folds: int = 5  # cross-validation folds of auto
    candidates: tuple[str, ...] | None = None  # what auto chooses among; None: adapt_methods.AUTO_CANDIDATES
    steps: int = 20
    lr: float = 0.003
    unfreeze_ratio: float = 0.3
    data_ratio: float = 0.1  # fraction of the new data's training split used
    samples: int | None = None  # or an exact number of samples
    seed: int = 0
    use_all: bool = False  # adapt on every given sample (no held-out split), e.g. commissioning data
    block_s: float | None = None  # a session's samples: held out and cross-validated by time blocks (time_blocks.py)


def choose_samples(data: Dataset, cfg: AdaptConfig) -> tuple[np.ndarray, np.ndarray]:
    """(adaptation indices, held-out test indices) of a new patch's dataset (8:1:1 split, seeded; whole time
    blocks with cfg.block_s)."""
    if cfg.use_all:
        return np.arange(len(data)), np.arange(0)
    if cfg.block_s:
        train_idx, test_idx = block_split(data.timestamps_s, cfg.seed, cfg.block_s)
    else:
        train_idx, _, test_idx = split(len(data), cfg.seed)
    count = cfg.samples if cfg.samples is not None else int(round(cfg.data_ratio * len(train_idx)))
    if not 1 <= count <= len(train_idx):
        raise ValueError(f"cannot adapt on {count} samples: the training split has {len(train_idx)}")
    return train_idx[:count], test_idx


def settings_of(cfg: AdaptConfig):
    """The paper's fine-tuning settings of a config (models/adapt_methods.FinetuneSettings: needs torch);
    ValueError saying which install has torch where this one has none."""
    try:
        from shapesense.models.adapt_methods import FinetuneSettings
    except ImportError as exc:
        from shapesense.models.method_names import TORCH_METHODS

        raise ValueError(
            f"{' and '.join(TORCH_METHODS)} fine-tune the network and need torch, which this install lacks"
            f" ({exc}): install the training extra, pip install 'shapesense[train]', or choose another method"
        ) from exc
    return FinetuneSettings(cfg.steps, cfg.lr, cfg.unfreeze_ratio)


def finetune(model, x, y, cfg: AdaptConfig):
    """The paper's method on a torch ShapeNet: fine-tunes its decoder tail in place on x (B, 6) normalised,
    y (B, 20, 3) mm (torch tensors)."""
    from shapesense.models.adapt_methods import finetune_decoder

    return finetune_decoder(model, x, y, settings_of(cfg))


def needs_torch(cfg: AdaptConfig) -> bool:
    """Whether cfg's method (or one of auto's candidates) fine-tunes the network with torch."""
    from shapesense.models.method_names import TORCH_METHODS

    names = (cfg.candidates or AUTO_CANDIDATES) if cfg.method == "auto" else (cfg.method,)
    return any(n in TORCH_METHODS for n in names)


def fit(
    base: BaseRuntime, x: np.ndarray, y: np.ndarray, cfg: AdaptConfig, groups: np.ndarray | None = None
) -> tuple[object, dict]:
    """The adapted model (a models/fitted.py form) for normalised x (B, 6), y (B, 20, 3) mm by cfg.method,
    and how it was chosen; groups (B,): auto's cross-validation folds whole groups (a session's time blocks)."""
    settings = settings_of(cfg) if needs_torch(cfg) else None
    if cfg.method == "auto":
        candidates = cfg.candidates or AUTO_CANDIDATES
        unknown = [n for n in candidates if n not in METHODS]
        if unknown or len(candidates) < 2:
            raise ValueError(f"auto needs two or more candidates from {', '.join(METHODS)}, got {','.join(candidates)}")
        return select_and_fit(base, x, y, tuple(candidates), cfg.folds, cfg.seed, settings, groups)
    form = fit_methods([cfg.method], base, x, y, settings, cfg.seed)[cfg.method]
    return form, {"method": cfg.method, "winner": cfg.method, "why": "chosen with --method"}


def from_scratch_held_out(
    x: np.ndarray, y: np.ndarray, xt: np.ndarray, yt: np.ndarray, paired: tuple | None = None
) -> dict:
    """Held-out metrics of the from-scratch fits a sceptic tries first (quadratic ridge, small MLP), same samples,
    with each sample's error (`per_sample_mm`).

    paired: (the installed model's per-sample held-out errors (T,), the samples' times (T,), the block length):
    each fit's `paired_standard_error_mm` is then the standard error, over the held-out blocks, of the
    installed model's error minus the fit's (the uncertainty of "better than a from-scratch fit")."""
    out = {}
    for name, fit in (("ridge", baselines.ridge), ("mlp", baselines.small_mlp)):
        predicted = fit(x, y)(xt)  # (T, 20, 3) mm
        out[name] = metrics_of(predicted, yt)
        per_sample = np.linalg.norm(predicted - yt, axis=-1).mean(axis=1)  # (T,)
        out[name]["per_sample_mm"] = np.round(per_sample, 4).tolist()  # the verdict weighs them over the range
        if paired is not None:
            installed, times, length = paired
            difference = installed - per_sample  # (T,)
            out[name]["paired_standard_error_mm"] = block_errors(difference, times, length)["standard_error_mm"]
    return out


def predict(model, norm: Normalisation, counts: np.ndarray, fill=None) -> np.ndarray:
    """Points (B, 20, 3) mm from counts (B, 6) of a fitted form or the base runtime (anything with
    `predict`, or callable); fill: a function of the inputs (B, 6), e.g. gauge_filler's."""
    inputs = norm.inputs(counts)
    inputs = fill(inputs) if fill else inputs
    return model.predict(inputs) if hasattr(model, "predict") else model(inputs)


def gauge_filler(base_card: dict, excluded: tuple[int, ...]):
    """A function filling the excluded gauges' inputs (B, 6) from the others with the base card's statistics,
    as the daemon fills them (host/imputation.py); None when no gauge is excluded."""
    if not excluded:
        return None
    imputer = InputImputer.from_card(base_card)
    if imputer is None:
        raise ValueError("the base model's card has no input_statistics: it cannot leave a gauge out")
    used = tuple(c not in excluded for c in range(6))
    return lambda inputs: imputer.fill(inputs, used)


def tared(counts: np.ndarray, norm: Normalisation, rest_counts: np.ndarray | None) -> np.ndarray:
    """Counts (B, 6) as the daemon tares them: this patch's rest reading moved onto the training data's."""
    return tared_counts(counts, rest_counts, norm.rest if norm.rest is not None else norm.offset)


def adapt_and_save(
    base_dir: Path,
    data: Dataset,
    out: Path,
    cfg: AdaptConfig,
    rest_counts: np.ndarray | None = None,
    noise_counts: np.ndarray | None = None,
    excluded_gauges: tuple[int, ...] = (),
) -> dict:
    """Loads the base, adapts it on the new data, writes out/ (ONNX and card); returns the report.

    rest_counts (6,), the patch's reading when flat (commissioning's rest capture), tares every input as
    the daemon does; it goes into the card as `tare_counts`, which the daemon applies to this model.
    With a held-out split, the report also has the from-scratch fits' held-out error (`from_scratch`),
    which commissioning's verdict compares the installed model with. noise_counts (6,), each gauge's noise
    in commissioning's strain stream, goes into the card as `noise_counts` (the daemon's gauge health).
    excluded_gauges: channels left out (a failing gauge the technician excluded): their inputs are filled
    from the others (gauge_filler) in fitting and evaluation, and the card's `excluded_gauges` tells the
    daemon to fill them too.
    """
    t0 = time.perf_counter()
    base = BaseRuntime(base_dir)
    adapt_idx, test_idx = choose_samples(data, cfg)
    train, test = data.subset(adapt_idx), data.subset(test_idx)
    excluded_gauges = tuple(sorted(set(excluded_gauges)))
    fill = gauge_filler(base.card, excluded_gauges)
    test_counts = tared(test.strain_counts, base.norm, rest_counts)
    before = metrics_of(predict(base, base.norm, test_counts, fill), test.points_mm) if len(test) else None
    untared = None
    if rest_counts is not None and len(test):
        untared = metrics_of(predict(base, base.norm, test.strain_counts, fill), test.points_mm)
    x = base.norm.inputs(tared(train.strain_counts, base.norm, rest_counts))
    x = fill(x) if fill else x
    y = train.points_mm
    t1 = time.perf_counter()
    length = block_length(data.timestamps_s, cfg.block_s) if cfg.block_s else None
    groups = blocks_of(train.timestamps_s, length) if length else None
    model, selection = fit(base, x, y, cfg, groups)
    finetune_s = time.perf_counter() - t1
    after, paired = None, None
    if len(test):
        predicted = predict(model, base.norm, test_counts, fill)  # (T, 20, 3) mm
        after = metrics_of(predicted, test.points_mm)
        if length:  # each held-out block one measurement: the figure's uncertainty
            per_sample = np.linalg.norm(predicted - test.points_mm, axis=-1).mean(axis=1)  # (T,)
            after["by_block"] = block_errors(per_sample, test.timestamps_s, length)
            paired = (per_sample, test.timestamps_s, length)
    scratch = None
    if len(test):
        xt = base.norm.inputs(test_counts)
        scratch = from_scratch_held_out(x, y, fill(xt) if fill else xt, test.points_mm, paired)
    report = {
        "samples": len(train),
        "held_out": len(test),
        "method": cfg.method,
        "installed": selection["winner"],
        "selection": selection,
        "before": before,
        "before_untared": untared,
        "after": after,
        "from_scratch": scratch,
        "finetune_s": finetune_s,
        "config": asdict(cfg),
        "array_id": data.array_id,
        "tared": rest_counts is not None,
        "excluded_gauges": list(excluded_gauges),
    }
    used = np.r_[train.strain_counts, test.strain_counts]  # (N, 6): every sample adapted on or held out
    card = model_files.adapted_card(
        base,
        data_hash=data.content_hash(),
        report=report,
        array_id=data.array_id,
        inputs=base.norm.inputs(tared(used, base.norm, rest_counts)),  # every sample: the daemon's `in_range`
        tare_counts=rest_counts,
        noise_counts=noise_counts,
        excluded_gauges=excluded_gauges,
        statistics=input_statistics(x, "adaptation samples"),  # degraded inference (host/imputation.py)
    )
    model_files.save_adapted(out, model, card)
    report["total_s"] = time.perf_counter() - t0
    return report
