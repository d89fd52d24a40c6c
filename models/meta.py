"""Meta-learning on virtual tasks (the paper's Algorithm 1) and the decoder fine-tuning it prepares for.

Virtual task: the current batch's normalised strains, augmented as the paper says (per-channel scale
0.8–1.2, offset 0–0.4, sensor-correlated noise with correlation 0.7–1.0 at level 0.05–0.15), with the
batch's labels. Inner loop: Adam steps on a clone. Outer update: the average of the tasks' meta-gradients.

Two inner loops (measured against each other in models/MODEL.md):
- "decoder" (default): the inner loop trains exactly what adaptation trains (the unfreeze-ratio subset of
  the decoder) on features computed once per task; the meta-gradient is differentiated through the inner
  steps (second order) into every parameter, encoder included (ANIL, Raghu et al. 2020). vmap over tasks.
- "full": Algorithm 1 read literally: every parameter is cloned and stepped; first-order meta-gradients.
- "recal": the inner loop trains what the product's recalibration methods adapt: a 6 × 6 + offset input
  recalibration (identity at start) and the same decoder subset, through the whole network (the
  recalibration sits in front of the encoder, so nothing can be cached); second order, vmapped.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from shapesense.models.network import ShapeNet, shape_loss
from torch.func import functional_call, grad, vmap


@dataclass
class MetaConfig:
    """Meta-learning settings; defaults are the paper's (25 tasks × 15 steps every 5 batches)."""

    tasks: int = 25
    inner_steps: int = 15
    inner_lr: float = 0.003
    every: int = 5
    task_samples: int = 32  # samples of the batch each virtual task uses
    inner: str = "decoder"  # "decoder" (second order, vmapped), "full" (first order, all) or "recal"
    unfreeze_ratio: float = 0.3
    scale: tuple[float, float] = (0.8, 1.2)
    offset: tuple[float, float] = (0.0, 0.4)
    correlation: tuple[float, float] = (0.7, 1.0)
    noise: tuple[float, float] = (0.05, 0.15)

    def to_dict(self) -> dict:
        """Plain values for checkpoints."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def trainable_names(model: ShapeNet, ratio: float) -> list[str]:
    """The decoder parameters fine-tuned at an unfreeze ratio: the last max(1, int(ratio·n)) of its n tensors."""
    order = model.decoder_parameter_order()
    count = max(1, int(ratio * len(order) + 1e-9))
    return order[-count:]


def first_trainable_stage(model: ShapeNet, names: list[str]) -> int:
    """The decoder stage whose input can be cached: everything before it is frozen."""
    return min(model.stage_of(n) for n in names)


def virtual_tasks(x: torch.Tensor, y: torch.Tensor, cfg: MetaConfig, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Augmented copies of a batch: x (B, S), y (B, N, 3) -> X (T, K, S), Y (T, K, N, 3)."""
    t, k, s = cfg.tasks, min(cfg.task_samples, len(x)), x.shape[1]

    def uniform(lo_hi: tuple[float, float], *shape: int) -> torch.Tensor:
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * torch.rand(*shape, generator=gen)

    pick = torch.stack([torch.randperm(len(x), generator=gen)[:k] for _ in range(t)])  # (T, K)
    xs, ys = x[pick], y[pick]
    scale = uniform(cfg.scale, t, 1, s)
    sign = torch.where(torch.rand(t, 1, s, generator=gen) < 0.5, -1.0, 1.0)
    offset = sign * uniform(cfg.offset, t, 1, s)
    rho = uniform(cfg.correlation, t, 1, 1)
    level = uniform(cfg.noise, t, 1, 1)
    common = torch.randn(t, k, 1, generator=gen)
    own = torch.randn(t, k, s, generator=gen)
    noise = level * (rho.sqrt() * common + (1 - rho).sqrt() * own)  # sensor-correlated noise
    return xs * scale + offset + noise, ys


def adam_steps(loss_fn, params: dict[str, torch.Tensor], steps: int, lr: float) -> dict[str, torch.Tensor]:
    """Functional Adam (β 0.9/0.999), usable inside vmap and grad.

    The second-moment denominator is held constant for the meta-gradient (detached): differentiating
    g / sqrt(v) near g = 0 gives huge, useless second-order terms that made training diverge.
    """
    m = {k: torch.zeros_like(v) for k, v in params.items()}
    v2 = {k: torch.zeros_like(v) for k, v in params.items()}
    for step in range(1, steps + 1):
        g = grad(loss_fn)(params)
        m = {k: 0.9 * m[k] + 0.1 * g[k] for k in params}
        v2 = {k: 0.999 * v2[k] + 0.001 * g[k] ** 2 for k in params}
        params = {
            k: params[k] - lr * (m[k] / (1 - 0.9**step)) / ((v2[k].detach() / (1 - 0.999**step) + 1e-16).sqrt() + 1e-8)
            for k in params
        }
    return params


