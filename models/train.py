"""Training of the base model: Adam, 8:1:1 split, meta-learning every few batches; checkpoints; DDP-ready.

Runs on the GPU when there is one, and under torchrun without changes: every rank takes its share of each
epoch's batches and gradients are averaged across ranks (gloo on CPU, nccl on GPU); rank 0 writes files.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from shapesense.host import model_card as mc
from shapesense.host.imputation import input_statistics
from shapesense.models import bundle, model_files
from shapesense.models.dataset import Dataset
from shapesense.models.evaluate import metrics_of
from shapesense.models.meta import MetaConfig, meta_gradients
from shapesense.models.network import ModelConfig, ShapeNet, shape_loss
from shapesense.models.normalise import Normalisation, split


@dataclass
class TrainConfig:
    """Training settings; defaults are the paper's."""

    epochs: int = 50
    batch_size: int = 64
    lr: float = 1e-3
    lr_schedule: str = "cosine"  # "cosine": lr·½(1 + cos(π·step/total)); "constant": the paper's literal setting
    curvature_weight: float = 0.01
    seed: int = 0
    meta: MetaConfig | None = field(default_factory=MetaConfig)

    def to_dict(self) -> dict:
        """Plain values for checkpoints."""
        d = asdict(self)
        d["meta"] = self.meta.to_dict() if self.meta else None
        return d


META_CLIP_NORM = 1.0  # global norm limit of a meta-update's gradient
LR_SCHEDULES = ("cosine", "constant")


def learning_rate(cfg: TrainConfig, step: int, total_steps: int) -> float:
    """The learning rate at optimiser step `step` of `total_steps` (stateless, so resuming needs no state)."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    if cfg.lr_schedule == "cosine":
        return cfg.lr * 0.5 * (1.0 + np.cos(np.pi * min(step, total_steps) / max(total_steps, 1)))
    raise ValueError(f"unknown lr_schedule {cfg.lr_schedule!r}: use one of {', '.join(LR_SCHEDULES)}")


PRESETS = {  # name -> (epochs, meta tasks, meta inner steps)
    "paper": (50, 25, 15),
    "quick": (12, 8, 5),
    "ci": (4, 3, 2),  # 4 epochs: the cosine decay leaves 2 too little to beat the mean shape
}


def preset(name: str, meta: bool = True) -> TrainConfig:
    """A named setting: 'paper' (50 epochs, 25 tasks × 15 steps), 'quick', or 'ci'."""
    epochs, tasks, steps = PRESETS[name]
    return TrainConfig(epochs=epochs, meta=MetaConfig(tasks=tasks, inner_steps=steps) if meta else None)


class _Progress:
    """A one-line progress bar with loss and ETA on stderr."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.start, self.done = total, enabled, time.monotonic(), 0

    def step(self, epoch: int, loss: float, val: float | None) -> None:
        self.done += 1
        if not self.enabled:
            return
        rate = (time.monotonic() - self.start) / self.done
        eta = rate * (self.total - self.done)
        filled = int(30 * self.done / self.total)
        val_text = f" val {val:.3f}" if val is not None else ""
        end = "\n" if self.done == self.total or not sys.stderr.isatty() else "\r"
        print(
            f"epoch {epoch:3d} [{'#' * filled}{'.' * (30 - filled)}] loss {loss:.3f}{val_text} "
            f"ETA {int(eta // 60):d}:{int(eta % 60):02d}",
            end=end,
            file=sys.stderr,
            flush=True,
        )


