"""Adaptation across many patches (``make bench``, ``shapesense bench --only adaptation``).

Patches: the twin's b, c, d and 20 random arrays (`sim.sensor_array.random_array`, seeds 0–19, severities
0.6–2.0 evenly). Per patch, 510 adaptation samples and 1000 held-out samples; the first 50, 170 and 510 of
the adaptation samples are used, untared (as `shapesense adapt` runs), with exact labels and with the stereo
rig's label noise (LABEL_NOISE_MM per coordinate). Held-out errors are always against the exact labels.

Measured per case: every method (models/fits.py, models/adapt_methods.py) with the meta-learned shipped base and, exact
labels, with the no-meta base; the installed model (`auto`); the from-scratch fits a sceptic tries first
(quadratic ridge at a fixed alpha and with leave-one-out alpha, the 600-step MLP of models/baselines.py).
Reported per sample count: median and worst ratio of the installed model's error to the best from-scratch
fit and to the base's own error on a (fresh a samples), the selection's regret against the best single
method on held-out data; timing of the winner's fit, of auto, and of `shapesense adapt` from command to
ONNX written (510 samples, median of 3); a PNG of error against sample count per method.
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import baselines
from shapesense.models.base_runtime import BaseRuntime
from shapesense.models.dataset import Dataset
from shapesense.models.fits import fit_methods, fit_ridge
from shapesense.models.method_names import METHODS
from shapesense.models.selection import parse_blend, select_and_fit

CACHE = Path("bench/cache")
SAMPLES = (50, 170, 510)
HELD_OUT = 1000
RANDOM_ARRAYS = 20
# Label noise of the stereo rig on the twin: labels from a rendered MJPG video match the truth within 0.3 mm
# per point (calibration/README.md, tests/calibration/test_commissioning.py); taken as 3 σ of the point distance,
# σ ≈ 0.06 mm per coordinate (a 3-D Gaussian's distance has mean 1.6 σ: 0.1 mm mean point error).
LABEL_NOISE_MM = 0.06
TARGETS = {  # models/MODEL.md, in the ratios the tables give (installed / ...)
    "best_from_scratch_median_170": 0.8,
    "best_from_scratch_worst_170": 1.0,
    "base_a_median_170": 1.6,
    "base_a_median_50": 2.0,
    "best_method_worst": 1.05,  # the selection's regret
}


def patches(quick: bool) -> list:
    """ArrayParams of b, c, d and the random arrays (6 in a quick run)."""
    from shapesense.sim.physics.sensor_array import builtin_array, random_array

    count = 6 if quick else RANDOM_ARRAYS
    severities = np.linspace(0.6, 2.0, count)
    return [builtin_array(k) for k in "bcd"] + [random_array(i, round(float(s), 2)) for i, s in enumerate(severities)]


def cached_dataset(params, samples: int, seed: int) -> Dataset:
    """A twin dataset of an array, cached in bench/cache by its parameters, size, seed and physics version."""
    from shapesense.sim import dataset_gen

    key = f"{params.to_json()}|{samples}|{seed}|physics {dataset_gen.PHYSICS_VERSION}"
    path = CACHE / "data" / f"{params.array_id}-{samples}-{seed}-{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"
    if path.exists():
        return Dataset.load(path)
    data = dataset_gen.generate(params, samples, seed)
    data.save(path)
    return data


def point_error(pred: np.ndarray, truth: np.ndarray) -> float:
    return round(float(np.linalg.norm(pred - truth, axis=-1).mean()), 4)


def _no_meta_base(quick: bool) -> BaseRuntime:
    """The no-meta base of the paper table (same data and preset as the shipped base), trained once and cached."""
    from shapesense.benchmarks import paper_table
    from shapesense.models.network import ModelConfig

    volumes = paper_table.QUICK_DATA if quick else paper_table.DATA
    data_a = paper_table.paper_dataset("a", *volumes["a"])
    trained = paper_table.trained_model("no-meta", data_a, "ci" if quick else "paper", False, ModelConfig())
    return BaseRuntime(trained.directory)


def _case(base, no_meta, x, y, xt, yt, noisy: bool) -> dict:
    """Every method, auto and the from-scratch fits on one patch, sample count and label condition."""
    row: dict = {"methods": {}, "methods_no_meta": {}}
    for name, form in fit_methods(METHODS, base, x, y).items():
        row["methods"][name] = point_error(form.predict(xt), yt)
    if no_meta is not None and not noisy:
        for name, form in fit_methods(METHODS, no_meta, x, y).items():
            row["methods_no_meta"][name] = point_error(form.predict(xt), yt)
    t = time.perf_counter()
    form, record = select_and_fit(base, x, y)
    row["auto_s"] = round(time.perf_counter() - t, 3)
    row["installed"] = point_error(form.predict(xt), yt)
    row["winner"] = record["winner"]
    row["from_scratch"] = {
        "ridge": point_error(baselines.ridge(x, y)(xt), yt),
        "ridge_loo": point_error(fit_ridge(x, y).predict(xt), yt),
        "mlp": point_error(baselines.small_mlp(x, y)(xt), yt),
    }
    row["best_from_scratch"] = min(row["from_scratch"].values())
    row["best_method"] = min(row["methods"].values())
    return row


def run_benchmark(quick: bool = False) -> dict:
    """Runs every case; returns the figures (and writes the plot)."""
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    no_meta = _no_meta_base(quick)
    from shapesense.sim.physics.sensor_array import builtin_array

    fresh_a = cached_dataset(builtin_array("a"), 1500, 99)
    base_a = point_error(base(base.norm.inputs(fresh_a.strain_counts)), fresh_a.points_mm)
    rng = np.random.default_rng(0)
    cases = []
    for i, params in enumerate(patches(quick)):
        data = cached_dataset(params, 510 + HELD_OUT, 500 + i)
        x_all, y_all = base.norm.inputs(data.strain_counts), data.points_mm
        xt, yt = x_all[510:], y_all[510:]
        before = point_error(base(xt), yt)
        for n in SAMPLES[:2] if quick else SAMPLES:
            for noisy in (False, True):
                y = y_all[:n] + (rng.normal(0, LABEL_NOISE_MM, y_all[:n].shape) if noisy else 0.0)
                row = _case(base, no_meta, x_all[:n], y.astype(np.float32), xt, yt, noisy)
                row.update({"array": params.array_id, "samples": n, "noisy_labels": noisy, "before": before})
                cases.append(row)
                print(
                    f"   {params.array_id:>9} {n:3d} {'noisy' if noisy else 'exact'}: before {before:.3f}, installed"
                    f" {row['installed']:.3f} ({row['winner']}), best from scratch {row['best_from_scratch']:.3f} mm",
                    flush=True,
                )
    result = {
        "base_a_mm": base_a,
        "label_noise_mm": LABEL_NOISE_MM,
        "arrays": [p.array_id for p in patches(quick)],
        "cases": cases,
        "summary": summarise(cases, base_a),
        "timing": adaptation_timings(base, quick),
    }
    out = Path("bench/results")
    out.mkdir(parents=True, exist_ok=True)
    result["plot"] = str(plot(cases, out / "adaptation.png"))
    result["table_markdown"] = table_markdown(result)
    (out / "adaptation.md").write_text(result["table_markdown"] + "\n")
    return result


def summarise(cases: list[dict], base_a: float) -> dict:
    """Per label condition and sample count: medians and worst ratios, per-method medians, meta against no-meta."""
    summary: dict = {}
    for noisy in (False, True):
        for n in sorted({c["samples"] for c in cases}):
            rows = [c for c in cases if c["samples"] == n and c["noisy_labels"] == noisy]
            if not rows:
                continue
            to_scratch = [c["installed"] / c["best_from_scratch"] for c in rows]
            to_base_a = [c["installed"] / base_a for c in rows]
            regret = [c["installed"] / c["best_method"] for c in rows]
            entry = {
                "arrays": len(rows),
                "installed_to_best_scratch": {"median": _r(np.median(to_scratch)), "worst": _r(max(to_scratch))},
                "installed_to_base_a": {"median": _r(np.median(to_base_a)), "worst": _r(max(to_base_a))},
                "installed_to_best_method": {"median": _r(np.median(regret)), "worst": _r(max(regret))},
                "median_mm": {name: _r(np.median([c["methods"][name] for c in rows])) for name in METHODS},
                "median_installed_mm": _r(np.median([c["installed"] for c in rows])),
                "median_best_scratch_mm": _r(np.median([c["best_from_scratch"] for c in rows])),
                "median_before_mm": _r(np.median([c["before"] for c in rows])),
                "winners": _count(parse_blend(c["winner"]) and "blend" or c["winner"] for c in rows),
            }
            if rows[0]["methods_no_meta"]:
                entry["median_no_meta_mm"] = {
                    name: _r(np.median([c["methods_no_meta"][name] for c in rows])) for name in METHODS
                }
            summary[f"{'noisy' if noisy else 'exact'}_{n}"] = entry
    return summary


def _r(value: float) -> float:
    return round(float(value), 4)


def _count(items) -> dict:
    counts: dict = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return counts


def adaptation_timings(base: BaseRuntime, quick: bool, repeats: int | None = None) -> dict:
    """Median times on 510 samples of c: the winner's fit alone, auto (cross-validation and fit), adapt end to end."""
    from shapesense.sim.physics.sensor_array import builtin_array

    data = cached_dataset(builtin_array("c"), 510 + HELD_OUT, 501)
    x, y = base.norm.inputs(data.strain_counts[:510]), data.points_mm[:510]
    repeats = repeats or (1 if quick else 3)
    auto, winner_fit, record = [], [], {}
    for _ in range(repeats):
        t = time.perf_counter()
        _, record = select_and_fit(base, x, y)
        auto.append(time.perf_counter() - t)
    blend = parse_blend(record["winner"])
    parts = [blend[0], blend[1]] if blend else [record["winner"]]
    for _ in range(repeats):
        t = time.perf_counter()
        fit_methods(parts, base, x, y)
        winner_fit.append(time.perf_counter() - t)
    command = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.npz"
        data.subset(np.arange(510)).save(path)
        for i in range(repeats):
            t = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "shapesense", "adapt", "--base", str(SHIPPED_BASE_MODEL), "--data", str(path)]
                + ["--all", "--out", str(Path(tmp) / f"out{i}")],
                check=True,
                capture_output=True,
            )
            command.append(time.perf_counter() - t)
    return {
        "samples": 510,
        "winner": record["winner"],
        "winner_fit_median_s": _r(statistics.median(winner_fit)),
        "auto_median_s": _r(statistics.median(auto)),
        "adapt_command_median_s": _r(statistics.median(command)),
        "all_s": {"winner_fit": winner_fit, "auto": auto, "adapt_command": command},
        "threads": os.cpu_count(),
    }


