"""ONNX export with a dynamic batch axis.

The TorchScript exporter (dynamo=False) is used: 0.15 s against 2–3 s for dynamo, and the dynamo exporter
silently fixes the batch size when the example batch is 1. The Transformer fast path must be off for it.
The example batch is 2, and tests run other batch sizes through onnxruntime.

What is exported is the network's inference form (`InferenceForm`): the same function, written with fewer
graph nodes. With one encoder token, self-attention over a single key is exactly its value projection
followed by the output projection (softmax over one score is 1), so the exported encoder skips the
query/key products; GAT1's projection of node embedding + latent is split into E·W (once) + latent·W (per
sample), and since attention rows sum to one its output is α·(E·W) + latent·W; both layers score nodes by
one matrix product; fixed node counts keep shape arithmetic out of the graph. Per-node overhead dominates
a model this small at batch 1, so the form has few computing nodes (tests/models/test_model.py counts them);
its single-sample latency against the shipped base's graph and its speed in torch against the training
module: `shapesense bench --only model_runtime`.
"""

from __future__ import annotations

import io
import warnings

import torch
from shapesense.host.model_card import INPUT_NAME, OUTPUT_NAME
from shapesense.models.dense_products import apply_linear, product
from shapesense.models.network import Decoder, GraphAttention, ShapeNet
from torch import nn
from torch.nn import functional as F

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
        and so do its attention scores; since every row of the attention sums to one, its output is
        α (E W) + l W, and the (B, N, 2D) projection is never formed. Both layers score nodes with one
        matrix product (B·N, H·F) × (H·F, 2H) instead of elementwise products and sums. Together about 2.5×
        fewer operations per sample than the decoder's training form; the exported base graph is this form,
        which adaptation's fits evaluate thousands of times (in onnxruntime, models/base_runtime.py).
        """
        dec = self.model.decoder
        after_gat1 = Decoder.STAGES.index("gat2")
        if not isinstance(dec.gat1, GraphAttention) or (stop is not None and stop < after_gat1):
            return self.model(latent, start=0, stop=stop)
        gat1 = dec.gat1
        heads, width, nodes = gat1.heads, gat1.out_dim, gat1.nodes
        scorer = score_weights(gat1)  # (H·F, 2H)
        node_part = dec.node_embed @ gat1.weight  # (N, H·F): E W, the same for every sample
        latent_part = product(latent, gat1.weight)  # (B, H·F): l W
        scores = (node_part @ scorer).unsqueeze(0) + (latent_part @ scorer).unsqueeze(1)  # (B, N, 2H)
        alpha = attention(scores, heads, gat1.mask)  # (B, H, N_i, N_j)
        # α (E W) of every head in one product, already in (B, N, H·F) order: each node's attention rows of
        # all heads side by side (B·N, H·N) times the heads' E W on a block diagonal (H·N, H·F); no per-sample
        # copy of E W and no transpose of the (B, N, H·F) result. Then in place: bias, latent part, ELU.
        per_head = node_part.view(nodes, heads, width).transpose(0, 1)  # (H, N, F)
        blocks = per_head.unsqueeze(2) * torch.eye(heads, dtype=per_head.dtype).view(heads, 1, heads, 1)
        rows = alpha.permute(0, 2, 1, 3).reshape(-1, heads * nodes)  # (B·N, H·N)
        h = product(rows, blocks.reshape(heads * nodes, heads * width)).view(-1, nodes, heads * width)
        h = F.elu(h.add_((latent_part + gat1.bias).unsqueeze(1)), inplace=True)  # (B, N, H1·D): gat2's input
        if stop == after_gat1:
            return h
        if isinstance(dec.gat2, GraphAttention) and stop is None:
            h = F.elu(graph_attention(dec.gat2, h).add_(dec.gat2.bias), inplace=True)  # (B, N, H2·D)
            return apply_linear(dec.head, h) * self.model.out_scale + self.model.out_mean
        for stage in Decoder.STAGES[after_gat1:stop]:
            h = dec.run_stage(stage, h)
        return h * self.model.out_scale + self.model.out_mean if stop is None else h

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, S) -> (B, N, 3) mm."""
        return self.decode(self.encode(x))


def score_weights(gat: GraphAttention) -> torch.Tensor:
    """(H·F, 2H): projected node features times this give each head's destination scores, then its source scores."""
    heads, width = gat.heads, gat.out_dim
    blocks = torch.eye(heads, dtype=gat.att_dst.dtype).unsqueeze(1)  # (H, 1, H): head h's block of rows
    dst = (blocks * gat.att_dst.unsqueeze(-1)).reshape(heads * width, heads)  # (H·F, H)
    src = (blocks * gat.att_src.unsqueeze(-1)).reshape(heads * width, heads)
    return torch.cat([dst, src], dim=1)


def attention(scores: torch.Tensor, heads: int, no_edge: torch.Tensor) -> torch.Tensor:
    """GAT attention (B, H, N_i, N_j) from per-node scores (B, N, 2H) (destination, then source) and the
    (N, N) mask of missing edges: softmax over neighbours j of LeakyReLU(dst_i + src_j)."""
    per_head = scores.transpose(1, 2)  # (B, 2H, N)
    dst, src = per_head[:, :heads], per_head[:, heads:]  # (B, H, N) each
    pair = F.leaky_relu(dst.unsqueeze(3) + src.unsqueeze(2), 0.2)  # (B, H, N_i, N_j)
    return torch.softmax(pair.masked_fill(no_edge, -1e9), dim=-1)


def graph_attention(gat: GraphAttention, x: torch.Tensor) -> torch.Tensor:
    """GraphAttention.aggregate (before the bias) with matrix-product scores: (B, N, in) -> (B, N, H·F)."""
    heads, width, nodes = gat.heads, gat.out_dim, gat.nodes
    projected = product(x, gat.weight)  # (B, N, H·F)
    alpha = attention(projected @ score_weights(gat), heads, gat.mask)  # (B, H, N, N)
    if heads == 1:
        return (alpha.squeeze(1) @ projected).view(-1, nodes, width)  # (B, N, F)
    values = projected.view(-1, nodes, heads, width).transpose(1, 2)  # (B, H, N, F)
    return (alpha @ values).transpose(1, 2).reshape(-1, nodes, heads * width)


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
