"""The torch form of a recalibrated network: maps normalised strains (B, 6) to points (B, 20, 3) mm.

`NetworkAdapter`: the base network (its decoder possibly fine-tuned, the methods `paper` and
`recal+decoder`) behind an optional 6 × 6 + offset input recalibration, plus an optional residual
correction: a linear map from [1, latent (128), quadratic terms of the recalibrated input (21)] to the 60
coordinates (the same function as models/fitted.py `Recalibrated`, which the methods without torch fit).
The network runs the base's inference form (`export.InferenceForm`), so what is trained is what is exported.
"""

from __future__ import annotations

import numpy as np
import torch
from shapesense.models.export import InferenceForm
from shapesense.models.network import ShapeNet
from torch import nn

POINTS = 20


def quadratic_terms(x: torch.Tensor) -> torch.Tensor:
    """[x_i x_j (i <= j)] of (B, S) -> (B, S(S+1)/2)."""
    i, j = np.triu_indices(x.shape[1])  # constants in the exported graph
    return x[:, torch.from_numpy(i)] * x[:, torch.from_numpy(j)]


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
