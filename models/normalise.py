"""Input normalisation and the 8:1:1 split, shared by training, adaptation, evaluation and the daemon's card.

normalised = (counts − offset) / scale, per channel; offset and scale come from the base model's training
split and travel in the model card (models/MODEL.md). numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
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
            "input_offset_counts": self.offset.tolist(),
            "input_scale_counts": self.scale.tolist(),
            "output_mean_mm": self.out_mean.tolist(),
            "output_scale_mm": self.out_scale,
            "input_rest_counts": (self.rest if self.rest is not None else self.offset).tolist(),
        }

    @staticmethod
    def from_dict(d: dict) -> Normalisation:
        """Inverse of to_dict."""
        return Normalisation(
            np.asarray(d["input_offset_counts"], np.float64),
            np.asarray(d["input_scale_counts"], np.float64),
            np.asarray(d["output_mean_mm"], np.float64),
            float(d["output_scale_mm"]),
            np.asarray(d.get("input_rest_counts", d["input_offset_counts"]), np.float64),
        )


def split(n: int, seed: int = 0, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> tuple[np.ndarray, ...]:
    """Seeded 8:1:1 split of n sample indices into (train, validation, test)."""
    order = np.random.default_rng(seed).permutation(n)
    a = int(round(fractions[0] * n))
    b = a + int(round(fractions[1] * n))
    return order[:a], order[a:b], order[b:]
