"""Commissioning steps after collection: adapt the decoder, verify with a report, install into the registry.

Verdict: PASS when the adapted model's mean point error on the held-out part of the collected samples is at
most PASS_THRESHOLD_MM (the paper's "under 5 mm" criterion); a FAIL is not installed unless forced.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from shapesense.models.adapt import AdaptConfig, adapt_and_save
from shapesense.models.dataset import Dataset

PASS_THRESHOLD_MM = 5.0


def adapt_session(dataset: Dataset, base: Path, out: Path) -> dict:
    """Adapts on the collected samples' training split (80 %), holding out 10 % for verification."""
    if len(dataset) < 20:
        raise ValueError(f"only {len(dataset)} samples collected; at least 20 are needed to adapt and verify")
    return adapt_and_save(base, dataset, out, AdaptConfig(data_ratio=1.0))


def verify(model_dir: Path, report_dir: Path) -> dict:
    """Writes report.json and PNG plots from the adapted model's card; returns the report with a verdict."""
    card = json.loads((model_dir / "card.json").read_text())
    adaptation = card["metrics"]["adaptation"]
    before, after = adaptation["before"], adaptation["after"]
    verdict = "PASS" if after["mean_distance_mm"] <= PASS_THRESHOLD_MM else "FAIL"
    report = {
        "patch_id": card.get("array_id"),
        "model_id": card["model_id"],
        "verdict": verdict,
        "threshold_mm": PASS_THRESHOLD_MM,
        "samples_adapted": adaptation["samples"],
        "samples_held_out": adaptation["held_out"],
        "before": before,
        "after": after,
        "finetune_s": adaptation["finetune_s"],
    }
    report_dir.mkdir(parents=True, exist_ok=True)
    (report_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    _plot_errors(report, report_dir / "errors.png")
    return report


def _plot_errors(report: dict, path: Path) -> None:
    """Before/after bars of the mean and per-axis errors (OpenCV drawing; no matplotlib)."""
    import cv2

    image = np.full((360, 640, 3), 255, np.uint8)
    labels = ["mean", "x", "y", "z"]
    values = [(report["before"]["mean_distance_mm"], report["after"]["mean_distance_mm"])]
    values += [(report["before"]["mae_mm"][a], report["after"]["mae_mm"][a]) for a in "xyz"]
    top = max(max(v) for v in values) or 1.0
    for i, (label, (b, a)) in enumerate(zip(labels, values, strict=True)):
        x = 80 + i * 140
        for j, (v, colour) in enumerate(((b, (80, 80, 220)), (a, (80, 170, 60)))):
            h = int(250 * v / top)
            cv2.rectangle(image, (x + j * 45, 300 - h), (x + j * 45 + 40, 300), colour, -1)
            cv2.putText(image, f"{v:.2f}", (x + j * 45, 295 - h), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        cv2.putText(image, label, (x + 25, 325), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(
        image,
        f"{report['patch_id']}: before (red) / after (green) adaptation, mm -> {report['verdict']}",
        (12, 26),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (0, 0, 0),
        1,
    )
    cv2.imwrite(str(path), image)


def install(model_dir: Path, registry: Path, patch_id: str, report: dict, force: bool = False) -> Path:
    """Installs the adapted model as registry/<patch_id>/ atomically; refuses a FAIL unless forced."""
    if report["verdict"] != "PASS" and not force:
        raise ValueError(f"verdict {report['verdict']}: not installed (use --force to install anyway)")
    if not patch_id:
        raise ValueError("the patch has no id: set one (SET_PATCH_ID) before installing its model")
    target = registry / patch_id
    target.mkdir(parents=True, exist_ok=True)
    for name in ("card.json", "model.pt", "model.onnx"):  # model.onnx last: the daemon watches it
        fd, tmp = tempfile.mkstemp(dir=target, prefix=f".{name}.")
        os.close(fd)
        shutil.copyfile(model_dir / name, tmp)
        os.chmod(tmp, 0o644)  # readable by the daemon's user
        os.replace(tmp, target / name)
    return target / "model.onnx"
