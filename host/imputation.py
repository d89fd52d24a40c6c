"""Degraded inference: a failing gauge's input replaced by its expectation given the others.

The six strains of a bent plate are strongly correlated (the shapes it takes have few degrees of freedom), so
a missing channel is well predicted from the other five by the Gaussian conditional mean
    x_m = μ_m + Σ_mo Σ_oo⁻¹ (x_o − μ_o)
with μ, Σ the mean and covariance of the model's normalised inputs over its training (or commissioning)
samples, carried in the model card as `input_statistics`. The model itself stays the paper's six-input
network; with every gauge used the inputs pass unchanged, so nothing is lost when all six are healthy.
Measured accuracy with one and two gauges left out: `shapesense bench --only degraded_inference`.
numpy only: the daemon runs this.
"""

from __future__ import annotations

import numpy as np
from shapesense.host import model_card as mc
from shapesense.host.errors import ShapeSenseError

CHANNELS = 6


class ImputationError(ShapeSenseError, ValueError):
    """Input statistics in a card that cannot be used, with the reason."""


def input_statistics(inputs: np.ndarray, source: str) -> dict:
    """The card's `input_statistics` of normalised model inputs (N, 6): mean, covariance, sample count."""
    inputs = np.asarray(inputs, np.float64)
    if inputs.ndim != 2 or inputs.shape[1] != CHANNELS or len(inputs) < 2 * CHANNELS:
        raise ImputationError(f"need at least {2 * CHANNELS} samples of {CHANNELS} inputs, got {inputs.shape}")
    covariance = np.cov(inputs.T)
    # a millionth of the mean variance on the diagonal keeps it invertible when a channel is itself filled
    # from the others (a gauge left out at commissioning)
    covariance += 1e-6 * np.trace(covariance) / CHANNELS * np.eye(CHANNELS)
    return {
        "mean": inputs.mean(0).round(7).tolist(),
        "covariance": covariance.round(9).tolist(),
        "samples": len(inputs),
        "source": source,
    }


class InputImputer:
    """Fills the inputs of unused channels from the used ones (the Gaussian conditional mean)."""

    def __init__(self, mean: np.ndarray, covariance: np.ndarray):
        self.mean = np.asarray(mean, np.float64)  # (6,)
        self.covariance = np.asarray(covariance, np.float64)  # (6, 6)
        if self.mean.shape != (CHANNELS,) or self.covariance.shape != (CHANNELS, CHANNELS):
            raise ImputationError("input_statistics needs a mean of 6 and a 6 × 6 covariance")
        if not (np.isfinite(self.mean).all() and np.isfinite(self.covariance).all()):
            raise ImputationError("input_statistics is not finite")
        if np.linalg.eigvalsh((self.covariance + self.covariance.T) / 2).min() <= 0:
            raise ImputationError("input_statistics' covariance is not positive definite")
        self._maps: dict[tuple[bool, ...], tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def from_card(cls, card: dict) -> InputImputer | None:
        """The card's imputer, or None when the card has no input statistics (an older model)."""
        stats = card.get(mc.INPUT_STATISTICS)
        if stats is None:
            return None
        try:
            return cls(stats["mean"], stats["covariance"])
        except (KeyError, TypeError) as exc:
            raise ImputationError(f"input_statistics is malformed ({exc})") from exc

    def affine_map(self, used: tuple[bool, ...]) -> tuple[np.ndarray, np.ndarray]:
        """(A (6, 6), b (6,)) with filled = inputs @ A.T + b for this set of used channels (cached)."""
        used = tuple(bool(u) for u in used)
        if used not in self._maps:
            o = np.flatnonzero(used)
            m = np.flatnonzero(~np.asarray(used))
            a = np.eye(CHANNELS)
            b = np.zeros(CHANNELS)
            a[m, m] = 0.0
            if len(o):
                coef = np.linalg.solve(self.covariance[np.ix_(o, o)], self.covariance[np.ix_(o, m)])  # (|o|, |m|)
                a[np.ix_(m, o)] = coef.T
                b[m] = self.mean[m] - self.mean[o] @ coef
            else:
                b[m] = self.mean[m]
            self._maps[used] = (a, b)
        return self._maps[used]

    def fill(self, inputs: np.ndarray, used: tuple[bool, ...]) -> np.ndarray:
        """Normalised inputs (B, 6) with the unused channels replaced; unchanged when all six are used."""
        if all(used):
            return inputs
        a, b = self.affine_map(used)
        return (np.asarray(inputs, np.float64) @ a.T + b).astype(np.float32)