def _distributed() -> tuple[int, int]:
    """(rank, world size), initialising the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _average_gradients(model: ShapeNet, world: int) -> None:
    """All-reduce (mean) of every gradient across ranks."""
    if world > 1:
        for p in model.parameters():
            if p.grad is not None:
                dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
                p.grad /= world


def train(
    data: Dataset,
    out: Path,
    cfg: TrainConfig,
    model_cfg: ModelConfig | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Trains a base model on `data`, writes out/ (model.pt, model.onnx, card.json, checkpoint.pt); returns the card."""
    torch.backends.mha.set_fastpath_enabled(False)  # TorchScript export and torch.func need the plain path
    rank, world = _distributed()
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    out = Path(out)
    checkpoint_path = out / "checkpoint.pt"
    train_idx, val_idx, test_idx = split(len(data), cfg.seed)
    norm = Normalisation.fit(data.subset(train_idx))
    torch.manual_seed(cfg.seed)
    model = ShapeNet(model_cfg or ModelConfig())
    model.out_mean.copy_(torch.as_tensor(norm.out_mean, dtype=torch.float32))
    model.out_scale.fill_(norm.out_scale)
    model.to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed + 1 + rank)
    start_epoch, history = 0, []
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location=device, weights_only=False)
        if state["data_sha256"] != data.content_hash():
            raise ValueError(f"{checkpoint_path} was trained on other data; not resuming")
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        gen.set_state(state["generator"])
        start_epoch, history = state["epoch"], state["history"]

    x_all = torch.from_numpy(norm.inputs(data.strain_counts)).to(device)  # (N, 6)
    y_all = torch.from_numpy(data.points_mm).to(device)  # (N, 20, 3)
    batches_per_epoch = int(np.ceil(len(train_idx) / cfg.batch_size))
    total_steps = cfg.epochs * batches_per_epoch
    bar = _Progress((cfg.epochs - start_epoch), progress and rank == 0)
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = train_idx[np.random.default_rng(cfg.seed * 1000 + epoch).permutation(len(train_idx))]
        losses = []
        for b in range(rank, batches_per_epoch, world):
            idx = torch.from_numpy(order[b * cfg.batch_size : (b + 1) * cfg.batch_size]).to(device)
            for group in optimiser.param_groups:  # meta-updates share the schedule; the same step on every rank
                group["lr"] = learning_rate(cfg, epoch * batches_per_epoch + b - rank, total_steps)
            x, y = x_all[idx], y_all[idx]
            optimiser.zero_grad(set_to_none=True)
            loss = shape_loss(model(x), y, cfg.curvature_weight)
            loss.backward()
            _average_gradients(model, world)
            optimiser.step()
            losses.append(loss.item())
            if cfg.meta and (b // world) % cfg.meta.every == cfg.meta.every - 1:
                grads, _ = (
                    meta_gradients(model, x.cpu(), y.cpu(), cfg.meta, gen)
                    if device.type == "cpu"
                    else meta_gradients(model, x, y, cfg.meta, gen)
                )
                optimiser.zero_grad(set_to_none=True)
                for name, p in model.named_parameters():
                    p.grad = grads[name].to(device)
                _average_gradients(model, world)
                torch.nn.utils.clip_grad_norm_(model.parameters(), META_CLIP_NORM)
                optimiser.step()
        val = _validation_loss(model, x_all, y_all, val_idx, cfg.curvature_weight)
        history.append({"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "val_loss": val})
        bar.step(epoch + 1, float(np.mean(losses)), val)
        if rank == 0:
            _save_checkpoint(checkpoint_path, model, optimiser, gen, epoch + 1, history, data, cfg, norm)
    card = None
    if rank == 0:
        model.cpu().eval()
        test = data.subset(test_idx)
        with torch.no_grad():
            pred = model(torch.from_numpy(norm.inputs(test.strain_counts))).numpy()
        metrics = {
            "test": metrics_of(pred, test.points_mm),
            "history": history,
            "split_seed": cfg.seed,
            "samples": {"train": len(train_idx), "validation": len(val_idx), "test": len(test_idx)},
        }
        card = model_files.make_card(
            norm,
            model.cfg.to_dict(),
            kind="base",
            data_hash=data.content_hash(),
            base_hash=None,
            metrics=metrics,
            extra={
                "training": cfg.to_dict(),
                "array_id": data.array_id,
                # a failing gauge's input is filled from the others with these (host/imputation.py)
                mc.INPUT_STATISTICS: input_statistics(norm.inputs(data.strain_counts[train_idx]), "training samples"),
            },
        )
        card = bundle.save(out, model, norm, card)
    if world > 1:
        checksum = torch.stack([p.detach().double().sum() for p in model.parameters()]).sum().item()
        out.mkdir(parents=True, exist_ok=True)  # rank 0 may not have made it yet (one epoch: no checkpoint)
        (out / f"rank{rank}.json").write_text(json.dumps({"rank": rank, "world": world, "checksum": checksum}))
        dist.barrier()
        dist.destroy_process_group()
    return card or {}


def _validation_loss(model: ShapeNet, x_all, y_all, idx: np.ndarray, lam: float) -> float:
    """Loss on the validation split."""
    model.eval()
    with torch.no_grad():
        i = torch.from_numpy(idx).to(x_all.device)
        return float(shape_loss(model(x_all[i]), y_all[i], lam))


def _save_checkpoint(path: Path, model, optimiser, gen, epoch, history, data, cfg, norm) -> None:
    """Everything needed to resume, written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "model": model.state_dict(),
            "optimiser": optimiser.state_dict(),
            "generator": gen.get_state(),
            "epoch": epoch,
            "history": history,
            "data_sha256": data.content_hash(),
            "train_config": cfg.to_dict(),
            "model_config": model.cfg.to_dict(),
            "normalisation": norm.to_dict(),
        },
        tmp,
    )
    os.replace(tmp, path)
