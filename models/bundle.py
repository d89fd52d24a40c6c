"""A base model directory with torch: weights (model.pt), ONNX (model.onnx) and the card (card.json).

The card (models/MODEL.md, written by models/model_files.py) is the one description of a model that the
daemon, the calibration tool and the evaluation read; it is also embedded in the ONNX file's metadata (key
``shapesense_card``) so a bare .onnx file still carries its normalisation. Adapted models have no torch
weights: models/model_files.py writes them from their fitted arrays.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from shapesense.host import model_card as mc
from shapesense.models.export import export_onnx
from shapesense.models.model_files import atomic_write, identified, with_card
from shapesense.models.network import ModelConfig, ShapeNet
from shapesense.models.normalise import Normalisation


@dataclass
class Bundle:
    """A loaded base model: the network, its normalisation, and its card."""

    model: ShapeNet
    norm: Normalisation
    card: dict
    directory: Path | None = None  # where it was loaded from (models/base_runtime.py runs the same files)


def save(out: Path, model: ShapeNet, norm: Normalisation, card: dict) -> dict:
    """Writes model.pt, model.onnx and card.json of a base network into out/; returns the final card."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = ModelConfig.from_dict(card[mc.CONFIG])
    weights = {"state_dict": model.state_dict(), "config": cfg.to_dict(), "normalisation": norm.to_dict()}
    tmp_pt = out / ".model.pt.tmp"
    torch.save(weights, tmp_pt)
    onnx_bytes = export_onnx(model, sensors=cfg.sensors)
    card = identified(card, onnx_bytes)
    card["weights_sha256"] = hashlib.sha256(tmp_pt.read_bytes()).hexdigest()
    os.replace(tmp_pt, out / "model.pt")
    atomic_write(out / "model.onnx", with_card(onnx_bytes, card))
    atomic_write(out / "card.json", (json.dumps(card, indent=2) + "\n").encode())
    return card


def load(directory: Path) -> Bundle:
    """Loads a base model directory's weights and card (ValueError with the reason if broken)."""
    import pickle

    directory = Path(directory)
    try:
        weights = torch.load(directory / "model.pt", map_location="cpu", weights_only=True)
        card = json.loads((directory / "card.json").read_text())
        cfg = ModelConfig.from_dict(weights["config"])
        if "adapter" in weights:
            raise ValueError("an adapted model from an earlier version: adapt the base again")
        model = ShapeNet(cfg)
        model.load_state_dict(weights["state_dict"])
    except (OSError, KeyError, RuntimeError, ValueError, TypeError, EOFError, pickle.UnpicklingError) as exc:
        raise ValueError(f"{directory}: not a loadable model ({str(exc).splitlines()[0]})") from exc
    model.eval()
    return Bundle(model, Normalisation.from_dict(weights["normalisation"]), card, directory)
