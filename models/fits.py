"""The adaptation methods that need no torch, fitted in numpy through the base in onnxruntime.

| method | what is fitted |
|---|---|
| `recal` | a 6 × 6 + offset input recalibration in front of the frozen base (Levenberg–Marquardt) |
| `recal+residual` | the recalibration, then a ridge fit of the remaining error on the base's latent and |
|   | the recalibrated inputs' quadratic terms (alpha by leave-one-out) |
| `ridge` | from scratch: ridge regression on quadratic features (alpha by leave-one-out) |
| `mlp` | from scratch: a 6-64-64-60 MLP, 150 full-batch Adam steps at lr 0.01, MSE (models/mlp_fit.py) |

The methods that fine-tune the network (`paper`, `recal+decoder`) are models/adapt_methods.py's (torch);
`fit_methods` hands them there. All take normalised inputs x (B, 6) float32 and points y (B, 20, 3) mm.
"""

from __future__ import annotations

import numpy as np
from shapesense.models.fitted import MLP, Recalibrated, Ridge, quadratic_features, residual_inputs
from shapesense.models.method_names import METHODS, TORCH_METHODS
from shapesense.models.mlp_fit import fit_mlp
from shapesense.models.recalibration import fit_recalibration, ridge_loo

RIDGE_ALPHAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
RESIDUAL_ALPHAS = (3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


def fit_recal(base, x: np.ndarray, y: np.ndarray, seed: int = 0) -> Recalibrated:
    """The frozen base behind a fitted 6 × 6 + offset recalibration."""
    return Recalibrated(base, *fit_recalibration(base, x, y, seed=seed))


def with_residual(recal: Recalibrated, x: np.ndarray, y: np.ndarray) -> Recalibrated:
    """The recalibrated base plus a ridge fit of what it still gets wrong."""
    xr = recal.recalibrate(x)
    points, latent = recal.base.points_and_latent(xr)  # once for the features and the base's prediction
    features = residual_inputs(xr, latent).astype(np.float64)  # (B, F)
    remaining = y.reshape(len(y), -1) - points.reshape(len(y), -1)  # (B, 60)
    scale = features.std(axis=0)
    scale[0] = 1.0
    scale = np.where(scale < 1e-6, 1.0, scale)  # features standardised for the penalty, folded back below
    weights, _ = ridge_loo(features / scale, remaining, RESIDUAL_ALPHAS)
    return Recalibrated(recal.base, recal.matrix, recal.offset, (weights / scale[:, None]).astype(np.float32))


def fit_ridge(x: np.ndarray, y: np.ndarray) -> Ridge:
    """Quadratic ridge from scratch (alpha by leave-one-out)."""
    features = quadratic_features(np.asarray(x, np.float64))
    weights, _ = ridge_loo(features, y.reshape(len(y), -1), RIDGE_ALPHAS)
    return Ridge(weights)


def fit_methods(
    names: list[str] | tuple[str, ...],
    base,
    x: np.ndarray,
    y: np.ndarray,
    settings=None,
    seed: int = 0,
    recal: Recalibrated | None = None,
    mlp: MLP | None = None,
) -> dict[str, object]:
    """Fits each named method on x (B, 6), y (B, 20, 3) through `base` (models/base_runtime.BaseRuntime);
    the recalibration is fitted once and shared. recal and mlp, when given, are used as already fitted for
    these samples (cross-validation fits them for all folds at once). settings: the paper's fine-tuning
    (models/adapt_methods.FinetuneSettings), for the methods that need torch."""
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown adaptation method {unknown[0]!r}: choose from {', '.join(METHODS)} or auto")
    if any(n.startswith("recal") for n in names) and recal is None:
        recal = fit_recal(base, x, y, seed)
    fitted: dict[str, object] = {}
    for name in names:
        if name == "recal":
            fitted[name] = recal
        elif name == "recal+residual":
            fitted[name] = with_residual(recal, x, y)
        elif name == "ridge":
            fitted[name] = fit_ridge(x, y)
        elif name == "mlp":
            fitted[name] = mlp if mlp is not None else fit_mlp(x, y, seed=seed)
        elif name in TORCH_METHODS:
            from shapesense.models.adapt_methods import fit_torch_method

            fitted[name] = fit_torch_method(name, base, x, y, settings, recal)
        else:  # a name added to METHODS without its fit here
            raise ValueError(f"adaptation method {name!r} has no fit in models/fits.py fit_methods")
    return fitted
