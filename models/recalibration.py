"""Input recalibration through a frozen network, fitted by Levenberg–Marquardt, and ridge fits with LOO alpha.

The recalibration x' = A x + b (A 6 × 6, b 6: 42 parameters, identity at start) is what a new patch's gains,
cross-talk and bridge offsets change. With the network frozen, the residuals are a smooth function of the 42
parameters, so Gauss–Newton steps converge in about ten iterations where plain Adam needs hundreds: the
network's Jacobian with respect to its 6 inputs comes from forward differences (one batched forward of 6
perturbed inputs per sample) and the parameters' Jacobian follows from it (∂out/∂A_ij = ∂out/∂x'_i · x_j).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch.func import jvp, vmap

Net = Callable[[torch.Tensor], torch.Tensor]  # (B, 6) -> (B, 20, 3)


FD_STEP = 1e-2  # forward-difference step in normalised input units (readings span about ±3)


def input_jacobian(net: Net, x: torch.Tensor, out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Outputs (B, 60) and their Jacobian with respect to the inputs (B, 60, 6) at x (B, 6), by forward
    differences: one batched forward of 7 B inputs (6 B when `out`, net(x) as (B, 60), is already known),
    half the cost of 6 forward-mode products. The 1e-2 step keeps float32 rounding near 1e-5 and the
    truncation error near 1 %, which changes how fast Gauss–Newton converges, not where: every step is
    accepted only if the exact cost falls."""
    channels = x.shape[1]
    steps = (torch.eye(channels, dtype=x.dtype) * FD_STEP).unsqueeze(1)  # (6, 1, 6)
    if out is None:
        batch = torch.cat([x.unsqueeze(0), x.unsqueeze(0) + steps]).reshape(-1, channels)  # (7 B, 6)
        both = net(batch).reshape(channels + 1, len(x), -1)  # (7, B, 60)
        out, moved = both[0], both[1:]
    else:
        moved = net((x.unsqueeze(0) + steps).reshape(-1, channels)).reshape(channels, len(x), -1)  # (6, B, 60)
    return out, ((moved - out) / FD_STEP).permute(1, 2, 0)


