"""Input recalibration through a frozen network, fitted by Levenberg–Marquardt, and ridge fits with LOO alpha.

The recalibration x' = A x + b (A 6 × 6, b 6: 42 parameters, identity at start) is what a new patch's gains,
cross-talk and bridge offsets change. With the network frozen, the residuals are a smooth function of the 42
parameters, so Gauss–Newton steps converge in about ten iterations where plain Adam needs hundreds: the
network's Jacobian with respect to its 6 inputs comes from forward differences (one batched forward of 6
perturbed inputs per sample) and the parameters' Jacobian follows from it (∂out/∂A_ij = ∂out/∂x'_i · x_j).
numpy only: the network is any function of (B, 6) arrays, the base's ONNX graph in onnxruntime
(models/base_runtime.py) or a torch module wrapped as one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

Net = Callable[[np.ndarray], np.ndarray]  # normalised strains (B, 6) float32 -> points (B, 20, 3) mm


FD_STEP = 1e-2  # forward-difference step in normalised input units (readings span about ±3)
SMALL_GAIN = 1e-3  # an iteration lowering the cost by less than this share: the subsample phase ends, then the fit


def input_jacobian(net: Net, x: np.ndarray, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Outputs (B, 60) and their Jacobian with respect to the inputs (B, 60, 6) at x (B, 6), by forward
    differences: one batched forward of 7 B inputs (6 B when `out`, net(x) as (B, 60), is already known).
    The 1e-2 step keeps float32 rounding near 1e-5 and the truncation error near 1 %, which changes how fast
    Gauss–Newton converges, not where: every step is accepted only if the exact cost falls."""
    x = np.asarray(x, np.float32)
    channels = x.shape[1]
    steps = (np.eye(channels, dtype=np.float32) * FD_STEP)[:, None, :]  # (6, 1, 6)
    if out is None:
        batch = np.concatenate([x[None], x[None] + steps]).reshape(-1, channels)  # (7 B, 6)
        both = np.asarray(net(batch)).reshape(channels + 1, len(x), -1)  # (7, B, 60)
        out, moved = both[0], both[1:]
    else:
        moved = np.asarray(net((x[None] + steps).reshape(-1, channels))).reshape(channels, len(x), -1)  # (6, B, 60)
    return out, ((moved - out) / FD_STEP).transpose(1, 2, 0)


class RecalibrationFit(NamedTuple):
    """A fitted recalibration and what its last iterations computed through the network."""

    matrix: np.ndarray  # A (6, 6) float32
    offset: np.ndarray  # b (6,) float32
    kept: np.ndarray  # (K,) the indices of the samples the fit ran on (all of them up to `cost_samples`)
    outputs: np.ndarray  # (K, 60) net(A x + b) of those samples
    jacobian: np.ndarray | None  # (K, 60, 6) the input Jacobian of the last full-sample iteration, if it switched


def fit_recalibration(net: Net, x: np.ndarray, y: np.ndarray, **settings) -> tuple[np.ndarray, np.ndarray]:
    """(A (6, 6), b (6,)) float32 minimising the squared point error of net(A x + b) against y (see
    recalibration_fit for x, y and the settings)."""
    fit = recalibration_fit(net, x, y, **settings)
    return fit.matrix, fit.offset


