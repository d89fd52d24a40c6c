"""The shape network: a Transformer encoder over the six gauges and a graph-attention decoder on the 4 × 5 grid.

One readable file, nanoGPT style; ModelConfig holds plain values. Shapes: B batch, S = 6 sensors, N = 20
nodes, D = d_model. Input: normalised strains (B, S), see models/MODEL.md; output: points in mm relative to
point 11 (B, N, 3).

The encoder's input, by default (`sensor_tokens=False`, the paper's setting and the shipped base), is one
token: Linear(6, D) of the six readings, so the Transformer's attention has a single token to attend over
and acts as a deep MLP; the recalibration inner loop of meta-learning (models/meta.py) and the fast
inference form (models/export.py) rely on it. `sensor_tokens=True` makes each reading a token instead (it
scales a learned D-dimensional direction plus a per-sensor embedding), so attention can relate specific
gauges; it is kept as an option, not the default.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from shapesense.host import point_grid
from torch import nn
from torch.nn import functional as F

GRID_ROWS, GRID_COLUMNS = point_grid.ROWS, point_grid.COLUMNS  # column by column, 4 per column (host/point_grid.py)


@dataclass
class ModelConfig:
    """Network hyper-parameters; the paper's values are the defaults."""

    sensors: int = 6
    nodes: int = GRID_ROWS * GRID_COLUMNS
    d_model: int = 128
    heads: int = 4
    encoder_layers: int = 2
    ff_dim: int = 256
    gat_heads: tuple[int, int] = (2, 1)  # GAT1 128 -> 2 x 128 (concatenated 256), GAT2 256 -> 128
    dropout: float = 0.0
    use_transformer: bool = True  # ablation: False replaces the encoder blocks with an MLP
    use_gnn: bool = True  # ablation: False replaces the graph attention with per-node MLPs
    sensor_tokens: bool = False  # False: one token from Linear(6, D) (the paper); True: six sensor tokens

    def to_dict(self) -> dict:
        """Plain values for checkpoints and model cards."""
        d = asdict(self)
        d["gat_heads"] = list(self.gat_heads)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """Inverse of to_dict."""
        d = dict(d)
        d["gat_heads"] = tuple(d["gat_heads"])
        return cls(**d)


def grid_adjacency(rows: int = GRID_ROWS, columns: int = GRID_COLUMNS) -> torch.Tensor:
    """4-neighbour adjacency of the point grid with self loops, in the points' numbering: (N, N) bool."""
    n = rows * columns
    adj = torch.eye(n, dtype=torch.bool)
    for k in range(n):
        col, row = divmod(k, rows)
        for dc, dr in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            c, r = col + dc, row + dr
            if 0 <= c < columns and 0 <= r < rows:
                adj[k, c * rows + r] = True
    return adj


class GraphAttention(nn.Module):
    """GATConv (Veličković et al.) on a fixed graph, in plain torch: (B, N, in) -> (B, N, heads·out)."""

    def __init__(self, in_dim: int, out_dim: int, heads: int, adjacency: torch.Tensor):
        super().__init__()
        self.heads, self.out_dim = heads, out_dim
        self.nodes = int(adjacency.shape[0])  # a constant, so the exported graph has no shape arithmetic
        self.weight = nn.Parameter(torch.empty(in_dim, heads * out_dim))
        self.att_src = nn.Parameter(torch.empty(heads, out_dim))
        self.att_dst = nn.Parameter(torch.empty(heads, out_dim))
        self.bias = nn.Parameter(torch.zeros(heads * out_dim))
        nn.init.xavier_uniform_(self.weight)
        nn.init.xavier_uniform_(self.att_src)
        nn.init.xavier_uniform_(self.att_dst)
        self.register_buffer("mask", ~adjacency, persistent=False)  # True where there is no edge

    def aggregate(self, x: torch.Tensor) -> torch.Tensor:
        """Attention-weighted neighbour sum, before the bias: (B, N, in) -> (B, N, heads·out)."""
        return self.attend(x @ self.weight)

    def attend(self, projected: torch.Tensor) -> torch.Tensor:
        """aggregate() from the projected node features x @ weight: (B, N, heads·out) -> (B, N, heads·out)."""
        h = projected.view(-1, self.nodes, self.heads, self.out_dim)  # (B, N, H, F)
        src = (h * self.att_src).sum(-1)  # (B, N, H): score of j as a source
        dst = (h * self.att_dst).sum(-1)  # (B, N, H): score of i as a destination
        scores = F.leaky_relu(dst.unsqueeze(2) + src.unsqueeze(1), 0.2)  # (B, N_i, N_j, H)
        scores = scores.masked_fill(self.mask.unsqueeze(-1), -1e9)
        alpha = torch.softmax(scores, dim=2)  # over neighbours j
        out = alpha.permute(0, 3, 1, 2) @ h.permute(0, 2, 1, 3)  # (B, H, N_i, F): sum over j, per head
        return out.permute(0, 2, 1, 3).reshape(-1, self.nodes, self.heads * self.out_dim)  # (B, N, H·F)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """aggregate + bias."""
        return self.aggregate(x) + self.bias


