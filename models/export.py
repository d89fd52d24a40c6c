"""ONNX export with a dynamic batch axis.

The TorchScript exporter (dynamo=False) is used: 0.15 s against 2–3 s for dynamo, and the dynamo exporter
silently fixes the batch size when the example batch is 1. The Transformer fast path must be off for it.
The example batch is 2, and tests run other batch sizes through onnxruntime.

What is exported is the network's inference form (`InferenceForm`): the same function, written with fewer
graph nodes. With one encoder token, self-attention over a single key is exactly its value projection
followed by the output projection (softmax over one score is 1), so the exported encoder skips the
query/key products; GAT1's projection of node embedding + latent is split into E·W (once) + latent·W (per
sample); and fixed node counts keep shape arithmetic out of the graph. Per-node overhead dominates
a model this small: 390 nodes become 124 (121 before the GAT1 split; the shipped base was exported so), see
`shapesense bench model_runtime`.
"""

from __future__ import annotations

import io
import warnings

import torch
from shapesense.models.network import Decoder, GraphAttention, ShapeNet
from torch import nn
from torch.nn import functional as F

INPUT_NAME, OUTPUT_NAME = "strain", "points"
OPSET = 17


class InferenceForm(nn.Module):
    """The model's function in export-friendly form: (B, S) normalised strains -> (B, N, 3) mm (eval only)."""

    def __init__(self, model: ShapeNet):
        super().__init__()
        self.model = model
        enc = model.encoder
        self.one_token = not enc.sensor_tokens and isinstance(enc.blocks, nn.TransformerEncoder)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, S) -> latent (B, D), as Encoder.forward in eval mode."""
        enc = self.model.encoder
        if not self.one_token:
            return enc(x)
        h = enc.embed(x)  # (B, D): the single token
        d = h.shape[-1]
        for layer in enc.blocks.layers:  # pre-norm blocks: h + attention(norm1 h), then h + ff(norm2 h)
            attn = layer.self_attn
            value = F.linear(layer.norm1(h), attn.in_proj_weight[2 * d :], attn.in_proj_bias[2 * d :])  # (B, D)
            h = h + attn.out_proj(value)
            h = h + layer.linear2(layer.activation(layer.linear1(layer.norm2(h))))
        if enc.blocks.norm is not None:
            h = enc.blocks.norm(h)
        return enc.norm(h)  # the mean over one token is the token

    def decode(self, latent: torch.Tensor, stop: int | None = None) -> torch.Tensor:
        """Latent (B, D) -> (B, N, 3) mm, as the decoder's stages in eval mode (or, with stop, the input of
        decoder stage `stop`, as ShapeNet.forward(latent, start=0, stop=stop)).

        GAT1's input is node embedding + latent, so its projection splits exactly: (E + l) W = E W + l W,
        one (N, D) × (D, 2D) product per batch instead of one per sample (about 40 % of the decoder's work).
        """
        dec = self.model.decoder
        after_gat1 = Decoder.STAGES.index("gat2")
        if not isinstance(dec.gat1, GraphAttention) or (stop is not None and stop < after_gat1):
            return self.model(latent, start=0, stop=stop)
        weight = dec.gat1.weight  # (D, H1·D)
        projected = (dec.node_embed @ weight).unsqueeze(0) + (latent @ weight).unsqueeze(1)  # (B, N, H1·D)
        h = F.elu(dec.gat1.attend(projected) + dec.gat1.bias)
        for stage in Decoder.STAGES[after_gat1:stop]:
            h = dec.run_stage(stage, h)
        return h * self.model.out_scale + self.model.out_mean if stop is None else h

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, S) -> (B, N, 3) mm."""
        return self.decode(self.encode(x))


def export_onnx(model: nn.Module, inference_form: bool = True, sensors: int | None = None) -> bytes:
    """The model as ONNX bytes: input 'strain' (batch, 6) float32 -> output 'points' (batch, 20, 3) mm.

    model: a ShapeNet (exported in its inference form) or an adapted module (models/adapters.py, which
    runs the inference form already). inference_form=False exports a ShapeNet's training module as it
    is (the runtime benchmark's baseline).
    """
    torch.backends.mha.set_fastpath_enabled(False)
    was_training = model.training
    model.eval()
    buffer = io.BytesIO()
    is_network = isinstance(model, ShapeNet)
    example = torch.zeros(2, sensors or model.cfg.sensors)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            InferenceForm(model) if is_network and inference_form else model,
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