def meta_gradients(model: ShapeNet, x: torch.Tensor, y: torch.Tensor, cfg: MetaConfig, gen: torch.Generator):
    """Averaged meta-gradients for every parameter from cfg.tasks virtual tasks of one batch; and the task loss."""
    xs, ys = virtual_tasks(x, y, cfg, gen)
    params = {k: v.detach() for k, v in model.named_parameters()}
    buffers = dict(model.named_buffers())
    if cfg.inner == "full":
        return _first_order_full(model, params, buffers, xs, ys, cfg)
    if cfg.inner == "recal":
        return _recal_inner(model, params, buffers, xs, ys, cfg)
    names = trainable_names(model, cfg.unfreeze_ratio)
    start = first_trainable_stage(model, names)

    def task_loss(p: dict, features: torch.Tensor, yt: torch.Tensor) -> torch.Tensor:
        frozen = {k: v for k, v in {**p, **buffers}.items() if k not in names}

        def head_loss(head: dict) -> torch.Tensor:
            pred = functional_call(model, {**frozen, **head}, (features,), {"start": start})
            return shape_loss(pred, yt)

        adapted = adam_steps(head_loss, {k: p[k] for k in names}, cfg.inner_steps, cfg.inner_lr)
        return head_loss(adapted)

    def mean_task_loss(p: dict) -> tuple[torch.Tensor, torch.Tensor]:
        # the frozen part runs once for all tasks (outside vmap); it depends on p, so the encoder gets gradients
        features = functional_call(model, {**p, **buffers}, (xs.flatten(0, 1),), {"stop": start})
        features = features.unflatten(0, xs.shape[:2])  # (T, K, ...)
        losses = vmap(task_loss, in_dims=(None, 0, 0))(p, features, ys)
        return losses.mean(), losses.detach().mean()

    grads, loss = grad(mean_task_loss, has_aux=True)(params)
    return grads, float(loss)


def _first_order_full(model, params, buffers, xs, ys, cfg):
    """Algorithm 1 literally: clone all parameters per task, Adam inner steps, first-order meta-gradients."""

    def task_grad(xt: torch.Tensor, yt: torch.Tensor):
        def loss(p: dict) -> torch.Tensor:
            return shape_loss(functional_call(model, {**p, **buffers}, (xt,)), yt)

        adapted = adam_steps(loss, params, cfg.inner_steps, cfg.inner_lr)
        adapted = {k: v.detach() for k, v in adapted.items()}
        return grad(loss)(adapted), loss(adapted)

    grads, losses = vmap(task_grad)(xs, ys)
    return {k: g.mean(0) for k, g in grads.items()}, float(losses.mean())


def _recal_inner(model, params, buffers, xs, ys, cfg):
    """Inner loop on a recalibration (A, b from the identity) plus the decoder subset; second-order meta-gradients."""
    from shapesense.models.export import InferenceForm

    names = trainable_names(model, cfg.unfreeze_ratio)
    channels = xs.shape[-1]
    form = InferenceForm(model)  # the same function without the fused attention kernel (no double backward)
    if not form.one_token:
        raise ValueError("the recal inner loop needs the one-token encoder (ModelConfig.sensor_tokens=False)")

    def task_loss(p: dict, xt: torch.Tensor, yt: torch.Tensor) -> torch.Tensor:
        frozen = {k: v for k, v in {**p, **buffers}.items() if k not in names}

        def adapted_loss(q: dict) -> torch.Tensor:
            inputs = xt @ q["recal.matrix"].T + q["recal.offset"]  # (K, S): the recalibrated readings
            tail = {k: v for k, v in q.items() if not k.startswith("recal.")}
            weights = {f"model.{k}": v for k, v in {**frozen, **tail}.items()}
            return shape_loss(functional_call(form, weights, (inputs,)), yt)

        start = {k: p[k] for k in names}
        start["recal.matrix"] = torch.eye(channels, dtype=xt.dtype)
        start["recal.offset"] = torch.zeros(channels, dtype=xt.dtype)
        adapted = adam_steps(adapted_loss, start, cfg.inner_steps, cfg.inner_lr)
        return adapted_loss(adapted)

    def mean_task_loss(p: dict) -> tuple[torch.Tensor, torch.Tensor]:
        losses = vmap(task_loss, in_dims=(None, 0, 0))(p, xs, ys)
        return losses.mean(), losses.detach().mean()

    grads, loss = grad(mean_task_loss, has_aux=True)(params)
    return grads, float(loss)
