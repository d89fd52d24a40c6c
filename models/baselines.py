"""The baselines a user would try first on a new patch's few samples (for the benchmark table).

- affine recalibration: per-channel gain and offset on the inputs, fitted through the frozen base model;
- linear recalibration: the same with a full 6 × 6 matrix (gains and cross-talk);
- ridge regression from scratch on quadratic features of the normalised strains;
- a small MLP from scratch.
Each is a named configuration of the adaptation's own fits (models/recalibration.py, models/fits.py),
so a baseline and the method it is compared with never differ in their code.
Each takes normalised inputs x (B, 6) and points y (B, 20, 3) mm and returns a predictor.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from shapesense.models.fitted import Recalibrated, quadratic_features
from shapesense.models.mlp_fit import fit_mlp
from shapesense.models.recalibration import fit_recalibration, ridge_loo

Predictor = Callable[[np.ndarray], np.ndarray]  # normalised strains (B, 6) -> points (B, 20, 3)


def affine_recalibration(base, x: np.ndarray, y: np.ndarray) -> Predictor:
    """Fits x' = gain · x + offset per channel so that the frozen base model (models/base_runtime.py) matches
    y: the product's recalibration fit (models/recalibration.py, Levenberg–Marquardt) with its matrix kept
    diagonal."""
    return Recalibrated(base, *fit_recalibration(base, x, y, diagonal=True)).predict


def linear_recalibration(base, x: np.ndarray, y: np.ndarray) -> Predictor:
    """Fits x' = A · x + offset (A 6 × 6: gains and cross-talk) so that the frozen base model matches y: the
    product's `recal` method alone."""
    return Recalibrated(base, *fit_recalibration(base, x, y)).predict


def ridge(x: np.ndarray, y: np.ndarray, alpha: float = 1e-2) -> Predictor:
    """Ridge regression on quadratic features at a fixed alpha: the adaptation's ridge solver
    (models/recalibration.py `ridge_loo`) with the one alpha a sceptic would pick, not the leave-one-out choice."""
    weights, _ = ridge_loo(quadratic_features(np.asarray(x, np.float64)), y.reshape(len(y), -1), (alpha,))  # (28, 60)
    return lambda xn: (
        (quadratic_features(np.asarray(xn, np.float64)) @ weights).reshape(len(xn), -1, 3).astype(np.float32)
    )


def small_mlp(x: np.ndarray, y: np.ndarray, steps: int = 600, lr: float = 3e-3, seed: int = 0) -> Predictor:
    """A 6-64-64-60 MLP trained from scratch, full batch: the `mlp` method's fit (models/mlp_fit.py), trained
    four times as long at a third of its learning rate, as a sceptic who gives it time would."""
    return fit_mlp(x, y, steps, lr, seed).predict
