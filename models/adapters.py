"""The exportable forms of an adapted model: every one maps normalised strains (B, 6) to points (B, 20, 3) mm.

- `NetworkAdapter`: the base network (its decoder possibly fine-tuned) behind an optional 6 × 6 + offset input
  recalibration, plus an optional residual correction: a linear map from [1, latent (128), quadratic
  terms of the recalibrated input (27)] to the 60 coordinates;
- `QuadraticRidge`: ridge regression on [1, x, x_i x_j] fitted from scratch;
- `ScratchMLP`: a small MLP fitted from scratch;
- `Blend`: a convex combination of two of the above.

Each is described by a plain `spec` dict (kept in model.pt next to its state dict) so `build(spec, cfg)`
reconstructs it; the network parts run the base's inference form (`export.InferenceForm`), so what is
trained is what is exported.
"""

from __future__ import annotations

import numpy as np
import torch
from shapesense.models.export import InferenceForm
from shapesense.models.network import ModelConfig, ShapeNet
from torch import nn

POINTS = 20


def quadratic_terms(x: torch.Tensor) -> torch.Tensor:
    """[x_i x_j (i <= j)] of (B, S) -> (B, S(S+1)/2)."""
    i, j = np.triu_indices(x.shape[1])  # constants in the exported graph
    return x[:, torch.from_numpy(i)] * x[:, torch.from_numpy(j)]


def quadratic_features(x: torch.Tensor) -> torch.Tensor:
    """[1, x, x_i x_j (i <= j)]: (B, 6) -> (B, 28)."""
    return torch.cat([torch.ones_like(x[:, :1]), x, quadratic_terms(x)], dim=1)


class NetworkAdapter(nn.Module):
    """Base network with an input recalibration x' = A x + b and an optional residual linear correction."""

    def __init__(self, net: ShapeNet, residual_features: int = 0):
        super().__init__()
        sensors = net.cfg.sensors
        self.form = InferenceForm(net)
        self.recal_matrix = nn.Parameter(torch.eye(sensors))  # (6, 6), identity: no recalibration
        self.recal_offset = nn.Parameter(torch.zeros(sensors))  # (6,)
        self.residual_features = residual_features
        if residual_features:
            self.residual = nn.Parameter(torch.zeros(residual_features, POINTS * 3))  # (F, 60)

    @property
    def net(self) -> ShapeNet:
        """The base network inside (its decoder may have been fine-tuned)."""
        return self.form.model

    def recalibrate(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 6) -> (B, 6): the recalibrated input."""
        return x @ self.recal_matrix.T + self.recal_offset

    @staticmethod
    def residual_inputs(xr: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        """Features of the residual correction: [1, latent, x'_i x'_j] from the recalibrated input (B, 6) and
        its latent (B, D): (B, 1 + D + 21)."""
        return torch.cat([torch.ones_like(xr[:, :1]), latent, quadratic_terms(xr)], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 6) normalised strains -> (B, 20, 3) mm."""
        xr = self.recalibrate(x)
        latent = self.form.encode(xr)  # (B, D)
        points = self.form.decode(latent)  # (B, N, 3)
        if self.residual_features:
            points = points + (self.residual_inputs(xr, latent) @ self.residual).view(-1, POINTS, 3)
        return points


class QuadraticRidge(nn.Module):
    """Points from quadratic features of the strains by a fitted linear map: (B, 6) -> (B, 20, 3)."""

    def __init__(self, sensors: int = 6):
        super().__init__()
        features = 1 + sensors + sensors * (sensors + 1) // 2
        self.weights = nn.Parameter(torch.zeros(features, POINTS * 3))  # (28, 60)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 6) -> (B, 20, 3) mm."""
        return (quadratic_features(x) @ self.weights).view(-1, POINTS, 3)


class ScratchMLP(nn.Module):
    """A 6-H-H-60 GELU MLP around the mean shape: (B, 6) -> (B, 20, 3) mm."""

    def __init__(self, sensors: int = 6, hidden: int = 64):
        super().__init__()
        self.hidden = hidden
        self.layers = nn.Sequential(
            nn.Linear(sensors, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, POINTS * 3)
        )
        self.register_buffer("mean", torch.zeros(POINTS, 3))  # mm
        self.register_buffer("scale", torch.ones(()))  # mm per unit

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 6) -> (B, 20, 3) mm."""
        return self.layers(x).view(-1, POINTS, 3) * self.scale + self.mean


class Blend(nn.Module):
    """weight · first + (1 − weight) · second."""

    def __init__(self, first: nn.Module, second: nn.Module, weight: float):
        super().__init__()
        self.first, self.second, self.weight = first, second, float(weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 6) -> (B, 20, 3) mm."""
        return self.weight * self.first(x) + (1.0 - self.weight) * self.second(x)


def spec_of(module: nn.Module) -> dict:
    """The plain description `build` reconstructs the module's structure from."""
    if isinstance(module, NetworkAdapter):
        return {"kind": "network", "residual_features": module.residual_features}
    if isinstance(module, QuadraticRidge):
        return {"kind": "ridge"}
    if isinstance(module, ScratchMLP):
        return {"kind": "mlp", "hidden": module.hidden}
    if isinstance(module, Blend):
        return {"kind": "blend", "weight": module.weight, "parts": [spec_of(module.first), spec_of(module.second)]}
    raise TypeError(f"not an adapter: {type(module).__name__}")


def build(spec: dict, cfg: ModelConfig) -> nn.Module:
    """An untrained module of the structure `spec` describes (load its state dict next)."""
    kind = spec["kind"]
    if kind == "network":
        return NetworkAdapter(ShapeNet(cfg), int(spec.get("residual_features", 0)))
    if kind == "ridge":
        return QuadraticRidge(cfg.sensors)
    if kind == "mlp":
        return ScratchMLP(cfg.sensors, int(spec.get("hidden", 64)))
    if kind == "blend":
        first, second = (build(part, cfg) for part in spec["parts"])
        return Blend(first, second, float(spec["weight"]))
    raise ValueError(f"unknown adapter kind {kind!r}")
