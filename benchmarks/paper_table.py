"""The paper's results table on the twin's arrays a–d, with baselines, ablations and sweeps (``make bench``).

Data volumes are the paper's: a 12 850 samples (the shipped base model's data), b 6 400 (adapt with 10 %
of its training split: 512), c 2 125 and d 3 063 (10 % of their training splits: 170 and 245). Trained
models are cached in bench/cache keyed by their data and settings, so a rerun only re-measures.
"""

from __future__ import annotations

import copy
import hashlib
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from shapesense.host import model_card as mc
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import baselines, bundle
from shapesense.models.adapt import AdaptConfig, adapt_and_save, choose_samples, finetune, tared
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.dataset import Dataset
from shapesense.models.evaluate import metrics_of
from shapesense.models.network import ModelConfig
from shapesense.models.normalise import split
from shapesense.models.train import preset, train

CACHE = Path("bench/cache")
DATA = {"a": (12850, 1), "b": (6400, 2), "c": (2125, 3), "d": (3063, 4)}  # samples, seed
QUICK_DATA = {"a": (1500, 1), "b": (800, 2), "c": (500, 3), "d": (500, 4)}
PAPER = {
    "base_a": 2.21,
    "b": (6.25, 3.30),
    "c": (23.0, 4.05),
    "d": (23.0, 4.10),
    "c_no_meta": 4.34,
    "d_no_meta": 4.67,
    "under_5mm": (0.05, 0.71),
}


def paper_dataset(array_id: str, samples: int, seed: int) -> Dataset:
    """A twin dataset of a built-in array, cached on disk."""
    from shapesense.benchmarks.adaptation import cached_dataset
    from shapesense.sim.physics.sensor_array import builtin_array

    return cached_dataset(builtin_array(array_id), samples, seed)


def trained_model(name: str, data: Dataset, preset_name: str, meta: bool, model_cfg: ModelConfig, lam: float = 0.01):
    """A trained model (bundle), cached by data hash and settings; the shipped base when it matches."""
    cfg = preset(preset_name, meta=meta)
    cfg.curvature_weight = lam
    if name == "meta" and preset_name == "paper" and (SHIPPED_BASE_MODEL / "card.json").exists():
        card = json.loads((SHIPPED_BASE_MODEL / "card.json").read_text())
        if card.get("training_data_sha256") == data.content_hash():
            return bundle.load(SHIPPED_BASE_MODEL)
    key = hashlib.sha256(json.dumps([data.content_hash(), cfg.to_dict(), model_cfg.to_dict()]).encode()).hexdigest()
    out = CACHE / "models" / f"{name}-{key[:12]}"
    if not (out / "card.json").exists():
        print(f"   training {name} ({preset_name}, meta={meta}) ...", flush=True)
        train(data, out, cfg, model_cfg, resume=True, progress=False)
    return bundle.load(out)