def recalibration_fit(
    net: Net,
    x: np.ndarray,
    y: np.ndarray,
    iterations: int = 10,
    jacobian_samples: int = 160,
    seed: int = 0,
    start: tuple[np.ndarray, np.ndarray] | None = None,
    cost_samples: int = 1024,
    diagonal: bool = False,
    full_iterations: int = 2,
) -> RecalibrationFit:
    """The recalibration minimising the squared point error of net(A x + b) against y; x (B, 6),
    y (B, 20, 3). diagonal: A stays diagonal (a gain and an offset per channel, 12 parameters: the
    per-channel baseline).

    Starts from `start`, else from the identity or, when it fits better, the identity with the inputs' mean
    removed (an untared patch's bridge offsets). 42 parameters need far fewer samples than a few hundred
    to be determined, so the fit runs on up to `cost_samples` of them (a seeded draw). Far from the
    optimum, each iteration's Gauss–Newton matrix comes from `jacobian_samples` of those, drawn afresh (its
    Jacobian reuses the outputs of the last cost evaluation: 6 forwards per sample, not 7); once such a
    step fails to lower the cost or gains less than 0.1 % (near the optimum a subsample's gradient is
    mostly its own noise), up to `full_iterations` iterations use every sample's Jacobian, their damping
    set by how well the quadratic model predicted the last gain (Nielsen's rule), and the last one's
    Jacobian is returned. A fit on no more than `jacobian_samples` samples runs every iteration on all of
    them (up to `iterations`, the damping a third after each accepted step) and returns no Jacobian.
    """
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.permutation(len(x))[:cost_samples])
    xs = np.asarray(x, np.float32)[keep]
    ys = np.asarray(y, np.float32)[keep].reshape(len(keep), -1)  # (B, 60)
    channels = xs.shape[1]

    def evaluate(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
        """Mean squared error and the outputs (B, 60) at (A, b)."""
        out = np.asarray(net(recalibrated(xs, a, b))).reshape(len(xs), -1)
        return float(((out - ys) ** 2).mean()), out

    if start is not None:
        a, b = (np.array(v, np.float32) for v in start)
        current, outputs = evaluate(a, b)
    else:
        a = np.eye(channels, dtype=np.float32)
        offsets = (np.zeros(channels, np.float32), -xs.mean(axis=0))
        b, current, outputs = min(((o, *evaluate(a, o)) for o in offsets), key=lambda s: s[1])
    free = diagonal_parameters(channels) if diagonal else None
    full = jacobian_samples >= len(xs)  # a few samples: every iteration on all of them
    switched = False  # whether the fit went over from subsamples to every sample
    damping, full_left, jacobian = 1e-2, iterations if full else full_iterations, None
    for _ in range(iterations):
        if full and full_left == 0:
            break
        pick = np.arange(len(xs)) if full else rng.permutation(len(xs))[:jacobian_samples]
        out, jac = input_jacobian(net, recalibrated(xs[pick], a, b), outputs[pick])  # (K, 60), (K, 60, 6)
        hessian, gradient = normal_equations(jac, out - ys[pick], xs[pick])
        if full:
            jacobian, full_left = jac, full_left - 1
        gain = 0.0
        for _ in range(8 if full else 1):
            a2, b2 = damped_step(a, b, hessian, gradient, damping, free)
            trial, trial_outputs = evaluate(a2, b2)
            if trial < current:
                step = np.concatenate([a2 - a, (b2 - b)[:, None]], axis=1).reshape(-1).astype(np.float64)
                predicted = -(2 * gradient @ step + step @ hessian @ step) / out.size  # of the mean squared error
                ratio = (current - trial) / max(predicted, 1e-30)
                shrink = max(1 / 3, 1 - (2 * ratio - 1) ** 3) if switched else 1 / 3
                damping = max(damping * shrink, 1e-7)
                gain = (current - trial) / current
                a, b, current, outputs = a2, b2, trial, trial_outputs
                break
            damping *= 4
        if gain < SMALL_GAIN:
            if full:
                break
            full = switched = True
    return RecalibrationFit(a, b, keep, outputs, jacobian if switched else None)


def recalibrated(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x' = A x + b for inputs (B, 6): (B, 6) float32."""
    return (np.asarray(x, np.float32) @ np.asarray(a, np.float32).T + np.asarray(b, np.float32)).astype(np.float32)


def parameter_jacobian(jac: np.ndarray, x: np.ndarray) -> np.ndarray:
    """∂out/∂(A, b) (K, 60, 42) from ∂out/∂x' (K, 60, 6) at inputs x (K, 6): row i of A, then b_i."""
    augmented = np.concatenate([x, np.ones((len(x), 1), x.dtype)], axis=1)  # (K, 7)
    return (jac[..., None] * augmented[:, None, None, :]).reshape(len(x), jac.shape[1], -1)


def normal_equations(jac: np.ndarray, residual: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Newton matrix (42, 42) and gradient (42,) in float64 from the input Jacobian (K, 60, 6) and
    residuals (K, 60) at inputs x (K, 6)."""
    jp = parameter_jacobian(np.asarray(jac, np.float64), np.asarray(x, np.float64)).reshape(-1, jac.shape[2] * 7)
    return jp.T @ jp, jp.T @ np.asarray(residual, np.float64).reshape(-1)


def diagonal_parameters(channels: int) -> np.ndarray:
    """The indices of A's diagonal and of b among the 42 parameters (row i of A, then b_i: see
    parameter_jacobian)."""
    return np.array([i * (channels + 1) + j for i in range(channels) for j in (i, channels)])


def damped_step(
    a: np.ndarray,
    b: np.ndarray,
    hessian: np.ndarray,
    gradient: np.ndarray,
    damping: float,
    free: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One Levenberg–Marquardt step from (A, b); free: the indices of the parameters it may move (all when None)."""
    channels = a.shape[0]
    damped = hessian + damping * np.diag(np.diag(hessian) + 1e-9)
    if free is None:
        step = np.linalg.solve(damped, -gradient)
    else:
        step = np.zeros_like(gradient)
        step[free] = np.linalg.solve(damped[np.ix_(free, free)], -gradient[free])
    step = step.astype(np.float32).reshape(channels, channels + 1)
    return a + step[:, :channels], b + step[:, channels]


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