class Encoder(nn.Module):
    """Six readings -> latent (B, D): sensor tokens, two Transformer blocks, mean pooling."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.sensor_tokens = cfg.sensor_tokens
        if cfg.sensor_tokens:
            self.value_embed = nn.Parameter(torch.randn(cfg.sensors, cfg.d_model) / math.sqrt(cfg.d_model))
            self.sensor_embed = nn.Parameter(torch.randn(cfg.sensors, cfg.d_model) * 0.02)
            self.value_bias = nn.Parameter(torch.zeros(cfg.d_model))
        else:
            self.embed = nn.Linear(cfg.sensors, cfg.d_model)
        if cfg.use_transformer:
            layer = nn.TransformerEncoderLayer(
                cfg.d_model, cfg.heads, cfg.ff_dim, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
            )
            self.blocks = nn.TransformerEncoder(layer, cfg.encoder_layers, enable_nested_tensor=False)
        else:
            self.blocks = nn.Sequential(
                nn.Linear(cfg.d_model, cfg.ff_dim),
                nn.GELU(),
                nn.Linear(cfg.ff_dim, cfg.d_model),
                nn.LayerNorm(cfg.d_model),
            )
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, S) normalised strains -> (B, D)."""
        if self.sensor_tokens:
            tokens = x.unsqueeze(-1) * self.value_embed + self.sensor_embed + self.value_bias  # (B, S, D)
        else:
            tokens = self.embed(x).unsqueeze(1)  # (B, 1, D)
        return self.norm(self.blocks(tokens).mean(dim=1))  # (B, D)


class Decoder(nn.Module):
    """Latent (B, D) -> points (B, N, 3) in normalised units, as named stages (see STAGES)."""

    STAGES = ("nodes", "gat1", "gat1_bias", "gat2", "gat2_bias", "head")  # the order of computation

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d = cfg.d_model
        h1, h2 = cfg.gat_heads
        self.node_embed = nn.Parameter(torch.randn(cfg.nodes, d))  # (N, D), unit scale like the latent
        self.use_gnn = cfg.use_gnn
        adjacency = grid_adjacency()
        if cfg.use_gnn:
            self.gat1 = GraphAttention(d, d, h1, adjacency)
            self.gat2 = GraphAttention(h1 * d, d, h2, adjacency)
        else:
            self.gat1 = _NodeLinear(d, h1 * d)
            self.gat2 = _NodeLinear(h1 * d, h2 * d)
        self.head = nn.Linear(h2 * d, 3)

    def stage_parameters(self) -> dict[str, list[str]]:
        """Parameter names (relative to the decoder) of each stage, in STAGES order."""

        def layer(name: str) -> list[str]:
            return [f"{name}.{n}" for n, _ in getattr(self, name).named_parameters() if n != "bias"]

        return {
            "nodes": ["node_embed"],
            "gat1": layer("gat1"),
            "gat1_bias": ["gat1.bias"],
            "gat2": layer("gat2"),
            "gat2_bias": ["gat2.bias"],
            "head": ["head.weight", "head.bias"],
        }

    def run_stage(self, stage: str, h: torch.Tensor) -> torch.Tensor:
        """Applies one stage; 'nodes' takes the latent (B, D), the others the previous stage's output."""
        if stage == "nodes":
            return self.node_embed.unsqueeze(0) + h.unsqueeze(1)  # (B, N, D): node embedding + residual latent
        if stage == "gat1":
            return self.gat1.aggregate(h)  # (B, N, h1·D)
        if stage == "gat1_bias":
            return F.elu(h + self.gat1.bias)
        if stage == "gat2":
            return self.gat2.aggregate(h)  # (B, N, h2·D)
        if stage == "gat2_bias":
            return F.elu(h + self.gat2.bias)
        return self.head(h)  # (B, N, 3)

    def forward(self, latent: torch.Tensor, start: int = 0) -> torch.Tensor:
        """Runs the stages from index `start` (0: from the latent) to the end."""
        h = latent
        for stage in self.STAGES[start:]:
            h = self.run_stage(stage, h)
        return h


