"""The adaptation methods: each fits a new patch's samples and returns an exportable module (models/adapters.py).

| method | what is fitted |
|---|---|
| `paper` | the paper's decoder fine-tuning: the last 30 % of the decoder's tensors, 20 Adam steps, cached features |
| `recal` | a 6 × 6 + offset input recalibration in front of the frozen base (Levenberg–Marquardt) |
| `recal+decoder` | the recalibration, then the paper's decoder fine-tuning on the recalibrated inputs |
| `recal+residual` | the recalibration, then a ridge fit of the remaining error on the base's latent and |
|   | the recalibrated inputs' quadratic terms (alpha by leave-one-out) |
| `ridge` | from scratch: ridge regression on quadratic features (alpha by leave-one-out) |
| `mlp` | from scratch: a 6-64-64-60 MLP, 150 full-batch Adam steps at lr 0.01, MSE |

All take normalised inputs x (B, 6) float32 and points y (B, 20, 3) mm. `fit_methods` fits several at once
and shares the recalibration between the methods that start from it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from shapesense.models.adapters import NetworkAdapter, QuadraticRidge, ScratchMLP, quadratic_features
from shapesense.models.light_adam import LightAdam
from shapesense.models.method_names import METHODS
from shapesense.models.network import ShapeNet, shape_loss
from shapesense.models.recalibration import fit_recalibration, ridge_loo
from torch import nn

RIDGE_ALPHAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
RESIDUAL_ALPHAS = (3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


@dataclass
class FinetuneSettings:
    """The paper's decoder fine-tuning: steps, learning rate, fraction of decoder tensors trained."""

    steps: int = 20
    lr: float = 0.003
    unfreeze_ratio: float = 0.3


def finetune_decoder(
    net: ShapeNet, x: torch.Tensor, y: torch.Tensor, settings: FinetuneSettings, features: torch.Tensor | None = None
) -> ShapeNet:
    """Fine-tunes the last decoder tensors of `net` in place on x (B, 6) normalised, y (B, 20, 3) mm.

    features: the frozen part's output for x when already computed (`frozen_features`).
    """
    from shapesense.models.meta import first_trainable_stage, trainable_names

    torch.backends.mha.set_fastpath_enabled(False)
    names = trainable_names(net, settings.unfreeze_ratio)
    start = first_trainable_stage(net, names)
    params = dict(net.named_parameters())
    for name, p in params.items():
        p.requires_grad_(name in names)
    net.eval()  # no dropout; the features are a fixed function of the frozen part
    if features is None:
        features = frozen_features(net, x, settings)  # (B, ...) computed once, not once per step
    optimiser = LightAdam([params[n] for n in names], lr=settings.lr)
    for _ in range(settings.steps):
        optimiser.zero_grad()
        loss = shape_loss(net(features, start=start), y)
        loss.backward()
        optimiser.step()
    for p in params.values():
        p.requires_grad_(True)
    return net


def frozen_features(net: ShapeNet, x: torch.Tensor, settings: FinetuneSettings) -> torch.Tensor:
    """The input of the first fine-tuned decoder stage for x (B, 6): what the frozen part computes."""
    from shapesense.models.export import InferenceForm
    from shapesense.models.meta import first_trainable_stage, trainable_names

    start = first_trainable_stage(net, trainable_names(net, settings.unfreeze_ratio))
    form = InferenceForm(net.eval())  # the same function, fewer operations
    with torch.no_grad():
        return form.decode(form.encode(x), stop=start)


def frozen_copy(base: ShapeNet) -> ShapeNet:
    """A copy of the base in eval mode with no gradients (the base itself is never modified)."""
    net = copy.deepcopy(base).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def _recalibrated(
    base: ShapeNet, x: np.ndarray, y: np.ndarray, seed: int, recal: tuple[torch.Tensor, torch.Tensor] | None = None
) -> NetworkAdapter:
    """The frozen base behind a 6 × 6 + offset recalibration: `recal` (A, b) when given, else fitted."""
    module = NetworkAdapter(frozen_copy(base))
    matrix, offset = recal if recal is not None else fit_recalibration(module.form, x, y, seed=seed)
    with torch.no_grad():
        module.recal_matrix.copy_(matrix)
        module.recal_offset.copy_(offset)
    return module


