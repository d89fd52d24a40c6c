"""The daemon's model runtime: an exported ONNX model and its card, run with onnxruntime (no torch).

One thread, no spinning (the daemon shares a small machine with the wearable app). Counts become the
model's input with the card's normalisation; a tare replaces the card's rest reading with this patch's:
normalised = (counts − tare + rest − offset) / scale, so the patch at rest looks like the training data's
flat patch. The tare is the daemon's stored TARE for the patch, else the card's `tare_counts` (the rest
reading an adapted model was trained with, from commissioning), else none.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapesense.host import model_card as mc
from shapesense.host.errors import ShapeSenseError
from shapesense.host.imputation import ImputationError, InputImputer


class ModelError(ShapeSenseError, ValueError):
    """A model file that cannot be used, with the reason."""


@dataclass
class LoadedModel:
    """A ready onnxruntime session and the card that describes it."""

    session: object
    card: dict
    path: Path
    stamp: tuple[int, int]  # (inode, mtime_ns) of the file when loaded
    offset: np.ndarray
    scale: np.ndarray
    rest: np.ndarray
    card_tare: np.ndarray | None = None  # the patch's rest reading an adapted model was trained with
    imputer: InputImputer | None = None  # fills a failing gauge's input (host/imputation.py); None: cannot
    excluded: tuple[int, ...] = ()  # gauges left out at commissioning: always filled from the others
    range_low: np.ndarray | None = None  # (6,) the commissioned range of the inputs (card), None: unknown
    range_high: np.ndarray | None = None

    @property
    def model_id(self) -> str:
        """The card's model id."""
        return str(self.card.get(mc.MODEL_ID, self.path.name))

    def tare_in_use(self, stored: np.ndarray | None) -> np.ndarray | None:
        """The tare to apply: a stored TARE of the patch, else the card's `tare_counts`, else none (the one
        definition of the fallback)."""
        return stored if stored is not None else self.card_tare

    def normalise(self, counts: np.ndarray, tare: np.ndarray | None = None) -> np.ndarray:
        """Counts (B, 6) -> model input (B, 6) float32, tared when a tare reading is given; the card's
        excluded gauges filled from the others."""
        inputs = ((tared_counts(counts, tare, self.rest) - self.offset) / self.scale).astype(np.float32)
        if self.excluded:
            inputs = self.imputer.fill(inputs, tuple(c not in self.excluded for c in range(6)))
        return inputs

    def in_range(self, inputs: np.ndarray, used: tuple[bool, ...] = (True,) * 6) -> np.ndarray | None:
        """Per input (B, 6): whether every used channel lies within the commissioned range (B,) bool; None
        when the card has no range (a base model, or one adapted before ranges were written)."""
        if self.range_low is None:
            return None
        used_mask = np.asarray(used, bool) & np.array([c not in self.excluded for c in range(6)])
        inside = (inputs >= self.range_low) & (inputs <= self.range_high)  # (B, 6)
        return (inside | ~used_mask).all(axis=1)

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        """Normalised inputs (B, 6) -> points (B, 20, 3) mm."""
        return self.session.run(None, {mc.INPUT_NAME: np.ascontiguousarray(inputs, np.float32)})[0]


def tared_counts(counts: np.ndarray, tare: np.ndarray | None, rest: np.ndarray) -> np.ndarray:
    """Counts (B, 6) with a patch's rest reading `tare` moved onto the training data's `rest` (the one
    definition of the tare: the daemon and adaptation both use it); unchanged when tare is None."""
    counts = np.asarray(counts, np.float64)
    return counts if tare is None else counts - tare + rest


def file_stamp(path: Path) -> tuple[int, int]:
    """(inode, mtime_ns): changes when a file is replaced (atomically or not)."""
    st = os.stat(path)
    return st.st_ino, st.st_mtime_ns


def load_model(path: Path) -> LoadedModel:
    """Loads model.onnx (a file, or a model directory) and checks it end to end; ModelError if unusable."""
    import onnxruntime as ort

    path = Path(path)
    onnx_path = path / "model.onnx" if path.is_dir() else path
    try:
        stamp = file_stamp(onnx_path)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3
        session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
        meta = session.get_modelmeta().custom_metadata_map
        if mc.CARD_METADATA_KEY in meta:
            card = json.loads(meta[mc.CARD_METADATA_KEY])
        else:
            card = json.loads((onnx_path.parent / "card.json").read_text())
        norm = card[mc.NORMALISATION]
        offset = np.asarray(norm[mc.INPUT_OFFSET], np.float64)
        scale = np.asarray(norm[mc.INPUT_SCALE], np.float64)
        rest = np.asarray(mc.rest_counts(norm), np.float64)
        tare = card.get(mc.TARE_COUNTS)
        card_tare = None if tare is None else np.asarray(tare, np.float64)
        if card_tare is not None and card_tare.shape != (6,):
            raise ModelError("the card's tare_counts is not 6 counts")
        try:
            imputer = InputImputer.from_card(card)
        except ImputationError as exc:
            raise ModelError(f"{onnx_path}: {exc}") from exc
        excluded = tuple(int(c) for c in card.get(mc.EXCLUDED_GAUGES) or ())
        if excluded and (imputer is None or not set(excluded) <= set(range(6))):
            raise ModelError(f"{onnx_path}: the card excludes gauges {list(excluded)} but cannot fill them")
        low, high = _range(card.get(mc.COMMISSIONED_RANGE))
        model = LoadedModel(
            session, card, onnx_path, stamp, offset, scale, rest, card_tare, imputer, excluded, low, high
        )
        probe = model.predict(np.zeros((2, 6), np.float32))
    except ModelError:
        raise
    except Exception as exc:  # onnxruntime, json and numpy raise many types; all mean "unusable"
        raise ModelError(
            f"{onnx_path}: not a usable model ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
        ) from exc
    if offset.shape != (6,) or scale.shape != (6,) or probe.shape != (2, 20, 3) or not np.isfinite(probe).all():
        raise ModelError(f"{onnx_path}: the model does not map (batch, 6) strains to (batch, 20, 3) points")
    return model


def _range(doc: dict | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The card's commissioned range as (low, high), each (6,); (None, None) when absent."""
    if doc is None:
        return None, None
    low, high = np.asarray(doc[mc.RANGE_LOW], np.float64), np.asarray(doc[mc.RANGE_HIGH], np.float64)
    if low.shape != (6,) or high.shape != (6,) or not (low <= high).all():
        raise ModelError(f"the card's {mc.COMMISSIONED_RANGE} is not six ordered bounds")
    return low, high