class _NodeLinear(nn.Module):
    """Ablation stand-in for a GAT layer: the same per-node linear map without message passing."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(in_dim, out_dim))
        self.bias = nn.Parameter(torch.zeros(out_dim))
        nn.init.xavier_uniform_(self.weight)

    def aggregate(self, x: torch.Tensor) -> torch.Tensor:
        """(B, N, in) -> (B, N, out), no bias."""
        return x @ self.weight


class ShapeNet(nn.Module):
    """Encoder + decoder + output de-normalisation: (B, S) normalised strains -> (B, N, 3) mm."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        self.register_buffer("out_mean", torch.zeros(cfg.nodes, 3))  # mm
        self.register_buffer("out_scale", torch.ones(()))  # mm per network unit

    def forward(self, x: torch.Tensor, start: int = -1, stop: int | None = None) -> torch.Tensor:
        """(B, S) normalised strains -> (B, N, 3) mm; or a part of the network.

        start = -1 begins at the strains, k >= 0 takes the input of decoder stage k as x; stop = k ends
        before decoder stage k and returns its input (None runs to the end). Adaptation uses the parts to
        compute the frozen features once.
        """
        h = self.encoder(x) if start < 0 else x
        stages = Decoder.STAGES
        end = len(stages) if stop is None else stop
        for stage in stages[max(start, 0) : end]:
            h = self.decoder.run_stage(stage, h)
        return h * self.out_scale + self.out_mean if stop is None else h

    def stage_of(self, name: str) -> int:
        """Index in Decoder.STAGES of a parameter ('decoder.gat2.bias' -> 4); -1 for the encoder."""
        if not name.startswith("decoder."):
            return -1
        for index, names in enumerate(self.decoder.stage_parameters().values()):
            if name.removeprefix("decoder.") in names:
                return index
        raise KeyError(name)

    def decoder_parameter_order(self) -> list[str]:
        """Decoder parameter names in stage order, from the input end (the unfreeze ratio counts from the end)."""
        names = [n for n, _ in self.named_parameters() if n.startswith("decoder.")]
        return sorted(names, key=lambda n: (self.stage_of(n), names.index(n)))


def curvature_term(points: torch.Tensor, rows: int = GRID_ROWS, columns: int = GRID_COLUMNS) -> torch.Tensor:
    """The paper's C_overall: mean Euclidean norm of interior second differences along rows plus columns.

    points (B, N, 3) in the dataset numbering -> (B,). C = D·h² is the plain second difference in mm.
    """
    grid = points.reshape(points.shape[0], columns, rows, 3)  # (B, col, row, 3)
    along_columns = grid[:, 2:] - 2 * grid[:, 1:-1] + grid[:, :-2]  # second difference across columns
    along_rows = grid[:, :, 2:] - 2 * grid[:, :, 1:-1] + grid[:, :, :-2]
    interior_c = along_columns[:, :, 1:-1]  # interior nodes only: rows 2..3, columns 2..4
    interior_r = along_rows[:, 1:-1]
    return interior_c.norm(dim=-1).mean(dim=(1, 2)) + interior_r.norm(dim=-1).mean(dim=(1, 2))


def shape_loss(pred: torch.Tensor, target: torch.Tensor, lam: float = 0.01) -> torch.Tensor:
    """L = MSE + λ·C_overall(pred), both in mm units; pred, target (B, N, 3)."""
    return F.mse_loss(pred, target) + lam * curvature_term(pred).mean()
