"""The commissioning report's plots, drawn with matplotlib (Agg, no display needed), each with axes and units.

- errors.png: held-out mean and per-axis errors, before (what the daemon served; tared) and after, with the
  best from-scratch fit and the PASS limit as lines;
- shapes.png: typical held-out shapes (the median, 75th and 95th percentile of deformation), z along the
  patch's four rows against x, truth against the base model's and the adapted model's prediction;
- point_errors.png: the mean error of each of the 20 points, before and after, on the 5 × 4 grid, one colour
  scale;
- gauges.png: each gauge's readings over the session (tared counts): a gauge that barely moves or rails shows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

GAUGE_PERCENTILES = (1, 99)  # a gauge's range over the session: between these percentiles of its readings

BEFORE, TARED, AFTER, TRUTH, SCRATCH = "#d62728", "#ff9896", "#2ca02c", "#222222", "#1f77b4"
_DPI = 110


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)


def error_bars(report: dict, path: Path) -> None:
    """Grouped bars of the held-out mean and per-axis errors (mm), the from-scratch fit and the limit as lines."""
    rows = [("before (served)", report["before"], BEFORE), ("before (tared)", report["before_tared"], TARED)]
    rows.append(("after", report["after"], AFTER))
    labels = ["mean distance", "x", "y", "z"]
    fig = Figure(figsize=(7.0, 3.8))
    ax = fig.add_subplot()
    width = 0.8 / len(rows)
    for i, (name, metrics, colour) in enumerate(rows):
        values = [metrics["mean_distance_mm"], *(metrics["mae_mm"][a] for a in "xyz")]
        bars = ax.bar(np.arange(4) + (i - 1) * width, values, width, label=name, color=colour)
        ax.bar_label(bars, fmt="%.2f", fontsize=7, padding=1)
    scratch = report.get("from_scratch_mm") or {}
    if scratch:
        name = min(scratch, key=scratch.get)
        ax.axhline(scratch[name], color=SCRATCH, ls="--", lw=1, label=f"best from scratch ({name}), mean")
    top = max(report["before"]["mean_distance_mm"], report["before_tared"]["mean_distance_mm"]) * 1.25
    if report["threshold_mm"] <= 2 * top:  # the limit is drawn when it is on the same scale
        ax.axhline(report["threshold_mm"], color="black", lw=1.2, label=f"PASS limit {report['threshold_mm']:g} mm")
    ax.set_xticks(np.arange(4), labels)
    ax.set_ylabel("held-out error (mm)")
    ax.set_title(f"patch {report['patch_id']}: {report['verdict']}")
    ax.legend(fontsize=8)
    _save(fig, path)


def typical_indices(truth: np.ndarray) -> list[int]:
    """Held-out samples at the 50th, 75th and 95th percentile of deformation (rms z), without repeats."""
    amplitude = np.sqrt((truth[:, :, 2] ** 2).mean(axis=1))  # (B,)
    order = np.argsort(amplitude)
    positions = sorted({int(round(q * (len(order) - 1))) for q in (0.5, 0.75, 0.95)})  # fewer for tiny sets
    return [int(order[p]) for p in positions]


def typical_shapes(
    truth: np.ndarray, before: np.ndarray, after: np.ndarray, path: Path, numbers: np.ndarray | None = None
) -> list[dict]:
    """z (mm) against x (mm) along each grid row for three typical held-out shapes; inputs (B, 20, 3).

    Returns, per sample drawn: its index, its error before and after (mm) and a comment where adapting made
    it worse."""
    picks = typical_indices(truth)
    fig = Figure(figsize=(4.0 * len(picks), 3.6))
    drawn = []
    for p, index in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), p + 1)
        for shape, colour, style, name in (
            (truth[index], TRUTH, "-", "truth (stereo)"),
            (before[index], BEFORE, "--", "before"),
            (after[index], AFTER, "-", "after"),
        ):
            for row in range(4):  # points row+1, row+5, ...: the 5 points along the long side
                ax.plot(
                    shape[row::4, 0], shape[row::4, 2], style, color=colour, lw=1.4, label=name if row == 0 else None
                )
        err_b = float(np.linalg.norm(before[index] - truth[index], axis=1).mean())
        err_a = float(np.linalg.norm(after[index] - truth[index], axis=1).mean())
        number = int(index if numbers is None else numbers[index])  # the sample's number in the session
        ax.set_title(f"held-out sample {number}: {err_b:.2f} → {err_a:.2f} mm", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("z (mm)")
        ax.grid(alpha=0.3)
        if p == 0:
            ax.legend(fontsize=7)
        comment = ""
        if err_a > err_b:
            comment = (
                f"worse after adapting by {err_a - err_b:.2f} mm: single samples vary; the verdict rests on the"
                " mean over every held-out sample"
            )
        drawn.append({"index": number, "before_mm": round(err_b, 4), "after_mm": round(err_a, 4), "comment": comment})
    _save(fig, path)
    return drawn


def point_errors(truth: np.ndarray, before: np.ndarray, after: np.ndarray, path: Path) -> dict[str, list[float]]:
    """Per-point mean error maps (before | after) on the 5 × 4 grid, one colour scale; returns both (20 each, mm)."""
    per_point = {
        "before": np.linalg.norm(before - truth, axis=2).mean(axis=0),
        "after": np.linalg.norm(after - truth, axis=2).mean(axis=0),
    }
    top = max(float(v.max()) for v in per_point.values()) or 1.0
    fig = Figure(figsize=(8.0, 3.4), layout="constrained")
    for m, (name, errors) in enumerate(per_point.items()):
        ax = fig.add_subplot(1, 2, m + 1)
        grid = errors.reshape(5, 4).T  # (rows 4, columns 5): point k at column k // 4, row k % 4
        image = ax.imshow(grid, cmap="Reds", vmin=0, vmax=top, origin="lower")
        for k, e in enumerate(errors):
            col, row = divmod(k, 4)
            colour = "white" if e > 0.6 * top else "black"
            ax.text(col, row, f"{k + 1}\n{e:.2f}", ha="center", va="center", fontsize=7, color=colour)
        ax.set_title(f"{name}: mean {errors.mean():.2f} mm", fontsize=9)
        ax.set_xticks(range(5), [f"{12 * (c - 2):+d}" for c in range(5)])
        ax.set_yticks(range(4), [f"{12 * (r - 1.5):+.0f}" for r in range(4)])
        ax.set_xlabel("x of the column (mm)")
        if m == 0:
            ax.set_ylabel("y of the row (mm)")
    fig.colorbar(image, ax=fig.axes, label="mean point error (mm)", shrink=0.9)
    fig.savefig(path, dpi=_DPI)
    return {k: np.round(v, 4).tolist() for k, v in per_point.items()}


def gauge_ranges(counts: np.ndarray, rest: np.ndarray | None, path: Path) -> list[dict]:
    """Box plot of each gauge's tared readings over the session (counts (B, 6)); returns each gauge's spread."""
    tared = counts - (rest if rest is not None else np.median(counts, axis=0))
    fig = Figure(figsize=(7.0, 3.4))
    ax = fig.add_subplot()
    ax.boxplot([tared[:, g] for g in range(tared.shape[1])], whis=GAUGE_PERCENTILES, showfliers=False)
    ax.set_xticks(range(1, tared.shape[1] + 1), [f"gauge {g}" for g in range(tared.shape[1])])
    ax.set_ylabel("reading − rest (counts)")
    ax.set_title("each gauge's readings over the session (box: quartiles, whiskers: 1–99 %)", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    _save(fig, path)
    return [
        {
            "gauge": g,  # 0..5, as the socket API, `shapesense watch` and --exclude-gauge number them
            "p1_counts": int(np.percentile(tared[:, g], GAUGE_PERCENTILES[0])),
            "p99_counts": int(np.percentile(tared[:, g], GAUGE_PERCENTILES[1])),
            "range_counts": int(np.ptp(np.percentile(tared[:, g], GAUGE_PERCENTILES))),
        }
        for g in range(tared.shape[1])
    ]
