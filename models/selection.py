"""`auto` adaptation: K-fold cross-validation on the patch's own samples picks the method (or a blend of two).

Every candidate method is fitted on K − 1 folds and predicts the fold left out, so each sample gets one
out-of-fold prediction per method. The error of a method is the mean point distance of its out-of-fold
predictions (mean and spread over the folds); convex blends of two methods (weights 0.2–0.8) are
scored on the same out-of-fold predictions at no extra fitting cost. The single method with the lowest mean
wins unless the best blend beats it by more than one standard error of the paired per-sample difference
(`choose`); the winner is fitted once more on all the samples. Held-out verification (commissioning's
test split) never enters here.
"""

from __future__ import annotations

import itertools
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from shapesense.models.fits import fit_methods
from shapesense.models.fitted import Blend, Recalibrated
from shapesense.models.method_names import AUTO_CANDIDATES, FROM_SCRATCH
from shapesense.models.mlp_fit import fit_mlps
from shapesense.models.recalibration import damped_step, input_jacobian, normal_equations, recalibration_fit
from shapesense.models.time_blocks import block_folds
from threadpoolctl import threadpool_limits

BLEND_WEIGHTS = (0.2, 0.35, 0.5, 0.65, 0.8)
MIN_SAMPLES = 10


def _distance(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-sample mean point distance (B,) in mm."""
    return np.linalg.norm(pred - truth, axis=-1).mean(axis=1)


def fold_of(samples: int, folds: int, seed: int) -> np.ndarray:
    """Seeded fold index (0..folds-1) of every sample, folds as equal as possible."""
    order = np.random.default_rng(seed).permutation(samples)
    fold = np.empty(samples, np.int64)
    fold[order] = np.arange(samples) % folds
    return fold


def folds_for(samples: int, folds: int, groups: np.ndarray | None = None) -> int:
    """How many folds cross-validation uses: at most half the samples, and at most the number of groups."""
    folds = min(folds, samples // 2)
    return folds if groups is None else min(folds, len(np.unique(groups)))


def cross_validate(
    base,
    x: np.ndarray,
    y: np.ndarray,
    candidates: tuple[str, ...] = AUTO_CANDIDATES,
    folds: int = 5,
    seed: int = 0,
    settings=None,
    groups: np.ndarray | None = None,
) -> tuple[dict, dict]:
    """Out-of-fold errors of every candidate and two-method blend ({name: {mean_mm, std_mm}}), and the
    all-sample fits cross-validation computed on the way (reused by the final fit).

    base: models/base_runtime.BaseRuntime. Two shortcuts keep it within a few seconds: the MLPs of all folds
    (and of all the samples) train side by side as one batched network, and each fold's recalibration is
    one Gauss–Newton step from the all-sample fit on the fold's own samples (the fold's fit is a small move
    from it; the step uses only the fold's training samples, so no held-out sample informs its own
    prediction). groups (B,): samples of one group (a session's time block, models/time_blocks.py) go to
    one fold together. settings: the paper's fine-tuning, for the candidates that need torch.
    """
    if len(x) < MIN_SAMPLES:
        raise ValueError(f"auto needs at least {MIN_SAMPLES} samples to cross-validate, got {len(x)}")
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    folds = folds_for(len(x), folds, groups)
    fold = fold_of(len(x), folds, seed) if groups is None else block_folds(groups, folds, seed)
    shared: dict = {}
    fold_recal, fold_mlp, mlps = [None] * folds, [None] * folds, None
    with ThreadPoolExecutor(1) as beside:  # numpy's MLP steps and onnxruntime's forwards on both cores at once
        if "mlp" in candidates:
            masks = np.stack([fold != k for k in range(folds)] + [np.ones(len(x), bool)])
            stacked = np.repeat(x[None], folds + 1, 0), np.repeat(y[None], folds + 1, 0)
            mlps = beside.submit(fit_mlps, *stacked, masks, seed=seed)
        if any(name.startswith("recal") for name in candidates):
            shared["recal"] = fold_recal_fits(base, x, y, fold, folds, seed, fold_recal)
        if mlps is not None:
            *fold_mlp, shared["mlp"] = mlps.result()
    oof = {name: np.zeros_like(y) for name in candidates}
    paper = "paper" in candidates
    plain = tuple(n for n in candidates if n != "paper")
    for k in range(folds):
        train, held = fold != k, fold == k
        fitted = fit_methods(plain, base, x[train], y[train], settings, seed, recal=fold_recal[k], mlp=fold_mlp[k])
        for name, form in fitted.items():
            oof[name][held] = form.predict(x[held])
    if paper:
        oof["paper"] = _paper_out_of_fold(base, x, y, fold, folds, settings)
    errors = {name: _distance(oof[name], y) for name in candidates}  # (B,) per-sample out-of-fold errors
    for (a, b), w in itertools.product(itertools.combinations(candidates, 2), BLEND_WEIGHTS):
        errors[blend_name(a, b, w)] = _distance(w * oof[a] + (1 - w) * oof[b], y)
    shared["errors"] = errors
    return {name: _score(e, fold, folds) for name, e in errors.items()}, shared


def choose(candidates: tuple[str, ...], errors: dict[str, np.ndarray]) -> tuple[str, str]:
    """(winner, reason): the single method with the lowest cross-validated error, replaced by the best blend
    only where the blend's paired per-sample improvement over it exceeds one standard error (blends are many
    options: at a few dozen samples the lowest of them is often lower by chance)."""
    single = min(candidates, key=lambda n: errors[n].mean())
    best, reason = single, f"lowest cross-validated error of the single methods, {errors[single].mean():.3f} mm"
    for name in sorted((n for n in errors if parse_blend(n)), key=lambda n: errors[n].mean()):
        gain = errors[single] - errors[name]  # (B,) paired: the same out-of-fold samples
        standard_error = gain.std(ddof=1) / np.sqrt(len(gain))
        if gain.mean() > standard_error:
            best = name
            reason = (
                f"cross-validated error {errors[name].mean():.3f} mm, {gain.mean():.3f} ± {standard_error:.3f} mm"
                f" below the best single method ({single}, {errors[single].mean():.3f} mm)"
            )
        break  # only the lowest blend is considered
    return best, reason


def fold_recal_fits(
    base, x: np.ndarray, y: np.ndarray, fold: np.ndarray, folds: int, seed: int, out: list
) -> Recalibrated:
    """The all-sample recalibration (returned) and, in `out`, each fold's: one Levenberg–Marquardt step from it.

    The step's gradient and Gauss–Newton matrix come from every training sample of the fold: the residuals
    at the all-sample fit and the base's input Jacobian from the fit's last full-sample iteration (one
    small step back; computed afresh when the fit ran on a subset). A step that does not lower
    the fold's training cost is retried with more damping (and dropped after four tries).
    """
    fit = recalibration_fit(base, x, y, seed=seed)
    recal = Recalibrated(base, fit.matrix, fit.offset)
    a, b = recal.matrix, recal.offset
    if fit.jacobian is not None and len(fit.kept) == len(x):  # the fit's last full Jacobian, one small step back
        outputs, jac = fit.outputs, fit.jacobian  # (B, 60), (B, 60, 6)
    else:
        outputs, jac = input_jacobian(base, recal.recalibrate(x))
    residual = outputs - y.reshape(len(y), -1)
    for k in range(folds):
        train = fold != k
        hessian, gradient = normal_equations(jac[train], residual[train], x[train])
        out[k] = recal
        start_cost = float((residual[train] ** 2).mean())
        for damping in (1e-3, 1e-2, 1e-1, 1.0):
            step = Recalibrated(base, *damped_step(a, b, hessian, gradient, damping))
            if float(((step.predict(x[train]) - y[train]) ** 2).mean()) < start_cost:
                out[k] = step
                break
    return recal


def _paper_out_of_fold(base, x: np.ndarray, y: np.ndarray, fold: np.ndarray, folds: int, settings) -> np.ndarray:
    """The paper's decoder fine-tuning's out-of-fold predictions (B, 20, 3), with torch: the base's frozen
    features do not depend on the fold, so they are computed once."""
    import torch
    from shapesense.models.adapt_methods import FinetuneSettings, fit_torch_method, frozen_features

    settings = settings or FinetuneSettings()
    features = frozen_features(base.torch_bundle.model, torch.from_numpy(x), settings)
    predicted = np.zeros_like(y)
    for k in range(folds):
        train, held = fold != k, fold == k
        form = fit_torch_method("paper", base, x[train], y[train], settings, None, features[torch.from_numpy(train)])
        predicted[held] = form.predict(x[held])
    return predicted


def _score(per_sample: np.ndarray, fold: np.ndarray, folds: int) -> dict:
    """Mean over samples and spread over folds of a per-sample error."""
    per_fold = [float(per_sample[fold == k].mean()) for k in range(folds)]
    return {"mean_mm": round(float(per_sample.mean()), 5), "std_mm": round(float(np.std(per_fold)), 5)}


def blend_name(a: str, b: str, weight: float) -> str:
    """'0.75·recal+residual | 0.25·mlp'."""
    return f"{weight:g}·{a} | {1 - weight:g}·{b}"


def parse_blend(name: str) -> tuple[str, str, float] | None:
    """Inverse of blend_name, None for a single method."""
    if " | " not in name:
        return None
    first, second = name.split(" | ")
    weight, a = first.split("·", 1)
    return a, second.split("·", 1)[1], float(weight)


def select_and_fit(
    base,
    x: np.ndarray,
    y: np.ndarray,
    candidates: tuple[str, ...] = AUTO_CANDIDATES,
    folds: int = 5,
    seed: int = 0,
    settings=None,
    groups: np.ndarray | None = None,
) -> tuple[object, dict]:
    """Cross-validates (folding by groups when given), then fits the winner on all samples: (fitted form,
    models/fitted.py, and the selection record for the card)."""
    t0 = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):  # numpy's products here are small: one thread each is
        return _select_and_fit(base, x, y, candidates, folds, seed, settings, groups, t0)  # faster, beside ORT


def _select_and_fit(base, x, y, candidates, folds, seed, settings, groups, t0: float) -> tuple[object, dict]:
    scores, shared = cross_validate(base, x, y, candidates, folds, seed, settings, groups)
    folds = folds_for(len(x), folds, groups)
    cv_s = time.perf_counter() - t0
    ranked = sorted(scores, key=lambda n: scores[n]["mean_mm"])
    errors = shared.pop("errors")  # {name: (B,) out-of-fold errors}
    winner, reason = choose(candidates, errors)
    blend = parse_blend(winner)
    needed = [blend[0], blend[1]] if blend else [winner]
    t1 = time.perf_counter()
    fitted = fit_methods(needed, base, x, y, settings, seed, recal=shared.get("recal"), mlp=shared.get("mlp"))
    module = Blend(fitted[blend[0]], fitted[blend[1]], blend[2]) if blend else fitted[winner]
    fit_s = time.perf_counter() - t1
    best_single = min(candidates, key=lambda n: scores[n]["mean_mm"])
    scratch = min((n for n in candidates if n in FROM_SCRATCH), key=lambda n: scores[n]["mean_mm"], default=None)
    why = f"{folds}-fold{' by time blocks' if groups is not None else ''}: {reason}"
    if scratch:
        why += f"; best from scratch {scratch} {scores[scratch]['mean_mm']:.3f} mm"
    record = {
        "method": "auto",
        "winner": winner,
        "why": why,
        "folds": folds,
        "candidates": {n: scores[n] for n in candidates},
        "blends_top": {n: scores[n] for n in [r for r in ranked if parse_blend(r)][:5]},
        "best_single": best_single,
        # the winner's error on each sample when it was not fitted on (mm, the samples' order): commissioning
        # weighs them by level (calibration/range_figure.py)
        "winner_out_of_fold_mm": np.round(errors[winner], 4).tolist(),
        "cross_validation_s": round(cv_s, 3),
        "winner_fit_s": round(fit_s, 3),
    }
    return module, record
