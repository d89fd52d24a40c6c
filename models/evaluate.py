"""Shape-sensing metrics (the paper's), and evaluation of an exported model with onnxruntime.

numpy + onnxruntime only, so the calibration tool and CI can evaluate without torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from shapesense.host import model_card as mc
from shapesense.host.point_grid import as_grid
from shapesense.models.dataset import Dataset


def curvature_metric(points: np.ndarray) -> np.ndarray:
    """Per shape, the larger of max|C_x| and max|C_y| over interior nodes (the paper's shape metric): (B,)."""
    grid = as_grid(points)  # (B, 5 columns, 4 rows, 3)
    cx = np.linalg.norm(grid[:, 2:] - 2 * grid[:, 1:-1] + grid[:, :-2], axis=-1)[:, :, 1:-1]
    cy = np.linalg.norm(grid[:, :, 2:] - 2 * grid[:, :, 1:-1] + grid[:, :, :-2], axis=-1)[:, 1:-1]
    return np.maximum(cx.reshape(len(points), -1).max(1), cy.reshape(len(points), -1).max(1))


def metrics_of(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Mean point distance, per-axis MAE, fractions under 5 mm and the C-metric comparison; pred, truth (B, 20, 3)."""
    pred, truth = np.asarray(pred, np.float64), np.asarray(truth, np.float64)
    distance = np.linalg.norm(pred - truth, axis=-1)  # (B, 20)
    per_sample = distance.mean(axis=1)
    c_pred, c_true = curvature_metric(pred), curvature_metric(truth)
    return {
        "mean_distance_mm": float(distance.mean()),
        "median_distance_mm": float(np.median(per_sample)),
        "mae_mm": dict(zip("xyz", np.abs(pred - truth).mean(axis=(0, 1)).round(6).tolist(), strict=True)),
        "samples_under_5mm": float((per_sample < 5.0).mean()),
        "points_under_5mm": float((distance < 5.0).mean()),
        "c_metric_mm": {
            "predicted_mean": float(c_pred.mean()),
            "true_mean": float(c_true.mean()),
            "mean_abs_difference": float(np.abs(c_pred - c_true).mean()),
        },
        "samples": int(len(pred)),
    }


class OnnxModel:
    """An exported model run the daemon's way (shapesense.host.inference: onnxruntime, 1 thread)."""

    def __init__(self, path: Path):
        from shapesense.host.inference import ModelError, load_model

        try:
            self.model = load_model(Path(path))
        except ModelError as exc:
            raise ValueError(str(exc)) from exc
        self.card = self.model.card
        self.session = self.model.session

    def normalise(self, counts: np.ndarray, tare: np.ndarray | None = None) -> np.ndarray:
        """Counts (B, 6) -> the model's input (B, 6) float32, tared as the daemon does (else the card's tare)."""
        return self.model.normalise(counts, self.model.tare_in_use(tare))

    def predict(self, counts: np.ndarray, tare: np.ndarray | None = None) -> np.ndarray:
        """Counts (B, 6) -> points (B, 20, 3) mm."""
        return self.model.predict(self.normalise(counts, tare))


def evaluate(model_path: Path, data: Dataset) -> dict:
    """Metrics of a model directory or .onnx file on a dataset."""
    model = OnnxModel(model_path)
    pred = np.concatenate([model.predict(data.strain_counts[i : i + 4096]) for i in range(0, len(data), 4096)])
    result = metrics_of(pred, data.points_mm)
    result["model_id"] = model.card.get(mc.MODEL_ID)
    result["array_id"] = data.array_id
    return result
