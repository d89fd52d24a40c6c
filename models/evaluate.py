"""Shape-sensing metrics (the paper's), and evaluation of an exported model with onnxruntime.

numpy + onnxruntime only, so the calibration tool and CI can evaluate without torch.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from shapesense.models.dataset import Dataset

ROWS, COLUMNS = 4, 5


def curvature_metric(points: np.ndarray) -> np.ndarray:
    """Per shape, the larger of max|C_x| and max|C_y| over interior nodes (the paper's shape metric): (B,)."""
    grid = points.reshape(len(points), COLUMNS, ROWS, 3)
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
    """An exported model run with onnxruntime (1 thread, no spinning), normalising counts with its card."""

    def __init__(self, path: Path):
        import onnxruntime as ort

        path = Path(path)
        onnx_path = path / "model.onnx" if path.is_dir() else path
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
            card = self.session.get_modelmeta().custom_metadata_map.get("shapesense_card")
            self.card = json.loads(card) if card else json.loads((onnx_path.parent / "card.json").read_text())
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ValueError(f"{onnx_path}: not a usable ShapeSense model ({exc})") from exc
        norm = self.card["normalisation"]
        self.offset = np.asarray(norm["input_offset_counts"], np.float64)
        self.scale = np.asarray(norm["input_scale_counts"], np.float64)

    def normalise(self, counts: np.ndarray) -> np.ndarray:
        """Counts (B, 6) -> the model's input (B, 6) float32."""
        return ((np.asarray(counts, np.float64) - self.offset) / self.scale).astype(np.float32)

    def predict(self, counts: np.ndarray) -> np.ndarray:
        """Counts (B, 6) -> points (B, 20, 3) mm."""
        return self.session.run(None, {"strain": self.normalise(counts)})[0]


def evaluate(model_path: Path, data: Dataset) -> dict:
    """Metrics of a model directory or .onnx file on a dataset."""
    model = OnnxModel(model_path)
    pred = np.concatenate([model.predict(data.strain_counts[i : i + 4096]) for i in range(0, len(data), 4096)])
    result = metrics_of(pred, data.points_mm)
    result["model_id"] = model.card.get("model_id")
    result["array_id"] = data.array_id
    return result
