"""`make bench` (baselines): the paper's decoder adaptation of the shipped base against the baselines a sceptic
tries first, on twin arrays b, c and d.

The paper table's datasets, split and adaptation samples (benchmarks/paper_table.py; 512 / 170 / 245 samples
of b / c / d, their held-out tenth as the test), with the shipped base (models/base: the paper's setting,
meta-learned). Each baseline is a named configuration of the adaptation's own fits (models/baselines.py): a
per-channel and a full 6 × 6 input recalibration through the frozen base (Levenberg–Marquardt), a quadratic
ridge and a 600-step MLP from scratch. Untared (the strains as they come) and tared (the patch's flat reading
subtracted first, as commissioning does). Mean point distance in mm.
"""

from __future__ import annotations

from shapesense.benchmarks.paper_table import DATA, QUICK_DATA, adapted, paper_dataset, rest_reading
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import baselines, bundle
from shapesense.models.adapt import AdaptConfig
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.evaluate import metrics_of

ROWS = {
    "before": "the base, not adapted",
    "decoder_adaptation": "the paper's decoder adaptation",
    "affine_recalibration": "per-channel recalibration of the base (gain + offset)",
    "linear_recalibration": "linear recalibration of the base (6 × 6 + offset)",
    "ridge_from_scratch": "quadratic ridge from scratch",
    "mlp_from_scratch": "small MLP from scratch",
}


def _figures(base: bundle.Bundle, data, tare: bool) -> dict:
    """Every row's held-out error on one array, on the same samples."""
    import torch

    runtime = BaseRuntime(base.directory)  # the same base in onnxruntime, as the fits run it
    rest = rest_reading(data) if tare else None
    model, xt, yt, x_ad, y_ad = adapted(base, data, AdaptConfig(), rest)

    def error(predict) -> float:
        return round(metrics_of(predict(xt), yt)["mean_distance_mm"], 4)

    def through(net):
        return lambda x: net(torch.from_numpy(x)).detach().numpy()

    return {
        "samples": len(x_ad),
        "held_out": len(xt),
        "before": error(through(base.model.eval())),
        "decoder_adaptation": error(through(model.eval())),
        "affine_recalibration": error(baselines.affine_recalibration(runtime, x_ad, y_ad)),
        "linear_recalibration": error(baselines.linear_recalibration(runtime, x_ad, y_ad)),
        "ridge_from_scratch": error(baselines.ridge(x_ad, y_ad)),
        "mlp_from_scratch": error(baselines.small_mlp(x_ad, y_ad)),
    }


def run_benchmark(quick: bool = False) -> dict:
    """Every row on b, c and d, untared and tared."""
    base = bundle.load(SHIPPED_BASE_MODEL)
    volumes = QUICK_DATA if quick else DATA
    result: dict = {"base": base.card.get("model_id"), "untared": {}, "tared": {}}
    for k in "bcd":
        data = paper_dataset(k, *volumes[k])
        for kind in ("untared", "tared"):
            result[kind][k] = _figures(base, data, kind == "tared")
    return result


def summary(result: dict) -> str:
    """Two tables: untared and tared."""
    lines = []
    for kind in ("untared", "tared"):
        rows = result[kind]
        counts = " / ".join(str(rows[k]["samples"]) for k in "bcd")
        lines += [
            f"| {kind}, {counts} samples (mm) | b | c | d |",
            "|---|---|---|---|",
            *(f"| {label} | " + " | ".join(f"{rows[k][key]:.3f}" for k in "bcd") + " |" for key, label in ROWS.items()),
            "",
        ]
    return "\n".join(lines)
