"""A model directory's files without torch: the card (models/MODEL.md), atomic writes, an adapted model's
ONNX graph with the card embedded (metadata key ``shapesense_card``, so a bare .onnx describes itself).

A base model directory also holds its torch weights (model.pt, models/bundle.py); an adapted model is its
ONNX graph and its card alone: the graph is composed from the base's and the fitted arrays
(models/onnx_compose.py) and is what the daemon runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.host import model_card as mc
from shapesense.host.model_card import INPUT_NAME, OUTPUT_NAME
from shapesense.models.normalise import Normalisation

CARD_FORMAT = "shapesense-model-card"
CARD_VERSION = 1
ADAPTED_FILES = ("card.json", "model.onnx")  # what an adapted model directory holds (model.onnx written last)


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
    norm: Normalisation,
    config: dict,
    *,
    kind: str,
    data_hash: str,
    base_hash: str | None,
    metrics: dict,
    extra: dict | None = None,
) -> dict:
    """The card's fields (models/MODEL.md); config: the network's (ModelConfig.to_dict()); model_id and
    onnx_sha256 are filled in when the model is written."""
    from shapesense.host.protocol_constants import PROTOCOL_VERSION

    return {
        "format": CARD_FORMAT,
        "version": CARD_VERSION,
        "kind": kind,  # "base" or "adapted"
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "input": {
            "name": INPUT_NAME,
            "shape": ["batch", config["sensors"]],
            "dtype": "float32",
            "meaning": "normalised strain: (counts - input_offset_counts) / input_scale_counts",
        },
        "output": {
            "name": OUTPUT_NAME,
            "shape": ["batch", config["nodes"], 3],
            "dtype": "float32",
            "units": "mm",
            "meaning": "feature points 1..20, x y z, relative to point 11",
        },
        mc.NORMALISATION: norm.to_dict(),
        "protocol_version": PROTOCOL_VERSION,
        mc.CONFIG: dict(config),
        "training_data_sha256": data_hash,
        "base_model_sha256": base_hash,
        "metrics": metrics,
        **(extra or {}),
    }


def adapted_card(
    base,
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
    """The card of a model adapted from `base` (models/base_runtime.BaseRuntime) for one patch, whichever
    flow fitted it (camera or jig).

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
        base.norm,
        base.card[mc.CONFIG],
        kind="adapted",
        data_hash=data_hash,
        base_hash=base.card.get("onnx_sha256"),
        metrics={"adaptation": report},
        extra=extra,
    )


def identified(card: dict, onnx_bytes: bytes) -> dict:
    """The card with the graph's hash (of the graph without the card) and the model id it gives."""
    card = dict(card)
    card["onnx_sha256"] = hashlib.sha256(onnx_bytes).hexdigest()
    card[mc.MODEL_ID] = f"{card['kind']}-{card['onnx_sha256'][:12]}"
    return card


def with_card(onnx_bytes: bytes, card: dict) -> bytes:
    """The ONNX model with the card in its metadata_props (replacing any there)."""
    import onnx

    proto = onnx.load_from_string(onnx_bytes)
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = mc.CARD_METADATA_KEY, json.dumps(card)
    return proto.SerializeToString()


def save_adapted(out: Path, form, card: dict) -> dict:
    """Writes an adapted model (a models/fitted.py form) as out/model.onnx and out/card.json; returns the card."""
    from shapesense.models.onnx_compose import compose

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    onnx_bytes = compose(form, card[mc.CONFIG]["sensors"]).SerializeToString()
    card = identified(card, onnx_bytes)
    (out / "model.pt").unlink(missing_ok=True)  # an earlier model's torch weights are not this model's
    atomic_write(out / "card.json", (json.dumps(card, indent=2) + "\n").encode())
    atomic_write(out / "model.onnx", with_card(onnx_bytes, card))
    return card


def update_card(directory: Path, fields: dict) -> dict:
    """Adds or replaces card fields of a saved model (card.json and the ONNX metadata), graph and weights
    unchanged, so the model_id stays; returns the new card."""
    directory = Path(directory)
    card = {**json.loads((directory / "card.json").read_text()), **fields}
    atomic_write(directory / "model.onnx", with_card((directory / "model.onnx").read_bytes(), card))
    atomic_write(directory / "card.json", (json.dumps(card, indent=2) + "\n").encode())
    return card
