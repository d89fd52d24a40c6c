"""Input normalisation and the 8:1:1 split, shared by training, adaptation, evaluation and the daemon's card.

normalised = (counts − offset) / scale, per channel; offset and scale come from the base model's training
split and travel in the model card (models/MODEL.md). numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapesense.host import model_card as mc
from shapesense.models.dataset import Dataset


@dataclass(frozen=True)
class Normalisation:
    """Per-channel input offset and scale (counts), and the output's mean (20, 3) and scale (mm)."""

    offset: np.ndarray  # (6,)
    scale: np.ndarray  # (6,)
    out_mean: np.ndarray  # (20, 3)
    out_scale: float
    rest: np.ndarray | None = None  # (6,) counts of the flat patch in the training data (what a tare maps to)

    @staticmethod
    def fit(data: Dataset) -> Normalisation:
        """Fits to a (training) dataset: channel mean and std of the counts, point mean, deviation std."""
        counts = data.strain_counts.astype(np.float64)
        scale = counts.std(axis=0)
        scale = np.where(scale < 1.0, 1.0, scale)
        points = data.points_mm.astype(np.float64)
        mean = points.mean(axis=0)
        flat = data.level == 0
        rest = counts[flat].mean(axis=0) if flat.any() else counts.mean(axis=0)
        return Normalisation(counts.mean(axis=0), scale, mean, float(max((points - mean).std(), 1e-3)), rest)

    def inputs(self, counts: np.ndarray) -> np.ndarray:
        """Counts (B, 6) -> normalised strains (B, 6) float32."""
        return ((np.asarray(counts, np.float64) - self.offset) / self.scale).astype(np.float32)

    def to_dict(self) -> dict:
        """JSON-ready values."""
        return {
            mc.INPUT_OFFSET: self.offset.tolist(),
            mc.INPUT_SCALE: self.scale.tolist(),
            mc.OUTPUT_MEAN: self.out_mean.tolist(),
            mc.OUTPUT_SCALE: self.out_scale,
            mc.INPUT_REST: (self.rest if self.rest is not None else self.offset).tolist(),
        }

    @staticmethod
    def from_dict(d: dict) -> Normalisation:
        """Inverse of to_dict."""
        return Normalisation(
            np.asarray(d[mc.INPUT_OFFSET], np.float64),
            np.asarray(d[mc.INPUT_SCALE], np.float64),
            np.asarray(d[mc.OUTPUT_MEAN], np.float64),
            float(d[mc.OUTPUT_SCALE]),
            np.asarray(mc.rest_counts(d), np.float64),
        )


def split(n: int, seed: int = 0, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> tuple[np.ndarray, ...]:
    """Seeded 8:1:1 split of n sample indices into (train, validation, test)."""
    order = np.random.default_rng(seed).permutation(n)
    a = int(round(fractions[0] * n))
    b = a + int(round(fractions[1] * n))
    return order[:a], order[a:b], order[b:]
