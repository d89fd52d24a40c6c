"""The commissioning report's PNG plots, drawn with OpenCV (no matplotlib on a technician's laptop).

- errors.png: before/after bars of the mean and per-axis errors;
- shapes.png: typical held-out shapes (the median, 75th and 95th percentile of deformation), z along the
  patch's four rows, truth against the base model's and the adapted model's prediction;
- point_errors.png: the mean error of each of the 20 points, before and after, on the 5 × 4 grid.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

_BEFORE, _AFTER, _TRUTH = (80, 80, 220), (80, 170, 60), (30, 30, 30)  # BGR: red, green, black
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _text(image: np.ndarray, text: str, at: tuple[int, int], scale: float = 0.45) -> None:
    cv2.putText(image, text, at, _FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)


def error_bars(report: dict, path: Path) -> None:
    """Before/after bars of the mean and per-axis errors."""
    image = np.full((360, 640, 3), 255, np.uint8)
    labels = ["mean", "x", "y", "z"]
    values = [(report["before"]["mean_distance_mm"], report["after"]["mean_distance_mm"])]
    values += [(report["before"]["mae_mm"][a], report["after"]["mae_mm"][a]) for a in "xyz"]
    top = max(max(v) for v in values) or 1.0
    for i, (label, (b, a)) in enumerate(zip(labels, values, strict=True)):
        x = 80 + i * 140
        for j, (v, colour) in enumerate(((b, _BEFORE), (a, _AFTER))):
            h = int(250 * v / top)
            cv2.rectangle(image, (x + j * 45, 300 - h), (x + j * 45 + 40, 300), colour, -1)
            _text(image, f"{v:.2f}", (x + j * 45, 295 - h), 0.4)
        _text(image, label, (x + 25, 325), 0.55)
    _text(image, f"{report['patch_id']}: before (red) / after (green) adaptation, mm -> {report['verdict']}", (12, 26))
    cv2.imwrite(str(path), image)


def typical_indices(truth: np.ndarray) -> list[int]:
    """Held-out samples at the 50th, 75th and 95th percentile of deformation (rms z), without repeats."""
    amplitude = np.sqrt((truth[:, :, 2] ** 2).mean(axis=1))  # (B,)
    order = np.argsort(amplitude)
    positions = sorted({int(round(q * (len(order) - 1))) for q in (0.5, 0.75, 0.95)})  # fewer for tiny sets
    return [int(order[p]) for p in positions]


def typical_shapes(truth: np.ndarray, before: np.ndarray, after: np.ndarray, path: Path) -> list[int]:
    """Draws z along each row of three typical shapes; returns the sample indices drawn. Inputs (B, 20, 3)."""
    picks = typical_indices(truth)
    panel_w, panel_h = 420, 300
    image = np.full((panel_h + 60, panel_w * len(picks), 3), 255, np.uint8)
    for p, index in enumerate(picks):
        shapes = [(truth[index], _TRUTH), (before[index], _BEFORE), (after[index], _AFTER)]
        z_all = np.concatenate([s[:, 2] for s, _ in shapes])
        z_lo, z_hi = float(z_all.min()) - 0.5, float(z_all.max()) + 0.5
        left = p * panel_w
        for row in range(4):  # each row of the grid: 5 points along the long side
            y0 = 50 + row * (panel_h // 4)
            for shape, colour in shapes:
                z = shape[row::4, 2]  # points row+1, row+5, ...: one per column
                xs = left + 40 + np.arange(5) * (panel_w - 80) // 4
                ys = y0 + (panel_h // 4 - 12) * (z_hi - z) / (z_hi - z_lo)
                cv2.polylines(image, [np.stack([xs, ys], 1).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        err_b = np.linalg.norm(before[index] - truth[index], axis=1).mean()
        err_a = np.linalg.norm(after[index] - truth[index], axis=1).mean()
        _text(image, f"sample {index}: z {z_lo + 0.5:+.1f}..{z_hi - 0.5:+.1f} mm", (left + 10, 22))
        _text(image, f"error {err_b:.2f} -> {err_a:.2f} mm", (left + 10, 40))
    _text(image, "z along rows 1-4 (top to bottom): truth (black), before (red), after (green)", (10, panel_h + 50))
    cv2.imwrite(str(path), image)
    return picks


def point_errors(truth: np.ndarray, before: np.ndarray, after: np.ndarray, path: Path) -> dict[str, list[float]]:
    """Per-point mean error maps (before | after) on the 5 × 4 grid; returns both as lists of 20 (mm)."""
    per_point = {
        "before": np.linalg.norm(before - truth, axis=2).mean(axis=0),
        "after": np.linalg.norm(after - truth, axis=2).mean(axis=0),
    }
    top = max(float(v.max()) for v in per_point.values()) or 1.0
    cell = 70
    image = np.full((4 * cell + 90, 2 * (5 * cell + 40), 3), 255, np.uint8)
    for m, (name, errors) in enumerate(per_point.items()):
        left = 20 + m * (5 * cell + 40)
        _text(image, f"{name}: mean {errors.mean():.2f} mm", (left, 25), 0.55)
        for k, e in enumerate(errors):
            col, row = divmod(k, 4)
            shade = int(255 * (1 - e / top))
            x, y = left + col * cell, 40 + row * cell
            cv2.rectangle(image, (x, y), (x + cell - 4, y + cell - 4), (shade, shade, 255), -1)
            _text(image, f"{k + 1}", (x + 4, y + 16), 0.4)
            _text(image, f"{e:.2f}", (x + 12, y + 44), 0.5)
    _text(
        image, f"error per point (mm), points numbered column by column; full red = {top:.2f} mm", (20, 4 * cell + 75)
    )
    cv2.imwrite(str(path), image)
    return {k: np.round(v, 4).tolist() for k, v in per_point.items()}
