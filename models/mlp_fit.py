"""The `mlp` method's fit in numpy: M independent 6-64-64-60 GELU MLPs trained side by side, full batch.

Forward and backward passes are written out (three layers, GELU's derivative Φ(z) + z φ(z)); the
optimiser is Adam as torch.optim.Adam computes it, with weight decay added to the gradient (L2, not AdamW).
Initial weights and biases are drawn as torch's nn.Linear draws them, uniform in ±1/√fan_in. The loss is
the plain MSE of the 60 coordinates (the paper's curvature term made these MLPs no better on held-out
data and cost a third). Stacking M models (K folds and the all-sample fit) makes one batched product per
layer instead of M.
"""

from __future__ import annotations

import math

import numpy as np
from shapesense.models.fitted import ERF_COEFFICIENTS, MLP
from threadpoolctl import threadpool_limits

HIDDEN = 64
STEPS, LR, WEIGHT_DECAY = 150, 1e-2, 1e-4
BETAS, EPS = (0.9, 0.999), 1e-8


def _gelu_and_slope(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GELU(z) = z Φ(z) and its derivative Φ(z) + z φ(z) at z, with one exponential for both (erf by
    Abramowitz & Stegun 7.1.26, as models/fitted.py `erf`; in place where it can: this is most of a step)."""
    a1, a2, a3, a4, a5, p = ERF_COEFFICIENTS
    e = z * z
    e *= -0.5
    np.exp(e, out=e)  # exp(-z²/2): φ's and erf(z/√2)'s exponential
    t = np.abs(z)
    t *= p / math.sqrt(2.0)
    t += 1.0
    np.reciprocal(t, out=t)
    cdf = a5 * t
    for a in (a4, a3, a2, a1):
        cdf += a
        cdf *= t
    cdf *= e  # 1 − erf(|z|/√2)
    np.subtract(1.0, cdf, out=cdf)
    np.copysign(cdf, z, out=cdf)  # erf(z/√2)
    cdf += 1.0
    cdf *= 0.5  # Φ(z)
    slope = z * e
    slope *= 1.0 / math.sqrt(2.0 * math.pi)
    slope += cdf
    return z * cdf, slope


def initial_parameters(models: int, sensors: int, outputs: int, seed: int) -> list[np.ndarray]:
    """[W1, c1, W2, c2, W3, c3] for M models, W (M, in, out) and c (M, 1, out), uniform in ±1/√fan_in."""
    rng = np.random.default_rng(seed)
    params = []
    for fan_in, fan_out in [(sensors, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, outputs)]:
        bound = 1.0 / math.sqrt(fan_in)
        params.append(rng.uniform(-bound, bound, (models, fan_in, fan_out)).astype(np.float32))
        params.append(rng.uniform(-bound, bound, (models, 1, fan_out)).astype(np.float32))
    return params


def fit_mlp(x: np.ndarray, y: np.ndarray, steps: int = STEPS, lr: float = LR, seed: int = 0) -> MLP:
    """A 6-64-64-60 MLP from scratch on x (B, 6), y (B, 20, 3): full-batch Adam, weight decay 1e-4."""
    return fit_mlps(x[None], y[None], np.ones((1, len(x)), bool), steps, lr, seed)[0]


def fit_mlps(
    x: np.ndarray, y: np.ndarray, masks: np.ndarray, steps: int = STEPS, lr: float = LR, seed: int = 0
) -> list[MLP]:
    """M independent MLPs trained side by side (the same as M separate runs).

    x (M, B, 6), y (M, B, 20, 3), masks (M, B) bool: the samples each model trains on (e.g. K folds at once).
    """
    with threadpool_limits(limits=1, user_api="blas"):  # (B, 64) products: one thread is faster, and
        return _fit_mlps(np.asarray(x, np.float32), y, masks, steps, lr, seed)  # leaves a core to onnxruntime


def _fit_mlps(x: np.ndarray, y: np.ndarray, masks: np.ndarray, steps: int, lr: float, seed: int) -> list[MLP]:
    models, batch, sensors = x.shape
    target = np.asarray(y, np.float32).reshape(models, batch, -1)  # (M, B, 60)
    outputs = target.shape[2]
    weight = np.asarray(masks, np.float32)  # (M, B)
    counts = np.maximum(weight.sum(axis=1), 1.0)  # (M,)
    means, scales = [], []
    for m in range(models):
        chosen = target[m][np.asarray(masks[m], bool)]  # (b, 60)
        means.append(chosen.mean(axis=0))
        scales.append(max(float((chosen - chosen.mean(axis=0)).std()), 1e-3))
    mean = np.stack(means)[:, None, :]  # (M, 1, 60)
    scale = np.asarray(scales, np.float32)[:, None, None]  # (M, 1, 1)
    params = initial_parameters(models, sensors, outputs, seed)
    first, second = [np.zeros_like(p) for p in params], [np.zeros_like(p) for p in params]
    # d(mean over the 60 coordinates, then over each model's own samples) / d(prediction): (M, B, 1)
    per_sample = (weight / counts[:, None])[:, :, None] * (2.0 / outputs)
    for step in range(1, steps + 1):
        w1, c1, w2, c2, w3, c3 = params
        h1, s1 = _gelu_and_slope(x @ w1 + c1)  # (M, B, H)
        h2, s2 = _gelu_and_slope(h1 @ w2 + c2)
        prediction = (h2 @ w3 + c3) * scale + mean  # (M, B, 60)
        g3 = (prediction - target) * per_sample * scale  # (M, B, 60): d loss / d (h2 w3 + c3)
        g2 = (g3 @ w3.transpose(0, 2, 1)) * s2  # (M, B, H)
        g1 = (g2 @ w2.transpose(0, 2, 1)) * s1
        grads = [
            x.transpose(0, 2, 1) @ g1, g1.sum(axis=1, keepdims=True),
            h1.transpose(0, 2, 1) @ g2, g2.sum(axis=1, keepdims=True),
            h2.transpose(0, 2, 1) @ g3, g3.sum(axis=1, keepdims=True),
        ]  # fmt: skip
        correction1, correction2 = 1.0 - BETAS[0] ** step, 1.0 - BETAS[1] ** step
        for p, g, m1, m2 in zip(params, grads, first, second, strict=True):
            g = g + WEIGHT_DECAY * p
            m1 *= BETAS[0]
            m1 += (1.0 - BETAS[0]) * g
            m2 *= BETAS[1]
            m2 += (1.0 - BETAS[1]) * g * g
            p -= (lr / correction1) * m1 / (np.sqrt(m2) / math.sqrt(correction2) + EPS)
    w1, c1, w2, c2, w3, c3 = params
    return [
        MLP([w1[m], w2[m], w3[m]], [c1[m, 0], c2[m, 0], c3[m, 0]], mean[m, 0].reshape(-1, 3), float(scale[m, 0, 0]))
        for m in range(models)
    ]
