"""Adam for the paper's decoder fine-tuning without `torch.optim.Adam`'s start-up cost.

`torch.optim.Optimizer` imports torch._dynamo on construction (3–4 s on this machine, once per process),
which would be most of what `shapesense adapt --method paper` spends before it fits anything.
`torch.optim.adam.adam`, the functional form the class itself calls, does not; this keeps its state and
calls it, so the steps are the class's steps (tests compare the two).
"""

from __future__ import annotations

import torch
from torch.optim.adam import adam


class LightAdam:
    """torch.optim.Adam's update (the fused CPU kernel: one call per tensor) on a list of leaf tensors."""

    def __init__(
        self,
        params: list[torch.Tensor],
        lr: float,
        weight_decay: float = 0.0,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ):
        self.params = list(params)
        self.lr, self.weight_decay, self.betas, self.eps = lr, weight_decay, betas, eps
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.steps = [torch.tensor(0.0) for _ in self.params]

    def zero_grad(self) -> None:
        """Drops the gradients (set to None, as zero_grad(set_to_none=True))."""
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step on every parameter that has a gradient."""
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        adam(
            [self.params[i] for i in live],
            [self.params[i].grad for i in live],
            [self.exp_avg[i] for i in live],
            [self.exp_avg_sq[i] for i in live],
            [],
            [self.steps[i] for i in live],
            foreach=False,
            capturable=False,
            differentiable=False,
            fused=True,
            grad_scale=None,
            found_inf=None,
            has_complex=False,
            amsgrad=False,
            beta1=self.betas[0],
            beta2=self.betas[1],
            lr=self.lr,
            weight_decay=self.weight_decay,
            eps=self.eps,
            maximize=False,
        )