def _with_decoder(recal: NetworkAdapter, x: np.ndarray, y: np.ndarray, settings: FinetuneSettings) -> NetworkAdapter:
    """The recalibrated base with its decoder tail fine-tuned on the recalibrated inputs."""
    module = copy.deepcopy(recal)
    with torch.no_grad():
        xr = module.recalibrate(torch.from_numpy(x))
    for p in module.net.parameters():
        p.requires_grad_(True)
    finetune_decoder(module.net, xr, torch.from_numpy(y), settings)
    return module


def _with_residual(recal: NetworkAdapter, x: np.ndarray, y: np.ndarray) -> NetworkAdapter:
    """The recalibrated base plus a ridge fit of what it still gets wrong."""
    cfg = recal.net.cfg
    module = NetworkAdapter(recal.net, 1 + cfg.d_model + cfg.sensors * (cfg.sensors + 1) // 2)
    module.load_state_dict(recal.state_dict(), strict=False)
    with torch.no_grad():
        xr = module.recalibrate(torch.from_numpy(x))
        latent = module.form.encode(xr)  # (B, D), once for the features and the base's prediction
        features = module.residual_inputs(xr, latent).numpy()  # (B, F)
        remaining = y.reshape(len(y), -1) - module.form.decode(latent).reshape(len(y), -1).numpy()
    scale = features.std(axis=0)
    scale[0] = 1.0
    scale = np.where(scale < 1e-6, 1.0, scale)  # features standardised for the penalty, folded back below
    weights, _ = ridge_loo(features / scale, remaining, RESIDUAL_ALPHAS)
    with torch.no_grad():
        module.residual.copy_(torch.from_numpy((weights / scale[:, None]).astype(np.float32)))
    return module


def fit_ridge(x: np.ndarray, y: np.ndarray) -> QuadraticRidge:
    """Quadratic ridge from scratch (alpha by leave-one-out)."""
    module = QuadraticRidge(x.shape[1])
    with torch.no_grad():
        features = quadratic_features(torch.from_numpy(x)).numpy()
        weights, _ = ridge_loo(features, y.reshape(len(y), -1), RIDGE_ALPHAS)
        module.weights.copy_(torch.from_numpy(weights.astype(np.float32)))
    return module


def fit_mlp(x: np.ndarray, y: np.ndarray, steps: int = 150, lr: float = 1e-2, seed: int = 0) -> ScratchMLP:
    """A 6-64-64-60 MLP from scratch, full-batch Adam (weight decay 1e-4)."""
    return fit_mlps(x[None], y[None], np.ones((1, len(x)), bool), steps, lr, seed)[0]


def fit_mlps(
    x: np.ndarray, y: np.ndarray, masks: np.ndarray, steps: int = 150, lr: float = 1e-2, seed: int = 0
) -> list[ScratchMLP]:
    """M independent MLPs trained side by side (one Adam over stacked weights: the same as M separate runs).

    x (M, B, 6), y (M, B, 20, 3), masks (M, B) bool: the samples each model trains on (e.g. K folds at once).
    """
    torch.manual_seed(seed)
    masks_t = torch.from_numpy(np.asarray(masks, np.float32))  # (M, B)
    modules = []
    for m in range(len(x)):
        module = ScratchMLP(x.shape[2])
        chosen = y[m][np.asarray(masks[m], bool)]
        module.mean.copy_(torch.from_numpy(chosen.mean(axis=0)))
        module.scale.fill_(float(max((chosen - chosen.mean(axis=0)).std(), 1e-3)))
        modules.append(module)
    linears = [[mod.layers[i] for mod in modules] for i in (0, 2, 4)]
    weights = [torch.stack([lin.weight.T for lin in layer]).detach().requires_grad_(True) for layer in linears]
    biases = [torch.stack([lin.bias for lin in layer]).unsqueeze(1).detach().requires_grad_(True) for layer in linears]
    mean = torch.stack([mod.mean for mod in modules]).view(len(modules), 1, -1)  # (M, 1, 60)
    scale = torch.stack([mod.scale for mod in modules]).view(len(modules), 1, 1)
    xt = torch.from_numpy(np.asarray(x, np.float32))
    yt = torch.from_numpy(np.asarray(y, np.float32)).flatten(2)  # (M, B, 60)
    counts = masks_t.sum(dim=1).clamp(min=1.0)  # (M,)
    optimiser = LightAdam([*weights, *biases], lr=lr, weight_decay=1e-4)
    for _ in range(steps):
        optimiser.zero_grad()
        h = torch.nn.functional.gelu(torch.baddbmm(biases[0], xt, weights[0]))  # (M, B, H)
        h = torch.nn.functional.gelu(torch.baddbmm(biases[1], h, weights[1]))
        pred = torch.baddbmm(biases[2], h, weights[2]) * scale + mean  # (M, B, 60)
        # plain MSE: the paper's curvature term made these MLPs no better on held-out data and cost a third
        mse = (((pred - yt) ** 2).mean(dim=2) * masks_t).sum(dim=1) / counts  # (M,)
        mse.sum().backward()
        optimiser.step()
    with torch.no_grad():
        for m, mod in enumerate(modules):
            for layer, w, b in zip((0, 2, 4), weights, biases, strict=True):
                mod.layers[layer].weight.copy_(w[m].T)
                mod.layers[layer].bias.copy_(b[m, 0])
    return [mod.eval() for mod in modules]


def fit_methods(
    names: list[str] | tuple[str, ...],
    base: ShapeNet,
    x: np.ndarray,
    y: np.ndarray,
    settings: FinetuneSettings | None = None,
    seed: int = 0,
    recal: tuple[torch.Tensor, torch.Tensor] | None = None,
    mlp: ScratchMLP | None = None,
    base_features: torch.Tensor | None = None,
) -> dict[str, nn.Module]:
    """Fits each named method on x (B, 6), y (B, 20, 3); the recalibration is fitted once and shared.

    recal (A, b), mlp and base_features (the base's `frozen_features` of x), when given, are used as
    already computed for these samples (cross-validation computes them for all folds at once).
    """
    settings = settings or FinetuneSettings()
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown adaptation method {unknown[0]!r}: choose from {', '.join(METHODS)} or auto")
    fitted: dict[str, nn.Module] = {}
    recalibrated = _recalibrated(base, x, y, seed, recal) if any(n.startswith("recal") for n in names) else None
    for name in names:
        if name == "paper":
            module = NetworkAdapter(frozen_copy(base))
            finetune_decoder(module.net, torch.from_numpy(x), torch.from_numpy(y), settings, base_features)
        elif name == "recal":
            module = recalibrated
        elif name == "recal+decoder":
            module = _with_decoder(recalibrated, x, y, settings)
        elif name == "recal+residual":
            module = _with_residual(recalibrated, x, y)
        elif name == "ridge":
            module = fit_ridge(x, y)
        elif name == "mlp":
            module = mlp if mlp is not None else fit_mlp(x, y, seed=seed)
        else:  # a name added to METHODS without its fit here
            raise ValueError(f"adaptation method {name!r} has no fit in adapt_methods.fit_methods")
        fitted[name] = module.eval()
    return fitted


def predict(module: nn.Module, x: np.ndarray) -> np.ndarray:
    """Points (B, 20, 3) mm of a fitted method on normalised inputs (B, 6), with torch."""
    with torch.no_grad():
        return module(torch.from_numpy(np.asarray(x, np.float32))).numpy()