def normalised_xy(base: bundle.Bundle, data: Dataset, rest: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normalised inputs (tared with `rest`, the patch's rest reading, when given) and labels."""
    return base.norm.inputs(tared(data.strain_counts, base.norm, rest)), data.points_mm


def rest_reading(data: Dataset) -> np.ndarray | None:
    """The patch's rest reading as commissioning takes it: the flat samples of the training split (6,).

    None (no tare) when the split has no flat sample.
    """
    train_idx, _, _ = split(len(data))
    flat = train_idx[data.level[train_idx] == 0]
    return data.strain_counts[flat].mean(axis=0) if len(flat) else None


def _predict(model, x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return model(torch.from_numpy(x)).numpy()


def adapted(base: bundle.Bundle, data: Dataset, cfg: AdaptConfig, rest: np.ndarray | None = None):
    """(adapted model, held-out x, held-out y, adaptation x, y): the base is not modified."""
    adapt_idx, test_idx = choose_samples(data, cfg)
    xa, ya = normalised_xy(base, data.subset(adapt_idx), rest)
    xt, yt = normalised_xy(base, data.subset(test_idx), rest)
    model = finetune(copy.deepcopy(base.model), torch.from_numpy(xa), torch.from_numpy(ya), cfg)
    return model, xt, yt, xa, ya


def _err(pred: np.ndarray, y: np.ndarray) -> float:
    return round(metrics_of(pred, y)["mean_distance_mm"], 4)


def run_benchmark(quick: bool = False) -> dict:
    """Builds the table; returns every figure."""
    torch.set_num_threads(max(1, torch.get_num_threads()))
    volumes = QUICK_DATA if quick else DATA
    train_preset = "ci" if quick else "paper"
    data = {k: paper_dataset(k, n, s) for k, (n, s) in volumes.items()}
    full = ModelConfig()
    meta = trained_model("meta", data["a"], train_preset, True, full)
    no_meta = trained_model("no-meta", data["a"], train_preset, False, full)
    result: dict = {"paper": PAPER, "volumes": {k: v[0] for k, v in volumes.items()}}

    _, _, test_a = split(len(data["a"]))
    xa, ya = normalised_xy(meta, data["a"].subset(test_a))
    result["base_a"] = {"meta": _err(_predict(meta.model, xa), ya), "no_meta": _err(_predict(no_meta.model, xa), ya)}

    default = AdaptConfig()
    arrays = {}
    for k in ("b", "c", "d"):
        model, xt, yt, x_ad, y_ad = adapted(meta, data[k], default)
        model_nm, _, _, _, _ = adapted(no_meta, data[k], default)
        before, after = metrics_of(_predict(meta.model, xt), yt), metrics_of(_predict(model, xt), yt)
        row = {
            "samples": len(x_ad),
            "held_out": len(xt),
            "before": round(before["mean_distance_mm"], 4),
            "after": round(after["mean_distance_mm"], 4),
            "after_no_meta": _err(_predict(model_nm, xt), yt),
            "before_no_meta": _err(_predict(no_meta.model, xt), yt),
            "under_5mm": (before["samples_under_5mm"], after["samples_under_5mm"]),
            "under_1mm": (
                round(float((np.linalg.norm(_predict(meta.model, xt) - yt, axis=-1).mean(1) < 1).mean()), 4),
                round(float((np.linalg.norm(_predict(model, xt) - yt, axis=-1).mean(1) < 1).mean()), 4),
            ),
            "mae_after_mm": after["mae_mm"],
            "baselines": {
                "affine_recalibration": _err(
                    baselines.affine_recalibration(BaseRuntime(meta.directory), x_ad, y_ad)(xt), yt
                ),
                "linear_recalibration": _err(
                    baselines.linear_recalibration(BaseRuntime(meta.directory), x_ad, y_ad)(xt), yt
                ),
                "ridge_from_scratch": _err(baselines.ridge(x_ad, y_ad)(xt), yt),
                "mlp_from_scratch": _err(baselines.small_mlp(x_ad, y_ad)(xt), yt),
            },
        }
        fifty = AdaptConfig(samples=min(50, row["samples"]))
        m50, xt50, yt50, _, _ = adapted(meta, data[k], fifty)
        row["after_50_samples"] = _err(_predict(m50, xt50), yt50)
        arrays[k] = row
    result["arrays"] = arrays
    result["tared"] = _tared(meta, no_meta, data)
    result["timing"] = _timing(meta, data["b"], quick)
    result["ablations"] = _ablations(data, train_preset, no_meta, quick)
    result["noise"] = _noise(meta, no_meta, data["b"], quick)
    result["sweeps"] = _sweeps(meta, no_meta, data, quick)
    result["table_markdown"] = table_markdown(result)
    out = Path("bench/results")
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_table.md").write_text(result["table_markdown"] + "\n")
    return result


def _tared(meta: bundle.Bundle, no_meta: bundle.Bundle, data: dict) -> dict:
    """The commissioning flow: inputs tared with the patch's rest reading, then adapted (same samples)."""
    rows = {}
    for k in ("b", "c", "d"):
        rest = rest_reading(data[k])
        model, xt, yt, x_ad, y_ad = adapted(meta, data[k], AdaptConfig(), rest)
        model_nm, xt_nm, _, _, _ = adapted(no_meta, data[k], AdaptConfig(), rest)
        rows[k] = {
            "before": _err(_predict(meta.model, xt), yt),
            "after": _err(_predict(model, xt), yt),
            "after_no_meta": _err(_predict(model_nm, xt_nm), yt),
            "linear_recalibration": _err(
                baselines.linear_recalibration(BaseRuntime(meta.directory), x_ad, y_ad)(xt), yt
            ),
            "ridge_from_scratch": _err(baselines.ridge(x_ad, y_ad)(xt), yt),
            "mlp_from_scratch": _err(baselines.small_mlp(x_ad, y_ad)(xt), yt),
        }
    return rows


def _timing(base: bundle.Bundle, data: Dataset, quick: bool) -> dict:
    """Median fine-tuning time (510 samples, cached features) and end-to-end adapt (load to ONNX written)."""
    cfg = AdaptConfig()
    adapt_idx, _ = choose_samples(data, cfg)
    x, y = normalised_xy(base, data.subset(adapt_idx))
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    tune = []
    for _ in range(3 if quick else 9):
        model = copy.deepcopy(base.model)
        t = time.perf_counter()
        finetune(model, xt, yt, cfg)
        tune.append(time.perf_counter() - t)
    total = []
    base_dir = SHIPPED_BASE_MODEL if base.card.get(mc.MODEL_ID) == _card_id(SHIPPED_BASE_MODEL) else None
    with tempfile.TemporaryDirectory() as tmp:
        source = base_dir or Path(tmp) / "base"
        if base_dir is None:
            bundle.save(source, base.model, base.norm, base.card)
        for i in range(2 if quick else 5):
            t = time.perf_counter()
            report = adapt_and_save(source, data, Path(tmp) / f"out{i}", AdaptConfig(method="paper"))
            total.append(time.perf_counter() - t)
    return {
        "samples": len(x),
        "finetune_median_s": round(statistics.median(tune), 4),
        "finetune_all_s": [round(v, 4) for v in tune],
        "end_to_end_median_s": round(statistics.median(total), 4),
        "end_to_end_all_s": [round(v, 4) for v in total],
        "last_report_finetune_s": round(report["finetune_s"], 4),
        "threads": torch.get_num_threads(),
    }


def _card_id(directory: Path) -> str | None:
    try:
        return json.loads((directory / "card.json").read_text()).get("model_id")
    except OSError:
        return None


def _ablations(data: dict, train_preset: str, no_meta: bundle.Bundle, quick: bool) -> dict:
    """Networks trained without meta-learning: full, no Transformer, no GNN, no curvature term."""
    variants = {"full (no meta)": no_meta}
    variants["no transformer"] = trained_model(
        "no-transformer", data["a"], train_preset, False, ModelConfig(use_transformer=False)
    )
    variants["no gnn"] = trained_model("no-gnn", data["a"], train_preset, False, ModelConfig(use_gnn=False))
    variants["no curvature term"] = trained_model(
        "no-curvature", data["a"], train_preset, False, ModelConfig(), lam=0.0
    )
    _, _, test_a = split(len(data["a"]))
    out = {}
    for name, b in variants.items():
        xa, ya = normalised_xy(b, data["a"].subset(test_a))
        row = {"base_a": _err(_predict(b.model, xa), ya)}
        for k in ("b", "c", "d"):
            model, xt, yt, _, _ = adapted(b, data[k], AdaptConfig())
            row[f"{k}_after"] = _err(_predict(model, xt), yt)
        out[name] = row
    return out


def _noise(meta: bundle.Bundle, no_meta: bundle.Bundle, data: Dataset, quick: bool) -> dict:
    """Adapted-on-b error with input noise of 0–30 % of the data's magnitude: mean and std over draws."""
    rng = np.random.default_rng(0)
    out = {}
    for name, b in (("meta", meta), ("no_meta", no_meta)):
        model, xt, yt, _, _ = adapted(b, data, AdaptConfig())
        magnitude = np.abs(xt).mean(axis=0)
        rows = {}
        for level in (0.0, 0.1, 0.2, 0.3):
            errs = [
                _err(_predict(model, (xt + level * magnitude * rng.normal(0, 1, xt.shape)).astype(np.float32)), yt)
                for _ in range(3 if quick else 20)
            ]
            rows[f"{level:.1f}"] = {"mean": round(float(np.mean(errs)), 4), "std": round(float(np.std(errs)), 4)}
        out[name] = rows
    return out


def _sweeps(meta: bundle.Bundle, no_meta: bundle.Bundle, data: dict, quick: bool) -> dict:
    """Adaptation data ratio and unfreeze ratio sweeps (on b, and c for the unfreeze ratio)."""
    out: dict = {"data_ratio_b": {}, "unfreeze_ratio": {}}
    for ratio in (0.02, 0.05, 0.1, 0.2, 0.5):
        row = {}
        for name, b in (("meta", meta), ("no_meta", no_meta)):
            model, xt, yt, xa, _ = adapted(b, data["b"], AdaptConfig(data_ratio=ratio))
            row[name] = _err(_predict(model, xt), yt)
        row["samples"] = len(xa)
        out["data_ratio_b"][str(ratio)] = row
    for ratio in (0.1, 0.2, 0.3, 0.5, 0.8, 1.0):
        row = {}
        for k in ("b", "c"):
            model, xt, yt, _, _ = adapted(meta, data[k], AdaptConfig(unfreeze_ratio=ratio))
            row[k] = _err(_predict(model, xt), yt)
        out["unfreeze_ratio"][str(ratio)] = row
    return out


def _pct(pair: tuple[float, float], other: tuple[float, float]) -> str:
    """'c / d % → c / d %' for two (before, after) fractions."""
    return f"{100 * pair[0]:.0f} / {100 * other[0]:.0f} % → {100 * pair[1]:.0f} / {100 * other[1]:.0f} %"


def table_markdown(r: dict) -> str:
    """The table like the paper's, with the twin's figures next to the paper's."""
    a, p = r["arrays"], r["paper"]
    c50, d50 = a["c"]["after_50_samples"], a["d"]["after_50_samples"]
    lines = [
        "| measurement | paper | twin (this run) |",
        "|---|---|---|",
        f"| base error on a | {p['base_a']} mm | {r['base_a']['meta']:.3f} mm |",
        f"| b, before → after adaptation ({a['b']['samples']} samples) | 6.25 → 3.30 mm | "
        f"{a['b']['before']:.3f} → {a['b']['after']:.3f} mm |",
        f"| c, d before → after, with meta-learning ({a['c']['samples']} / {a['d']['samples']} samples) | "
        f"23 → 4.05 / 4.10 mm | {a['c']['before']:.3f} / {a['d']['before']:.3f} → {a['c']['after']:.3f} / "
        f"{a['d']['after']:.3f} mm |",
        f"| c, d after, without meta-learning | 4.34 / 4.67 mm | {a['c']['after_no_meta']:.3f} / "
        f"{a['d']['after_no_meta']:.3f} mm |",
        f"| c, d samples under 5 mm, before → after | 5 % → 71 % | {_pct(a['c']['under_5mm'], a['d']['under_5mm'])} |",
        f"| c, d samples under 1 mm, before → after | – | {_pct(a['c']['under_1mm'], a['d']['under_1mm'])} |",
        f"| c, d after adapting on 50 samples | – | {c50:.3f} / {d50:.3f} mm |",
        f"| adaptation time ({r['timing']['samples']} samples): fine-tuning / end to end (median) | < 1 s (A100) | "
        f"{1e3 * r['timing']['finetune_median_s']:.0f} ms / {r['timing']['end_to_end_median_s']:.2f} s |",
        "",
        "| baseline, same samples (mm) | b | c | d |",
        "|---|---|---|---|",
        "| decoder adaptation (meta-learned base) | " + " | ".join(f"{a[k]['after']:.3f}" for k in "bcd") + " |",
    ]
    for name in ("affine_recalibration", "linear_recalibration", "ridge_from_scratch", "mlp_from_scratch"):
        lines.append(
            f"| {name.replace('_', ' ')} | " + " | ".join(f"{a[k]['baselines'][name]:.3f}" for k in "bcd") + " |"
        )
    t = r["tared"]
    lines += ["", "| commissioning flow: tared at rest, then adapted (mm) | b | c | d |", "|---|---|---|---|"]
    for name, label in (
        ("before", "before adaptation (tared)"),
        ("after", "after, meta-learned base"),
        ("after_no_meta", "after, no meta-learning"),
        ("linear_recalibration", "linear recalibration of the base (6 × 6 + offset)"),
        ("ridge_from_scratch", "ridge from scratch"),
        ("mlp_from_scratch", "mlp from scratch"),
    ):
        lines.append(f"| {label} | " + " | ".join(f"{t[k][name]:.3f}" for k in "bcd") + " |")
    lines += ["", "| ablation (no meta-learning) | base a | b after | c after | d after |", "|---|---|---|---|---|"]
    for name, row in r["ablations"].items():
        lines.append(
            f"| {name} | {row['base_a']:.3f} | {row['b_after']:.3f} | {row['c_after']:.3f} | {row['d_after']:.3f} |"
        )
    lines += ["", "| input noise (b, adapted) | meta | no meta |", "|---|---|---|"]
    for level in r["noise"]["meta"]:
        m, n = r["noise"]["meta"][level], r["noise"]["no_meta"][level]
        lines.append(
            f"| {float(level) * 100:.0f} % | {m['mean']:.3f} ± {m['std']:.3f} | {n['mean']:.3f} ± {n['std']:.3f} |"
        )
    lines += ["", "| adaptation data ratio (b) | samples | meta | no meta |", "|---|---|---|---|"]
    for ratio, row in r["sweeps"]["data_ratio_b"].items():
        lines.append(f"| {ratio} | {row['samples']} | {row['meta']:.3f} | {row['no_meta']:.3f} |")
    lines += ["", "| unfreeze ratio | b | c |", "|---|---|---|"]
    for ratio, row in r["sweeps"]["unfreeze_ratio"].items():
        lines.append(f"| {ratio} | {row['b']:.3f} | {row['c']:.3f} |")
    return "\n".join(lines)


def summary(result: dict) -> str:
    """The markdown table for the terminal."""
    return result["table_markdown"]
