"""Commissioning steps after collection: adapt (auto: the method cross-validation picks), verify, install.

Verdict, on the held-out part of the collected samples (never used by the adaptation or its selection):
PASS when the adapted model's mean point error is at most the technician's `max_error_mm` (default
PASS_THRESHOLD_MM, the paper's "under 5 mm" criterion) *and* it is better than the best from-scratch fit
of the same samples (a quadratic ridge, a small MLP) *and* (with the collected samples) at least
MIN_CELL_SAMPLES distinct samples in every family × level cell the technician is asked for (a PASS covers
the whole range, not the mild shapes a session happened to hold) *and* every gauge followed the patch (its
readings span at least DEAD_GAUGE_FRACTION of the median gauge's). Not beating a from-scratch fit means something went
wrong (the wrong base, a patch far from it, bad labels): the report says which rule failed. A FAIL is not
installed unless forced.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from shapesense.calibration import report_html, report_plots
from shapesense.calibration.coverage import ASKED, LEVELS, Coverage, cell_name
from shapesense.calibration.range_figure import over_range
from shapesense.host import model_card as mc
from shapesense.models.adapt import AdaptConfig, adapt_and_save, choose_samples
from shapesense.models.dataset import Dataset
from shapesense.models.model_files import ADAPTED_FILES
from shapesense.models.time_blocks import BLOCK_S, block_length, blocks_of

PASS_THRESHOLD_MM = 5.0
MIN_CELL_SAMPLES = 3  # distinct samples in each family × level cell asked for (coverage.ASKED, levels 1..5)
# A gauge whose readings span less than this fraction of the median gauge's over a session did not follow
# the patch. On the twin the six gauges' spans differ by up to ~50x in a short, one-family recording (a
# corner lift barely reaches the far gauges); a stuck or open channel spans its noise, a few hundred counts
# against hundreds of thousands.
DEAD_GAUGE_FRACTION = 0.005
# Held-out errors are measured against labels that are themselves off by about this much (the stereo labels'
# mean error on the twin's renders: benchmarks/results/labelling.md, 0.022 mm): a from-scratch fit closer
# than this to the adapted model is not told apart from it by them, and does not fail the verdict.
LABEL_RESOLUTION_MM = 0.02


def adapt_session(
    dataset: Dataset,
    base: Path,
    out: Path,
    rest_counts: np.ndarray | None = None,
    method: str = "auto",
    noise_counts: np.ndarray | None = None,
    excluded_gauges: tuple[int, ...] = (),
) -> dict:
    """Adapts on the collected samples' training split (80 %), holding out 10 % for verification.

    rest_counts: the session's rest reading; inputs are tared with it and the card carries it to the daemon.
    noise_counts: each gauge's noise in the session's strain stream; the card carries it to the daemon's
    gauge health (its `noisy` baseline). excluded_gauges: channels the technician left out at collection
    (calibration/gauge_check.py): filled from the others, in the fit and in the daemon.
    """
    if len(dataset) < 20:
        raise ValueError(f"only {len(dataset)} samples collected; at least 20 are needed to adapt and verify")
    config = AdaptConfig(method=method, data_ratio=1.0, block_s=BLOCK_S)  # whole stretches held out
    return adapt_and_save(base, dataset, out, config, rest_counts, noise_counts, excluded_gauges)


def judge(
    after_mm: float,
    scratch_mm: dict[str, float] | None,
    max_error_mm: float,
    cell_counts: dict[str, list[int]] | None = None,
    min_cell_samples: int = MIN_CELL_SAMPLES,
    installed: str | None = None,
    gauge_ranges: list[float] | None = None,
    excluded: tuple[int, ...] = (),
    scratch_uncertainty_mm: dict[str, float] | None = None,
    beyond_range: list[str] | None = None,
    compared_mm: float | None = None,
) -> tuple[str, list[str]]:
    """(verdict, reasons, each with the next action): PASS needs after ≤ max_error_mm, after < every
    from-scratch fit's held-out error and, when cell_counts ({family: samples at levels 1..5}) are given,
    min_cell_samples in each cell of the families asked for.

    installed: the installed method's name; a from-scratch fit that *is* the installed model (auto picked
    it by cross-validation) is not compared with itself. gauge_ranges: each gauge's 1–99 % range of readings
    over the session (counts); a gauge under DEAD_GAUGE_FRACTION of the median range did not follow the patch.
    excluded: channels (0..5) the technician left out (calibration/gauge_check.py): not judged.
    scratch_uncertainty_mm: per from-scratch fit, the standard error of the paired held-out difference; the
    adapted model fails the comparison only when the fit is better by more than twice it (a held-out set of a
    few stretches cannot tell 0.269 from 0.264 mm), and never by less than LABEL_RESOLUTION_MM (nor can
    labels that are that far off themselves).
    beyond_range: cells ('twist L5') the patch's gauges read saturated (coverage.beyond_range): not required.
    compared_mm: the adapted model's figure that scratch_mm's are on the same footing with (held out, every
    level weighted alike: verify's range comparison); after_mm when None.
    """
    scratch_mm = {k: v for k, v in (scratch_mm or {}).items() if k != installed}
    reasons = []
    if not after_mm <= max_error_mm:
        reasons.append(
            f"held-out error {after_mm:.3f} mm is above the limit of {max_error_mm:g} mm: re-run the rig check"
            " (`shapesense calibrate stereo`, then collect again), check the gauges, or try another base model"
        )
    thin = {
        f: [
            lv
            for lv, n in enumerate(counts, start=1)
            if n < min_cell_samples and cell_name(f, lv) not in (beyond_range or ())
        ]
        for f, counts in (cell_counts or {}).items()
        if f in ASKED
    }
    thin = {f: levels for f, levels in thin.items() if levels}
    if thin:
        listed = "; ".join(f"{f.replace('_', ' ')} L{','.join(map(str, levels))}" for f, levels in thin.items())
        reasons.append(
            f"too few samples of {listed}; at least {min_cell_samples} of each family at each level are needed, or"
            " the model is verified only for the milder shapes collected: collect more of them (`shapesense"
            " commission collect` with the same --session resumes), then adapt and verify"
        )
    if gauge_ranges:
        median = float(np.median([r for g, r in enumerate(gauge_ranges) if g not in excluded] or gauge_ranges))
        for g, spread in enumerate(gauge_ranges):
            if spread < DEAD_GAUGE_FRACTION * median and g not in excluded:
                reasons.append(
                    f"gauge {g} barely moved over the session ({spread:.0f} counts between its 1st and 99th"
                    f" percentile, the median gauge {median:.0f}): it is stuck, open or unbonded; check its bond"
                    " and leads (`shapesense watch` shows each channel), then collect again, or leave it out with"
                    f" --exclude-gauge {g}"
                )
    if scratch_mm:
        name = min(scratch_mm, key=scratch_mm.get)
        uncertainty = (scratch_uncertainty_mm or {}).get(name)
        margin = max(2 * uncertainty if uncertainty is not None else 0.0, LABEL_RESOLUTION_MM)
        adapted_mm = after_mm if compared_mm is None else compared_mm
        if not adapted_mm < scratch_mm[name] + margin:
            beyond = f", by more than {margin:.3f} mm: twice its uncertainty and at least the labels' resolution"
            footing = "" if compared_mm is None else ", held out, every level weighted alike"
            reasons.append(
                f"the adapted model ({adapted_mm:.3f} mm{footing}) is not better than a {name} fitted from scratch on"
                f" the same samples ({scratch_mm[name]:.3f} mm{beyond}): check the base model, the labels and the"
                " gauges"
            )
    return ("PASS" if not reasons else "FAIL"), reasons


def verify(
    model_dir: Path,
    report_dir: Path,
    dataset: Dataset | None = None,
    base: Path | None = None,
    max_error_mm: float = PASS_THRESHOLD_MM,
    min_cell_samples: int = MIN_CELL_SAMPLES,
    served: Path | None = None,
) -> dict:
    """Writes report.json, report.html and the plots for the adapted model; returns the report with its verdict.

    With the collected dataset and the base model, the report also has the typical-shape and per-point
    plots of the held-out samples (the same split the adaptation held out) and the coverage of families
    and levels; without them, the figures come from the adapted model's card alone. served: the model the
    daemon serves this patch now (an earlier commissioning's, in the registry), when there is one: "before"
    is that model, else the base with its own card's tare (what a new patch gets).
    """
    card = json.loads((model_dir / "card.json").read_text())
    adaptation = card["metrics"]["adaptation"]
    before, after = adaptation["before"], adaptation["after"]
    scratch = {k: v["mean_distance_mm"] for k, v in (adaptation.get("from_scratch") or {}).items()}
    paired = {k: v.get("paired_standard_error_mm") for k, v in (adaptation.get("from_scratch") or {}).items()}
    report_dir.mkdir(parents=True, exist_ok=True)
    held_out = {}
    if dataset is not None and base is not None:
        held_out = _held_out_plots(model_dir, base, dataset, adaptation, report_dir, served, min_cell_samples)
    compared, judged, judged_paired = None, scratch, paired
    if held_out:  # the from-scratch fits against the installed model over the range the card claims
        compared, judged, judged_paired = over_the_range(held_out.pop("held_out_errors"), adaptation, scratch, paired)
    cells = {f: held_out["coverage"][f] for f in ASKED} if held_out else None
    spans = [g["range_counts"] for g in held_out["gauges"]] if held_out else None
    beyond = list((dataset.metadata.get("beyond_range") or []) if dataset is not None else [])
    verdict, reasons = judge(
        after["mean_distance_mm"],
        judged,
        max_error_mm,
        cells,
        min_cell_samples,
        adaptation.get("installed"),
        spans,
        tuple(card.get(mc.EXCLUDED_GAUGES) or ()),
        {k: v for k, v in judged_paired.items() if v is not None},
        beyond,
        compared,
    )
    report = {
        "patch_id": card.get(mc.ARRAY_ID),
        "model_id": card[mc.MODEL_ID],
        "verdict": verdict,
        "verdict_reasons": reasons,
        "excluded_gauges": card.get(mc.EXCLUDED_GAUGES) or [],
        "threshold_mm": max_error_mm,
        "method": adaptation.get("installed", "paper"),
        "selection": adaptation.get("selection"),
        "from_scratch_mm": scratch,
        "from_scratch_over_range_mm": judged if compared is not None else None,  # what the verdict compared
        "samples_adapted": adaptation["samples"],
        "samples_held_out": adaptation["held_out"],
        # before: what the daemon served this patch before (the base with its own card's tare), when the
        # samples are at hand; before_tared: the base tared with this session's rest reading
        "before": held_out.pop("before_served", before),
        "before_tared": before,
        "after": after,
        "reported": reported_figure(adaptation, held_out.pop("pooled", None)),
        "fraction_under_5mm": {"before": before["samples_under_5mm"], "after": after["samples_under_5mm"]},
        "finetune_s": adaptation["finetune_s"],
        "min_cell_samples": min_cell_samples,
        "beyond_range": beyond,  # cells the gauges read saturated: outside the range the model is verified for
    }
    report_plots.error_bars(report, report_dir / "errors.png")
    report.update(held_out)
    tmp = report_dir / "report.json.tmp"
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(report_dir / "report.json")
    report_html.write(report, report_dir)
    return report


def over_the_range(held_out: tuple, adaptation: dict, scratch: dict, paired: dict) -> tuple[float | None, dict, dict]:
    """(the installed model's held-out error with every level weighted alike, the from-scratch fits' on the
    same footing, the standard errors of their differences), from held_out: (the installed model's errors
    (T,) mm, the labelled shapes (T, 20, 3), their time blocks (T,)) and the fits' per-sample held-out
    errors in the card. A session holds mostly mild shapes, where a fit from scratch does as well as any;
    the card claims every level. (None, scratch, paired) unchanged when the card has no per-sample errors."""
    errors, points, blocks = held_out
    fits = {k: np.asarray(v.get("per_sample_mm") or []) for k, v in (adaptation.get("from_scratch") or {}).items()}
    if not fits or any(len(e) != len(errors) for e in fits.values()) or not len(errors):
        return None, scratch, paired
    installed = over_range(errors, points, blocks)
    if not installed["per_level"]:
        return None, scratch, paired
    differences = {k: over_range(errors - e, points, blocks) for k, e in fits.items()}  # the figure is linear
    weighted = {k: installed["mean_distance_mm"] - d["mean_distance_mm"] for k, d in differences.items()}
    spread = {k: d["standard_error_mm"] for k, d in differences.items()}
    spread = {k: paired.get(k) if v is None else v for k, v in spread.items()}  # too few blocks to redraw
    return installed["mean_distance_mm"], weighted, spread


def reported_figure(adaptation: dict, pooled: tuple | None = None) -> dict:
    """The commissioning's figure: every sample's error when it was not fitted on, pooled: the installed
    method's cross-validated error (folds of whole time blocks) on the adaptation samples and the held-out
    blocks' error; with its standard error. Held-out blocks alone are a few stretches of a session (5–7 here),
    one fold or fold-over in them moves the mean by half; the folds see every sample once.

    pooled: (errors (N,) mm, labelled shapes (N, 20, 3), time blocks (N,)) of the adaptation samples (their
    out-of-fold errors, in order) then the held-out ones: the figure then weighs every level L1–L5 alike
    (range_figure.over_range), as the card claims the range; a session holds mostly mild shapes."""
    after, selection = adaptation["after"], adaptation.get("selection") or {}
    held, held_n = after["mean_distance_mm"], adaptation["held_out"]
    held_se = (after.get("by_block") or {}).get("standard_error_mm")
    winner = selection.get("winner")
    scored = (selection.get("candidates") or {}).get(winner) or (selection.get("blends_top") or {}).get(winner)
    if not scored or not selection.get("folds"):  # a method given with --method: no cross-validation
        return {"mean_distance_mm": held, "standard_error_mm": held_se, "from": "held-out blocks"}
    n, folds = adaptation["samples"], selection["folds"]
    source = f"{folds}-fold cross-validation by time blocks on {n} samples and {held_n} held-out samples"
    if pooled is not None and len(pooled[0]) == n + held_n:
        figure = over_range(*pooled)
        if figure["per_level"]:
            return {
                "mean_distance_mm": figure["mean_distance_mm"],
                "standard_error_mm": figure["standard_error_mm"],
                "per_level": figure["per_level"],
                "missing": figure["missing"],
                "from": f"{source}, every level L1–L5 weighted alike",
            }
    mean = (n * scored["mean_mm"] + held_n * held) / (n + held_n)
    cv_se = scored["std_mm"] / np.sqrt(folds)
    parts = [(n * cv_se) ** 2] + ([(held_n * held_se) ** 2] if held_se is not None else [])
    return {
        "mean_distance_mm": float(mean),
        "standard_error_mm": float(np.sqrt(sum(parts)) / (n + held_n)),
        "from": source,
    }


def _held_out_plots(
    model_dir: Path,
    base: Path,
    dataset: Dataset,
    adaptation: dict,
    report_dir: Path,
    served_dir: Path | None,
    min_cell_samples: int,
) -> dict:
    """Typical shapes and per-point errors on the held-out samples (before: what the daemon served), the
    collection's coverage, and every sample's error when not fitted on (`pooled`, for reported_figure)."""
    from shapesense.models.evaluate import OnnxModel, metrics_of

    config = adaptation["config"]
    adapt_idx, test_idx = choose_samples(dataset, AdaptConfig(**config))
    test = dataset.subset(test_idx)
    adapted = OnnxModel(model_dir)  # the daemon's runtime, with the card's tare
    earlier = served_dir is not None and (served_dir / "model.onnx").exists()
    served_model = OnnxModel(served_dir if earlier else base)  # with its own card's tare, as the daemon runs it
    before = served_model.predict(test.strain_counts)  # (B, 20, 3) mm: what the daemon served
    after = adapted.predict(test.strain_counts)
    shapes_png = report_dir / "shapes.png"
    typical = report_plots.typical_shapes(test.points_mm, before, after, shapes_png, numbers=test_idx)
    per_point = report_plots.point_errors(test.points_mm, before, after, report_dir / "point_errors.png")
    gauges = report_plots.gauge_ranges(dataset.strain_counts, adapted.model.card_tare, report_dir / "gauges.png")
    noise = adapted.model.card.get(mc.NOISE_COUNTS)
    for gauge in gauges:  # the session's noise per gauge, when the collection measured it
        gauge["noise_counts"] = None if noise is None else round(float(noise[gauge["gauge"]]), 1)
    coverage = Coverage(len(dataset), per_cell=min_cell_samples)
    beyond = set(dataset.metadata.get("beyond_range") or ())
    coverage.beyond = {(f, lv) for f in ASKED for lv in range(1, LEVELS + 1) if cell_name(f, lv) in beyond}
    for points in dataset.points_mm:
        coverage.add(points)
    errors = np.linalg.norm(after - test.points_mm, axis=-1).mean(axis=1)  # (T,) mm
    length = block_length(dataset.timestamps_s, config.get("block_s") or BLOCK_S)
    blocks = blocks_of(test.timestamps_s, length)
    out_of_fold = (adaptation.get("selection") or {}).get("winner_out_of_fold_mm")
    pooled = None
    if out_of_fold is not None and len(out_of_fold) == len(adapt_idx):  # the adaptation samples, then held out
        order = np.r_[adapt_idx, test_idx]
        pooled = (np.r_[out_of_fold, errors], dataset.points_mm[order], blocks_of(dataset.timestamps_s[order], length))
    return {
        "pooled": pooled,
        "held_out_errors": (errors, test.points_mm, blocks),
        "after_over_range": over_range(errors, test.points_mm, blocks),
        "typical_samples": [t["index"] for t in typical],
        "typical": typical,
        "gauges": gauges,
        "point_error_mm": per_point,
        "coverage": coverage.table(),
        "coverage_missing": coverage.guidance(limit=10),
        "before_served": metrics_of(before, test.points_mm),
        "before_model": served_model.model.model_id,
    }


def install(model_dir: Path, registry: Path, patch_id: str, report: dict, force: bool = False) -> Path:
    """Installs the adapted model as registry/<patch_id>/ atomically; refuses a FAIL unless forced."""
    if report["verdict"] != "PASS" and not force:
        raise ValueError(f"verdict {report['verdict']}: not installed (use --force to install anyway)")
    if not patch_id:
        raise ValueError("the patch has no id: set one (SET_PATCH_ID) before installing its model")
    target = registry / patch_id
    target.mkdir(parents=True, exist_ok=True)
    (target / "model.pt").unlink(missing_ok=True)  # an earlier version's torch weights: not this model's
    for name in ADAPTED_FILES:  # model.onnx last: the daemon watches it
        fd, tmp = tempfile.mkstemp(dir=target, prefix=f".{name}.")
        os.close(fd)
        shutil.copyfile(model_dir / name, tmp)
        os.chmod(tmp, 0o644)  # readable by the daemon's user
        os.replace(tmp, target / name)
    return target / "model.onnx"
