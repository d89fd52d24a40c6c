"""``shapesense train``, ``shapesense adapt``, ``shapesense evaluate``: the model's command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from shapesense.host import model_card as mc
from shapesense.models import method_names


def configure_train(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``shapesense train``."""
    parser.add_argument("--data", type=Path, required=True, help="training dataset (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="model directory to write")
    parser.add_argument("--preset", choices=("paper", "quick", "ci"), default="paper")
    parser.add_argument("--epochs", type=int, help="override the preset's epochs")
    parser.add_argument(
        "--lr-schedule", choices=("cosine", "constant"), default="cosine", help="constant: the paper read literally"
    )
    parser.add_argument("--no-meta", action="store_true", help="train without meta-learning (the ablation)")
    parser.add_argument(
        "--meta-inner",
        choices=("decoder", "full", "recal"),
        default="decoder",
        help="what the inner loop adapts: the decoder subset (paper's adaptation), everything, or a 6 × 6"
        " input recalibration plus the decoder subset (what the recal methods adapt)",
    )
    parser.add_argument("--no-transformer", action="store_true", help="ablation: MLP encoder")
    parser.add_argument("--no-gnn", action="store_true", help="ablation: no graph attention")
    parser.add_argument("--no-curvature", action="store_true", help="ablation: λ = 0")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue from out/checkpoint.pt")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _load_dataset(path: Path):
    """The dataset at path, or None after printing why it cannot be read."""
    from shapesense.models.dataset import Dataset, DatasetError

    try:
        return Dataset.load(path)
    except (DatasetError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None


def run_train(args: argparse.Namespace) -> int:
    """Trains a base model."""
    from shapesense.models.network import ModelConfig
    from shapesense.models.train import preset, train

    data = _load_dataset(args.data)
    if data is None:
        return 2
    cfg = preset(args.preset, meta=not args.no_meta)
    cfg.seed = args.seed
    cfg.lr_schedule = args.lr_schedule
    if args.epochs:
        cfg.epochs = args.epochs
    if cfg.meta:
        cfg.meta.inner = args.meta_inner
    if args.no_curvature:
        cfg.curvature_weight = 0.0
    model_cfg = ModelConfig(use_transformer=not args.no_transformer, use_gnn=not args.no_gnn)
    start = time.perf_counter()
    try:
        card = train(data, args.out, cfg, model_cfg, resume=args.resume, progress=not args.quiet)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if card:
        test = card["metrics"]["test"]
        print(
            f"{args.out}: {card['model_id']}, test mean distance {test['mean_distance_mm']:.3f} mm, "
            f"trained in {time.perf_counter() - start:.0f} s"
        )
    return 0


def configure_adapt(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``shapesense adapt``."""
    parser.add_argument("--base", type=Path, help="base model directory (default: the shipped one, models/base)")
    parser.add_argument("--data", type=Path, required=True, help="the new patch's dataset (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="adapted model directory to write")
    amount = parser.add_mutually_exclusive_group()
    amount.add_argument("--ratio", type=float, default=0.1, help="fraction of the data's training split to use")
    amount.add_argument("--samples", type=int, help="use this many samples of the training split")
    parser.add_argument("--all", action="store_true", help="adapt on every sample given (no held-out split)")
    parser.add_argument(
        "--method",
        default="auto",
        choices=method_names.CHOICES,
        help="auto (default): cross-validation on the samples picks the method; paper: the paper's decoder"
        " fine-tuning (models/MODEL.md)",
    )
    parser.add_argument("--folds", type=int, default=5, help="cross-validation folds of --method auto")
    parser.add_argument(
        "--candidates",
        help="comma-separated methods --method auto chooses among (default: recal,recal+residual,ridge,mlp;"
        " paper and recal+decoder can be added)",
    )
    parser.add_argument("--unfreeze", type=float, default=0.3, help="fraction of decoder tensors trained (paper)")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--lr", type=float, default=0.003)
    parser.add_argument("--seed", type=int, default=0)


def run_adapt(args: argparse.Namespace) -> int:
    """Adapts a base model to a new patch."""
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.models.adapt import AdaptConfig, adapt_and_save

    data = _load_dataset(args.data)
    if data is None:
        return 2
    if args.folds < 2:
        print("error: --folds must be at least 2", file=sys.stderr)
        return 2
    cfg = AdaptConfig(
        method=args.method,
        folds=args.folds,
        candidates=tuple(args.candidates.split(",")) if args.candidates else None,
        steps=args.steps,
        lr=args.lr,
        unfreeze_ratio=args.unfreeze,
        data_ratio=args.ratio,
        samples=args.samples,
        seed=args.seed,
        use_all=args.all,
    )
    try:
        report = adapt_and_save(args.base or SHIPPED_BASE_MODEL, data, args.out, cfg)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {report['installed']} ({report['selection']['why']}), {report['samples']} samples")
    if report["after"] is not None:
        before, after = report["before"]["mean_distance_mm"], report["after"]["mean_distance_mm"]
        scratch = min(m["mean_distance_mm"] for m in report["from_scratch"].values())
        print(
            f"  held-out mean distance ({report['held_out']} samples): base {before:.3f} mm -> adapted {after:.3f} mm;"
            f" best from-scratch fit {scratch:.3f} mm"
        )
    print(f"  fit {report['finetune_s']:.2f} s, command to ONNX written {report['total_s']:.2f} s")
    return 0


def configure_evaluate(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``shapesense evaluate``."""
    parser.add_argument("--model", type=Path, required=True, help="model directory or .onnx file")
    parser.add_argument("--data", type=Path, required=True, help="dataset (.npz)")
    parser.add_argument("--json", type=Path, help="write the metrics here")


def run_evaluate(args: argparse.Namespace) -> int:
    """Evaluates a model on a dataset with onnxruntime."""
    from shapesense.models.dataset import Dataset, DatasetError
    from shapesense.models.evaluate import evaluate

    try:
        result = evaluate(args.model, Dataset.load(args.data))
    except (DatasetError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    mae = result["mae_mm"]
    print(
        f"mean distance {result['mean_distance_mm']:.3f} mm (x {mae['x']:.2f}, y {mae['y']:.2f}, z {mae['z']:.2f});"
        f" samples under 5 mm {100 * result['samples_under_5mm']:.1f} %,"
        f" points {100 * result['points_under_5mm']:.1f} %"
        f" over {result['samples']} samples"
    )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


def configure_statistics(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``shapesense statistics``."""
    parser.add_argument("--model", type=Path, required=True, help="model directory (card.json, model.onnx)")
    parser.add_argument("--data", type=Path, required=True, help="the dataset the model was trained on (.npz)")
    parser.add_argument(
        "--split-seed", type=int, default=0, help="the training split's seed (the card's training.seed)"
    )


def run_statistics(args: argparse.Namespace) -> int:
    """Writes a base model's `input_statistics` (degraded inference) from its training split into its card."""
    from shapesense.host.imputation import input_statistics
    from shapesense.models import model_files
    from shapesense.models.dataset import Dataset, DatasetError
    from shapesense.models.normalise import Normalisation, split

    try:
        data = Dataset.load(args.data)
        card = json.loads((args.model / "card.json").read_text())
        if card.get("training_data_sha256") not in (None, data.content_hash()):
            raise ValueError(f"{args.data} is not the data this model was trained on (training_data_sha256)")
        norm = Normalisation.from_dict(card[mc.NORMALISATION])
        train_idx = split(len(data), args.split_seed)[0]
        stats = input_statistics(norm.inputs(data.strain_counts[train_idx]), "training samples")
        card = model_files.update_card(args.model, {mc.INPUT_STATISTICS: stats})
    except (DatasetError, OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{card['model_id']}: input_statistics from {stats['samples']} training samples written to its card")
    return 0
