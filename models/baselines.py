"""The baselines a user would try first on a new patch's few samples (for the benchmark table).

- affine recalibration: per-channel gain and offset on the inputs, fitted through the frozen base model;
- linear recalibration: the same with a full 6 × 6 matrix (gains and cross-talk);
- ridge regression from scratch on quadratic features of the normalised strains;
- a small MLP from scratch.
Each takes normalised inputs x (B, 6) and points y (B, 20, 3) mm and returns a predictor.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from shapesense.models.adapters import quadratic_features
from shapesense.models.light_adam import LightAdam
from shapesense.models.network import ShapeNet, shape_loss
from shapesense.models.recalibration import ridge_loo
from torch import nn

Predictor = Callable[[np.ndarray], np.ndarray]  # normalised strains (B, 6) -> points (B, 20, 3)


def affine_recalibration(base: ShapeNet, x: np.ndarray, y: np.ndarray, steps: int = 300, lr: float = 0.02) -> Predictor:
    """Fits x' = gain · x + offset per channel so that the frozen base model matches y."""
    return _input_recalibration(base, x, y, steps, lr, full_matrix=False)


def linear_recalibration(base: ShapeNet, x: np.ndarray, y: np.ndarray, steps: int = 300, lr: float = 0.02) -> Predictor:
    """Fits x' = A · x + offset (A 6 × 6: gains and cross-talk) so that the frozen base model matches y."""
    return _input_recalibration(base, x, y, steps, lr, full_matrix=True)


def _input_recalibration(base: ShapeNet, x, y, steps: int, lr: float, full_matrix: bool) -> Predictor:
    """A map of the inputs in front of the frozen base: diagonal (per-channel gain) or a full matrix."""
    channels = x.shape[1]
    matrix = torch.eye(channels) if full_matrix else torch.ones(channels)
    matrix.requires_grad_(True)
    offset = torch.zeros(channels, requires_grad=True)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)

    def mapped(inputs: torch.Tensor) -> torch.Tensor:  # (B, 6) -> (B, 6)
        return (inputs @ matrix.T if full_matrix else inputs * matrix) + offset

    for p in base.parameters():
        p.requires_grad_(False)
    optimiser = LightAdam([matrix, offset], lr=lr)  # torch.optim.Adam's steps without its 3 s import
    for _ in range(steps):
        optimiser.zero_grad()
        loss = shape_loss(base(mapped(xt)), yt)
        loss.backward()
        optimiser.step()
    for p in base.parameters():
        p.requires_grad_(True)
    matrix.requires_grad_(False)
    offset.requires_grad_(False)

    def predict(xn: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return base(mapped(torch.from_numpy(xn))).numpy()

    return predict


def _quadratic(x: np.ndarray) -> np.ndarray:
    """[1, x, x_i x_j (i <= j)] features (B, 28), float64: the adaptation's own (models/adapters.py)."""
    return quadratic_features(torch.from_numpy(np.asarray(x, np.float64))).numpy()


def ridge(x: np.ndarray, y: np.ndarray, alpha: float = 1e-2) -> Predictor:
    """Ridge regression on quadratic features at a fixed alpha: the adaptation's ridge solver
    (models/recalibration.py `ridge_loo`) with the one alpha a sceptic would pick, not the leave-one-out choice."""
    weights, _ = ridge_loo(_quadratic(x), y.reshape(len(y), -1), (alpha,))  # (28, 60)
    return lambda xn: (_quadratic(xn) @ weights).reshape(len(xn), -1, 3).astype(np.float32)


def small_mlp(x: np.ndarray, y: np.ndarray, steps: int = 600, lr: float = 3e-3, seed: int = 0) -> Predictor:
    """A 6-64-64-60 MLP trained from scratch, full batch."""
    torch.manual_seed(seed)
    mean = torch.from_numpy(y.mean(axis=0))
    scale = float(max((y - y.mean(axis=0)).std(), 1e-3))
    net = nn.Sequential(
        nn.Linear(x.shape[1], 64), nn.GELU(), nn.Linear(64, 64), nn.GELU(), nn.Linear(64, y.shape[1] * 3)
    )
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    optimiser = LightAdam(list(net.parameters()), lr=lr, weight_decay=1e-4)

    def forward(inputs: torch.Tensor) -> torch.Tensor:
        return net(inputs).view(len(inputs), -1, 3) * scale + mean

    for _ in range(steps):
        optimiser.zero_grad()
        loss = shape_loss(forward(xt), yt)
        loss.backward()
        optimiser.step()

    def predict(xn: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return forward(torch.from_numpy(xn)).numpy()

    return predict
