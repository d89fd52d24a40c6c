"""ONNX export with a dynamic batch axis.

The TorchScript exporter (dynamo=False) is used: 0.15 s against 2–3 s for dynamo, and the dynamo exporter
silently fixes the batch size when the example batch is 1. The Transformer fast path must be off for it.
The example batch is 2, and tests run other batch sizes through onnxruntime.
"""

from __future__ import annotations

import io
import warnings

import torch
from shapesense.models.network import ShapeNet

INPUT_NAME, OUTPUT_NAME = "strain", "points"
OPSET = 17


def export_onnx(model: ShapeNet) -> bytes:
    """The model as ONNX bytes: input 'strain' (batch, 6) float32 -> output 'points' (batch, 20, 3) mm."""
    torch.backends.mha.set_fastpath_enabled(False)
    was_training = model.training
    model.eval()
    buffer = io.BytesIO()
    example = torch.zeros(2, model.cfg.sensors)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (example,),
            buffer,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=OPSET,
            dynamo=False,
        )
    model.train(was_training)
    return buffer.getvalue()
