"""The model card's contract: what the models that write a card (models/bundle.py, models/adapt.py) and the
daemon that reads it (host/inference.py) must agree on. Meaning of every key: models/MODEL.md, "Model
directory and card". Owned here, by the host, the lowest layer that reads it."""

from __future__ import annotations

CARD_METADATA_KEY = "shapesense_card"  # the ONNX metadata entry holding the card (a bare .onnx describes itself)
INPUT_NAME, OUTPUT_NAME = "strain", "points"  # the graph's input (B, 6) float32 and output (B, 20, 3) mm

MODEL_ID = "model_id"
KIND = "kind"  # "base" or "adapted"
ARRAY_ID = "array_id"  # the patch the model is for (an adapted one's patch id)
BASE_MODEL_ID = "base_model_id"  # an adapted model's base
CONFIG = "config"  # the network's configuration (models/network.py ModelConfig)
NORMALISATION = "normalisation"
INPUT_OFFSET, INPUT_SCALE, INPUT_REST = "input_offset_counts", "input_scale_counts", "input_rest_counts"
OUTPUT_MEAN, OUTPUT_SCALE = "output_mean_mm", "output_scale_mm"
TARE_COUNTS = "tare_counts"  # an adapted model's rest reading of its patch (commissioning's rest capture)
NOISE_COUNTS = "noise_counts"  # each gauge's noise in commissioning's stream (the daemon's gauge health)
EXCLUDED_GAUGES = "excluded_gauges"  # channels always filled from the others (host/imputation.py)
INPUT_STATISTICS = "input_statistics"  # inputs' mean and covariance: a failed gauge's fill (host/imputation.py)
JIG_REFERENCE = "jig_reference"  # a base model's reference presses on the jig (calibration/jig/fit.py)
COMMISSIONED_RANGE = "commissioned_range"  # the inputs an adapted model was fitted on: SHAPE `in_range`
RANGE_LOW, RANGE_HIGH = "input_low", "input_high"  # its keys: per channel, the normalised input's bounds
RANGE_MARGIN = 0.1  # the bounds are the fitted inputs' extremes widened by this fraction of their span


def rest_counts(normalisation: dict) -> list[float]:
    """The training data's rest reading (what a tared input is moved onto): `input_rest_counts`, or for a
    card written before it existed, the input offset (the training data's mean reading)."""
    return normalisation.get(INPUT_REST, normalisation[INPUT_OFFSET])


def commissioned_range(inputs) -> dict:
    """The card's `commissioned_range` for the normalised inputs (N, 6) a model was fitted on: each channel's
    extremes widened by RANGE_MARGIN of its span (the daemon's SHAPE `in_range` compares with them)."""
    import numpy as np

    x = np.asarray(inputs, np.float64).reshape(-1, 6)
    low, high = x.min(axis=0), x.max(axis=0)
    margin = RANGE_MARGIN * (high - low)
    return {RANGE_LOW: np.round(low - margin, 5).tolist(), RANGE_HIGH: np.round(high + margin, 5).tolist()}