def plot(cases: list[dict], path: Path) -> Path:
    """Median held-out error against sample count per method (exact and noisy labels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, noisy in zip(axes, (False, True), strict=True):
        rows = [c for c in cases if c["noisy_labels"] == noisy]
        counts = sorted({c["samples"] for c in rows})

        def median(get, rows=rows, counts=counts) -> list[float]:
            return [float(np.median([get(c) for c in rows if c["samples"] == n])) for n in counts]

        for name in METHODS:
            ax.plot(counts, median(lambda c, m=name: c["methods"][m]), marker="o", label=name)
        ax.plot(counts, median(lambda c: c["installed"]), marker="s", color="k", lw=2.5, label="installed (auto)")
        ax.plot(counts, median(lambda c: c["best_from_scratch"]), ls="--", color="gray", label="best from scratch")
        ax.set_xscale("log")
        ax.set_xticks(counts, [str(n) for n in counts])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yscale("log")
        ax.set_xlabel("adaptation samples")
        patches_shown = len({c["array"] for c in rows})
        ax.set_title(f"{'stereo-noise' if noisy else 'exact'} labels, median over {patches_shown} patches")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("held-out mean point error (mm)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table_markdown(r: dict) -> str:
    """The summary tables."""
    lines = [
        f"base's own error on a (fresh samples): {r['base_a_mm']:.3f} mm; label noise {r['label_noise_mm']} mm/axis",
        "",
        "| labels, samples | patches | installed / best from scratch (median, worst) | installed / base on a "
        "(median, worst) | installed / best method on held-out (median, worst) | median mm: before → installed "
        "(best from scratch) |",
        "|---|---|---|---|---|---|",
    ]
    for key, s in r["summary"].items():
        a, b, c = s["installed_to_best_scratch"], s["installed_to_base_a"], s["installed_to_best_method"]
        lines.append(
            f"| {key.replace('_', ', ')} | {s['arrays']} | {a['median']:.2f}, {a['worst']:.2f} | {b['median']:.2f}, "
            f"{b['worst']:.2f} | {c['median']:.3f}, {c['worst']:.3f} | {s['median_before_mm']:.3f} → "
            f"{s['median_installed_mm']:.3f} ({s['median_best_scratch_mm']:.3f}) |"
        )
    lines += ["", "| labels, samples | " + " | ".join(METHODS) + " |", "|---" * (len(METHODS) + 1) + "|"]
    for key, s in r["summary"].items():
        lines.append(f"| {key.replace('_', ', ')} | " + " | ".join(f"{s['median_mm'][m]:.3f}" for m in METHODS) + " |")
        if "median_no_meta_mm" in s:
            lines.append("| … no-meta base | " + " | ".join(f"{s['median_no_meta_mm'][m]:.3f}" for m in METHODS) + " |")
    t = r["timing"]
    lines += [
        "",
        f"timing, {t['samples']} samples of c, {t['threads']} threads (median): winner ({t['winner']}) fit "
        f"{t['winner_fit_median_s']:.2f} s; auto with cross-validation {t['auto_median_s']:.2f} s; "
        f"`shapesense adapt` command to ONNX written {t['adapt_command_median_s']:.2f} s",
    ]
    return "\n".join(lines)


def summary(result: dict) -> str:
    """The markdown tables for the terminal."""
    winners = json.dumps(result["summary"]["exact_170"]["winners"])
    return result["table_markdown"] + f"\nplot: {result['plot']}\nwinners at 170 samples, exact labels: {winners}"
