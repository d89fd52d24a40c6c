"""The fitted forms of an adapted model, as plain arrays: each maps normalised strains (B, 6) to points (B, 20, 3) mm.

| form | parameters | prediction |
|---|---|---|
| `Recalibrated` | A (6, 6), b (6,), optional residual R (1 + D + 21, 60) | base(A x + b) [+ [1, latent, x'_i x'_j] R] |
| `Ridge` | W (28, 60) | [1, x, x_i x_j] W |
| `MLP` | three (W, c) layers, GELU between, mean (20, 3), scale | (layers(x)) · scale + mean |
| `Blend` | two forms, a weight w | w · first + (1 − w) · second |
| `TorchModule` | a torch module (the methods that fine-tune the network: `paper`, `recal+decoder`) | the module |

numpy only (the base runs in onnxruntime, models/base_runtime.py); models/onnx_compose.py writes each as one
ONNX graph around the base's, and models/adapters.py builds the same function as a torch module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

POINTS = 20


def quadratic_terms(x: np.ndarray) -> np.ndarray:
    """[x_i x_j (i <= j)] of (B, S) -> (B, S(S+1)/2)."""
    i, j = np.triu_indices(x.shape[1])
    return x[:, i] * x[:, j]


def quadratic_features(x: np.ndarray) -> np.ndarray:
    """[1, x, x_i x_j (i <= j)]: (B, 6) -> (B, 28)."""
    return np.concatenate([np.ones((len(x), 1), x.dtype), x, quadratic_terms(x)], axis=1)


def residual_inputs(xr: np.ndarray, latent: np.ndarray) -> np.ndarray:
    """The residual correction's features [1, latent, x'_i x'_j] of recalibrated inputs (B, 6) and their
    latent (B, D): (B, 1 + D + 21)."""
    return np.concatenate([np.ones((len(xr), 1), xr.dtype), latent, quadratic_terms(xr)], axis=1)


# erf(x) ≈ 1 − (a1 t + … + a5 t⁵) e^(−x²), t = 1 / (1 + p x), x ≥ 0: Abramowitz & Stegun, Handbook, 7.1.26
ERF_COEFFICIENTS = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429, 0.3275911)


def erf(z: np.ndarray) -> np.ndarray:
    """The error function (Abramowitz & Stegun 7.1.26: absolute error under 1.5e-7, float32's rounding)."""
    a1, a2, a3, a4, a5, p = ERF_COEFFICIENTS
    s = np.sign(z)
    t = 1.0 / (1.0 + p * np.abs(z))
    return s * (1.0 - ((((a5 * t + a4) * t + a3) * t + a2) * t + a1) * t * np.exp(-z * z))


def gelu(z: np.ndarray) -> np.ndarray:
    """GELU, exact form (torch's nn.GELU()): z Φ(z)."""
    return 0.5 * z * (1.0 + erf(z / math.sqrt(2.0)))


@dataclass
class Recalibrated:
    """The frozen base behind x' = A x + b, plus an optional linear correction on [1, latent, x'_i x'_j]."""

    base: object  # models/base_runtime.BaseRuntime: points and latent of (B, 6)
    matrix: np.ndarray  # (6, 6)
    offset: np.ndarray  # (6,)
    residual: np.ndarray | None = None  # (1 + D + 21, 60)

    def recalibrate(self, x: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 6) float32."""
        return (np.asarray(x, np.float32) @ self.matrix.T + self.offset).astype(np.float32)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 20, 3) mm."""
        xr = self.recalibrate(x)
        if self.residual is None:
            return self.base(xr)
        points, latent = self.base.points_and_latent(xr)
        return points + (residual_inputs(xr, latent) @ self.residual).reshape(-1, POINTS, 3).astype(np.float32)


@dataclass
class Ridge:
    """Points from quadratic features of the strains by a fitted linear map."""

    weights: np.ndarray  # (28, 60)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 20, 3) mm."""
        x = np.asarray(x, np.float64)
        return (quadratic_features(x) @ self.weights).reshape(-1, POINTS, 3).astype(np.float32)


@dataclass
class MLP:
    """A 6-H-H-60 GELU MLP around a mean shape; weights (in, out) and biases (out,) per layer."""

    weights: list[np.ndarray]  # (6, H), (H, H), (H, 60)
    biases: list[np.ndarray]  # (H,), (H,), (60,)
    mean: np.ndarray  # (20, 3) mm
    scale: float  # mm per unit

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 20, 3) mm."""
        h = np.asarray(x, np.float32)
        for layer, (w, c) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + c
            if layer < len(self.weights) - 1:
                h = gelu(h)
        return (h.reshape(-1, POINTS, 3) * self.scale + self.mean).astype(np.float32)


@dataclass
class Blend:
    """weight · first + (1 − weight) · second."""

    first: object
    second: object
    weight: float

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 20, 3) mm."""
        return self.weight * self.first.predict(x) + (1.0 - self.weight) * self.second.predict(x)


@dataclass
class TorchModule:
    """A module fitted with torch (models/adapt_methods.py); predicts with torch, exports by tracing."""

    module: object  # torch.nn.Module: (B, 6) -> (B, 20, 3)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B, 6) -> (B, 20, 3) mm."""
        import torch

        with torch.no_grad():
            return self.module(torch.from_numpy(np.asarray(x, np.float32))).numpy()
