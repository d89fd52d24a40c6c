"""A model directory: weights (model.pt), ONNX (model.onnx) and the model card (card.json), written atomically.

The card (models/MODEL.md) is the one description of a model that the daemon, the calibration tool and the
evaluation read; it is also embedded in the ONNX file's metadata (key ``shapesense_card``) so a bare .onnx
file still carries its normalisation.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from shapesense.host import model_card as mc
from shapesense.host.model_card import INPUT_NAME, OUTPUT_NAME
from shapesense.models import adapters
from shapesense.models.export import export_onnx
from shapesense.models.network import ModelConfig, ShapeNet
from shapesense.models.normalise import Normalisation
from torch import nn

CARD_FORMAT = "shapesense-model-card"
CARD_VERSION = 1


@dataclass
class Bundle:
    """A loaded model: the network (a ShapeNet, or an adapted module), its normalisation, and its card."""

    model: nn.Module
    norm: Normalisation
    card: dict


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def atomic_write(path: Path, data: bytes) -> None:
    """Writes a file by temporary file + rename, so readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; the daemon may run as another user
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def make_card(
    model: nn.Module,
    norm: Normalisation,
    *,
    kind: str,
    data_hash: str,
    base_hash: str | None,
    metrics: dict,
    extra: dict | None = None,
    cfg: ModelConfig | None = None,
) -> dict:
    """The card's fields (models/MODEL.md); model_id and onnx_sha256 are filled in by save().

    cfg: the base network's config, for adapted modules that are not a ShapeNet (default: model.cfg).
    """
    from shapesense.host.protocol_constants import PROTOCOL_VERSION

    cfg = cfg or model.cfg

    return {
        "format": CARD_FORMAT,
        "version": CARD_VERSION,
        "kind": kind,  # "base" or "adapted"
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "input": {
            "name": INPUT_NAME,
            "shape": ["batch", cfg.sensors],
            "dtype": "float32",
            "meaning": "normalised strain: (counts - input_offset_counts) / input_scale_counts",
        },
        "output": {
            "name": OUTPUT_NAME,
            "shape": ["batch", cfg.nodes, 3],
            "dtype": "float32",
            "units": "mm",
            "meaning": "feature points 1..20, x y z, relative to point 11",
        },
        mc.NORMALISATION: norm.to_dict(),
        "protocol_version": PROTOCOL_VERSION,
        "config": cfg.to_dict(),
        "training_data_sha256": data_hash,
        "base_model_sha256": base_hash,
        "metrics": metrics,
        **(extra or {}),
    }


def adapted_card(
    module: nn.Module,
    base: Bundle,
    *,
    data_hash: str,
    report: dict,
    array_id: str,
    inputs,
    tare_counts=None,
    noise_counts=None,
    excluded_gauges: tuple[int, ...] = (),
    statistics: dict | None = None,
) -> dict:
    """The card of a model adapted from `base` for one patch, whichever flow fitted it (camera or jig).

    inputs (N, 6): the normalised, tared inputs of every sample adapted on or held out: the commissioned range
    (the daemon's SHAPE `in_range`). tare_counts, noise_counts (6,): the patch's rest reading and its gauges'
    noise, for the daemon; statistics: the inputs' statistics for degraded inference (host/imputation.py).
    """

    def rounded(values):
        return None if values is None else np.asarray(values, np.float64).round(1).tolist()

    extra = {
        "array_id": array_id,
        mc.BASE_MODEL_ID: base.card.get(mc.MODEL_ID),
        mc.TARE_COUNTS: rounded(tare_counts),
        mc.NOISE_COUNTS: rounded(noise_counts),
        mc.EXCLUDED_GAUGES: list(excluded_gauges),  # always filled from the others (host/inference.py)
        mc.COMMISSIONED_RANGE: mc.commissioned_range(inputs),
    }
    if statistics is not None:
        extra[mc.INPUT_STATISTICS] = statistics
    return make_card(
        module,
        base.norm,
        kind="adapted",
        data_hash=data_hash,
        base_hash=base.card.get("onnx_sha256"),
        metrics={"adaptation": report},
        cfg=base.model.cfg,
        extra=extra,
    )


def save(out: Path, model: nn.Module, norm: Normalisation, card: dict) -> dict:
    """Writes model.pt, model.onnx and card.json into out/; returns the final card.

    model: a ShapeNet (a base) or an adapted module (models/adapters.py), whose structure goes into
    model.pt as `adapter` so that load() rebuilds it.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = ModelConfig.from_dict(card[mc.CONFIG])
    weights = {"state_dict": model.state_dict(), "config": cfg.to_dict(), "normalisation": norm.to_dict()}
    if not isinstance(model, ShapeNet):
        weights["adapter"] = adapters.spec_of(model)
    tmp_pt = out / ".model.pt.tmp"
    torch.save(weights, tmp_pt)
    onnx_bytes = export_onnx(model, sensors=cfg.sensors)
    card = dict(card)
    card["weights_sha256"] = hashlib.sha256(tmp_pt.read_bytes()).hexdigest()
    card["onnx_sha256"] = hashlib.sha256(onnx_bytes).hexdigest()  # of the graph without the card
    card[mc.MODEL_ID] = f"{card['kind']}-{card['onnx_sha256'][:12]}"
    onnx_bytes = _with_card(onnx_bytes, card)
    os.replace(tmp_pt, out / "model.pt")
    atomic_write(out / "model.onnx", onnx_bytes)
    atomic_write(out / "card.json", (json.dumps(card, indent=2) + "\n").encode())
    return card


def update_card(directory: Path, fields: dict) -> dict:
    """Adds or replaces card fields of a saved model (card.json and the ONNX metadata), graph and weights
    unchanged, so the model_id stays; returns the new card."""
    import onnx

    directory = Path(directory)
    card = {**json.loads((directory / "card.json").read_text()), **fields}
    proto = onnx.load(str(directory / "model.onnx"))
    del proto.metadata_props[:]
    atomic_write(directory / "model.onnx", _with_card(proto.SerializeToString(), card))
    atomic_write(directory / "card.json", (json.dumps(card, indent=2) + "\n").encode())
    return card


def _with_card(onnx_bytes: bytes, card: dict) -> bytes:
    """The ONNX model with the card in its metadata_props."""
    import onnx

    proto = onnx.load_from_string(onnx_bytes)
    entry = proto.metadata_props.add()
    entry.key, entry.value = mc.CARD_METADATA_KEY, json.dumps(card)
    return proto.SerializeToString()


def load(directory: Path) -> Bundle:
    """Loads a model directory's weights and card (ValueError with the reason if broken)."""
    import pickle

    directory = Path(directory)
    try:
        weights = torch.load(directory / "model.pt", map_location="cpu", weights_only=True)
        card = json.loads((directory / "card.json").read_text())
        cfg = ModelConfig.from_dict(weights["config"])
        model = adapters.build(weights["adapter"], cfg) if "adapter" in weights else ShapeNet(cfg)
        model.load_state_dict(weights["state_dict"])
    except (OSError, KeyError, RuntimeError, ValueError, TypeError, EOFError, pickle.UnpicklingError) as exc:
        raise ValueError(f"{directory}: not a loadable model ({str(exc).splitlines()[0]})") from exc
    model.eval()
    return Bundle(model, Normalisation.from_dict(weights["normalisation"]), card)
