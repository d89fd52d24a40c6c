"""Matrix products of the inference form, through oneDNN where nothing needs their gradient.

On this project's machines (AMD EPYC, AVX-512) torch's float32 products go to MKL, which is slow on
this non-Intel CPU: the inference form's largest product, (B·N, 256) × (256, 128), ran at about 80 GFLOP/s
on 2 cores (numpy's OpenBLAS: about 140), against about 150 GFLOP/s through oneDNN
(`torch.ops.mkldnn._linear_pointwise`, the op torch's own compiler emits for CPU linears; float32
throughout, the same rounding level: 4e-5 against 2e-5 on sums of 256 products of unit scale).
Large batches of the form without gradients (the paper's fine-tuning's frozen features, evaluation in
torch, the benchmarks) take the oneDNN path; anything that needs a gradient (meta-learning's inner loop, a
forward-mode Jacobian), a trace (ONNX export) or a build of torch without the op takes torch's. (The
adaptation `auto` installs runs the base in onnxruntime, models/base_runtime.py.)
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd import forward_ad
from torch.nn import functional as F

_ONEDNN = getattr(torch.ops.mkldnn, "_linear_pointwise", None) if torch.backends.mkldnn.is_available() else None
# oneDNN builds a kernel for each new shape on its first use (2–40 ms measured here), which only a large
# product repays: below this many rows (about 100 samples of 20 nodes) torch's product is as fast anyway.
ONEDNN_MIN_ROWS = 2048


def _onednn_allowed(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> bool:
    """True when the oneDNN kernel may stand in for torch's: a large product (ONEDNN_MIN_ROWS), no gradient
    (reverse or forward mode, functorch transforms included: the op has no derivative formula), no trace,
    float32 on the CPU."""
    if _ONEDNN is None or torch.jit.is_tracing() or torch.onnx.is_in_onnx_export():
        return False
    if x.dim() == 0 or x.numel() < ONEDNN_MIN_ROWS * x.shape[-1]:
        return False
    if torch._C._are_functorch_transforms_active() or forward_ad._current_level >= 0:
        return False
    if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (x, weight, bias)):
        return False
    return x.dtype == torch.float32 and weight.dtype == torch.float32 and x.device.type == "cpu"


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """F.linear: x (..., in) times weight (out, in) transposed, plus bias (out,)."""
    if _onednn_allowed(x, weight, bias):
        return _ONEDNN(x, weight, bias, "none", [], "")
    return F.linear(x, weight, bias)


def product(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """x (..., in) @ weight (in, out), the same as the `@` operator."""
    return linear(x, weight.t())


def apply_linear(module: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """module(x) for an nn.Linear."""
    return linear(x, module.weight, module.bias)
