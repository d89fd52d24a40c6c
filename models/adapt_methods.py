"""The adaptation methods that fine-tune the network, with torch: `paper` and `recal+decoder`.

| method | what is fitted |
|---|---|
| `paper` | the paper's decoder fine-tuning: the last 30 % of the decoder's tensors, 20 Adam steps, cached features |
| `recal+decoder` | the recalibration (models/fits.py), then the paper's fine-tuning on the recalibrated inputs |

The other methods need no torch (models/fits.py). All take normalised inputs x (B, 6) float32 and points
y (B, 20, 3) mm; each fit returns a `fitted.TorchModule` around a models/adapters.py module.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from shapesense.models.adapters import NetworkAdapter
from shapesense.models.fitted import Recalibrated, TorchModule
from shapesense.models.light_adam import LightAdam
from shapesense.models.network import ShapeNet, shape_loss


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


def network_module(base: ShapeNet, recal: Recalibrated | None = None) -> NetworkAdapter:
    """A copy of the base network behind recal's input map and residual (none when None), as a torch module."""
    residual = None if recal is None else recal.residual
    module = NetworkAdapter(frozen_copy(base), 0 if residual is None else residual.shape[0])
    if recal is not None:
        with torch.no_grad():
            module.recal_matrix.copy_(torch.from_numpy(np.asarray(recal.matrix, np.float32)))
            module.recal_offset.copy_(torch.from_numpy(np.asarray(recal.offset, np.float32)))
            if residual is not None:
                module.residual.copy_(torch.from_numpy(np.asarray(residual, np.float32)))
    return module


def fit_torch_method(
    name: str,
    base,
    x: np.ndarray,
    y: np.ndarray,
    settings: FinetuneSettings | None = None,
    recal: Recalibrated | None = None,
    base_features: torch.Tensor | None = None,
) -> TorchModule:
    """Fits `paper` or `recal+decoder` on x (B, 6), y (B, 20, 3) mm; base: models/base_runtime.BaseRuntime
    (its torch weights are loaded here); recal: the fitted recalibration `recal+decoder` starts from.
    base_features: the base's `frozen_features` of x when already computed (cross-validation's)."""
    settings = settings or FinetuneSettings()
    net = base.torch_bundle.model
    if name == "paper":
        module = network_module(net)
        finetune_decoder(module.net, torch.from_numpy(x), torch.from_numpy(y), settings, base_features)
    elif name == "recal+decoder":
        module = network_module(net, Recalibrated(base, recal.matrix, recal.offset))  # no residual
        with torch.no_grad():
            xr = module.recalibrate(torch.from_numpy(np.asarray(x, np.float32)))
        for p in module.net.parameters():
            p.requires_grad_(True)
        finetune_decoder(module.net, xr, torch.from_numpy(np.asarray(y, np.float32)), settings)
    else:
        raise ValueError(f"adaptation method {name!r} is not fitted with torch")
    return TorchModule(module.eval())