def input_jacobian_exact(net: Net, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """As input_jacobian, by 6 batched forward-mode products (tests compare the two)."""
    basis = torch.eye(x.shape[1], dtype=x.dtype)

    def along(direction: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return jvp(lambda z: net(z).reshape(len(z), -1), (x,), (direction.expand_as(x),))

    outputs, tangents = vmap(along)(basis)  # (6, B, 60) each
    return outputs[0], tangents.permute(1, 2, 0)


def fit_recalibration(
    net: Net,
    x: np.ndarray,
    y: np.ndarray,
    iterations: int = 10,
    jacobian_samples: int = 160,
    seed: int = 0,
    start: tuple[torch.Tensor, torch.Tensor] | None = None,
    cost_samples: int = 1024,
    diagonal: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(A (6, 6), b (6,)) minimising the squared point error of net(A x + b) against y; x (B, 6), y (B, 20, 3).
    diagonal: A stays diagonal (a gain and an offset per channel, 12 parameters: the per-channel baseline).

    Starts from `start`, else from the identity or, when it fits better, the identity with the inputs' mean
    removed (an untared patch's bridge offsets). 42 parameters need far fewer samples than a few hundred
    to be determined, so the fit runs on up to `cost_samples` of them (a seeded draw), and each
    iteration's Gauss–Newton matrix on `jacobian_samples` of those, drawn afresh (its Jacobian reuses the
    outputs of the last cost evaluation: 6 forwards per sample, not 7); it stops when an iteration gains
    less than 0.1 %.
    """
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.permutation(len(x))[:cost_samples])
    xt, yt = torch.from_numpy(np.asarray(x, np.float32)[keep]), torch.from_numpy(np.asarray(y, np.float32)[keep])
    yt = yt.reshape(len(yt), -1)  # (B, 60)
    channels = xt.shape[1]

    def evaluate(a: torch.Tensor, b: torch.Tensor) -> tuple[float, torch.Tensor]:
        """Mean squared error and the outputs (B, 60) at (A, b)."""
        with torch.no_grad():
            out = net(xt @ a.T + b).reshape(len(xt), -1)
        return float(((out - yt) ** 2).mean()), out

    if start is not None:
        a, b = start[0].clone(), start[1].clone()
        current, outputs = evaluate(a, b)
    else:
        a = torch.eye(channels)
        starts = [(offset, *evaluate(a, offset)) for offset in (torch.zeros(channels), -xt.mean(dim=0))]
        b, current, outputs = min(starts, key=lambda s: s[1])
    free = diagonal_parameters(channels) if diagonal else None
    damping = 1e-2
    for _ in range(iterations):
        pick = rng.permutation(len(xt))[:jacobian_samples]
        with torch.no_grad():
            out, jac = input_jacobian(net, xt[pick] @ a.T + b, outputs[pick])  # (K, 60), (K, 60, 6)
        hessian, gradient = normal_equations(jac, out - yt[pick], xt[pick])
        improved = False
        for _ in range(8):
            a2, b2 = damped_step(a, b, hessian, gradient, damping, free)
            trial, trial_outputs = evaluate(a2, b2)
            if trial < current:
                improvement = (current - trial) / current
                a, b, current, outputs, improved = a2, b2, trial, trial_outputs, True
                damping = max(damping / 3, 1e-7)
                break
            damping *= 4
        if not improved or improvement < 1e-3:
            break
    return a, b


def parameter_jacobian(jac: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """∂out/∂(A, b) (K, 60, 42) from ∂out/∂x' (K, 60, 6) at inputs x (K, 6): row i of A, then b_i."""
    augmented = torch.cat([x, torch.ones(len(x), 1)], dim=1)  # (K, 7)
    return (jac.unsqueeze(-1) * augmented[:, None, None, :]).reshape(len(x), jac.shape[1], -1)


def normal_equations(jac: torch.Tensor, residual: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss–Newton matrix (42, 42) and gradient (42,) in float64 from the input Jacobian and residuals (K, 60)."""
    jp = parameter_jacobian(jac, x)
    return torch.einsum("bkp,bkq->pq", jp, jp).double(), torch.einsum("bkp,bk->p", jp, residual).double()


def diagonal_parameters(channels: int) -> torch.Tensor:
    """The indices of A's diagonal and of b among the 42 parameters (row i of A, then b_i: see
    parameter_jacobian)."""
    return torch.tensor([i * (channels + 1) + j for i in range(channels) for j in (i, channels)])


def damped_step(
    a: torch.Tensor,
    b: torch.Tensor,
    hessian: torch.Tensor,
    gradient: torch.Tensor,
    damping: float,
    free: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One Levenberg–Marquardt step from (A, b); free: the indices of the parameters it may move (all when None)."""
    channels = a.shape[0]
    damped = hessian + damping * torch.diag(torch.diag(hessian) + 1e-9)
    if free is None:
        step = torch.linalg.solve(damped, -gradient)
    else:
        step = torch.zeros_like(gradient)
        step[free] = torch.linalg.solve(damped[free][:, free], -gradient[free])
    step = step.float().reshape(channels, channels + 1)
    return a + step[:, :channels], b + step[:, channels]


def input_gradients(net: Net, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per sample J_iᵀ r_i (B, 6): the input gradient of ½|net(x_i) − target_i|², one backward pass for all."""
    xr = x.detach().clone().requires_grad_(True)
    out = net(xr).reshape(len(x), -1)
    residual = (out - target.reshape(len(x), -1)).detach()
    (gradient,) = torch.autograd.grad((out * residual).sum(), xr)
    return gradient


def parameter_gradient(input_grad: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Gradient (42,) float64 for (A, b) from per-sample input gradients (K, 6) at inputs x (K, 6)."""
    augmented = torch.cat([x, torch.ones(len(x), 1)], dim=1)  # (K, 7)
    return torch.einsum("bi,bj->ij", input_grad, augmented).reshape(-1).double()


def ridge_loo(features: np.ndarray, target: np.ndarray, alphas: tuple[float, ...]) -> tuple[np.ndarray, float]:
    """Ridge weights (F, T) of target (B, T) on features (B, F) (column 0 the unpenalised intercept).

    The penalty alpha · B · I is chosen among `alphas` by the closed-form leave-one-out error.
    """
    f = np.asarray(features, np.float64)
    t = np.asarray(target, np.float64)
    gram, cross = f.T @ f, f.T @ t
    best = (np.inf, alphas[0], None)
    for alpha in alphas:
        penalty = alpha * len(f) * np.eye(f.shape[1])
        penalty[0, 0] = 0.0
        inverse = np.linalg.inv(gram + penalty)
        weights = inverse @ cross
        leverage = ((f @ inverse) * f).sum(axis=1)  # (B,) diag of the hat matrix
        loo = (t - f @ weights) / np.maximum(1.0 - leverage, 1e-6)[:, None]
        error = float((loo**2).mean())
        if error < best[0]:
            best = (error, alpha, weights)
    return best[2], best[1]
