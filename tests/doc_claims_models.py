"""The model's doc in numbers: models/MODEL.md (tests/doc_claim.py)."""

from __future__ import annotations

import inspect

from doc_claim import Claim, asserted_constant, module

MODEL = "models/MODEL.md"


def claims() -> list[Claim]:
    """Every claim of models/MODEL.md."""
    pc, grid, train = module("host.protocol_constants"), module("host.point_grid"), module("models.train")
    adapt, recal, health = module("models.adapt"), module("models.recalibration"), module("host.gauge_health")
    bench, timing, degraded, install = (
        module("benchmarks.adaptation"),
        module("benchmarks.adaptation_timing"),
        module("benchmarks.degraded_inference"),
        module("benchmarks.commission_install"),
    )
    channels = lambda: (pc.CHANNELS,)  # noqa: E731 (the 6 × 6 of a recalibration, and the like)
    jacobian_samples = inspect.signature(recal.recalibration_fit).parameters["jacobian_samples"].default
    return [
        Claim(MODEL, "| the 6 × 6 + offset input recalibration", channels, "CHANNELS"),
        Claim(MODEL, "per-channel and 6 × 6 recalibration", channels, "CHANNELS"),
        Claim(MODEL, "on the fixed 4 × 5 grid", lambda: (grid.ROWS,), "host/point_grid.py"),
        Claim(
            MODEL,
            "`quick` (12 epochs, 8 × 5), `ci` (4 epochs, 3 × 2)",
            lambda: (train.PRESETS["quick"][1], train.PRESETS["ci"][1]),
            "models/train.py PRESETS",
        ),
        Claim(
            MODEL,
            "10 % of its training split",
            lambda: (100 * adapt.AdaptConfig.data_ratio,),
            "AdaptConfig.data_ratio",
        ),
        Claim(MODEL, "(A 6 × 6: gains and cross-talk", channels, "CHANNELS"),
        Claim(
            MODEL,
            "(within 5 % of forward-mode autodiff, tested)",
            lambda: tuple(100 * v for v in asserted_constant("tests/models/test_fitted_forms.py", "JACOBIAN_WITHIN")),
            "what test_adaptation.py asserts",
        ),
        Claim(
            MODEL,
            "a fresh draw of 160 samples (one batched forward of 6 × 160",
            lambda: (pc.CHANNELS,),
            f"CHANNELS; {jacobian_samples} samples: fit_recalibration's jacobian_samples",
        ),
        Claim(MODEL, "(a 6 × 6 + offset recalibration from the identity", channels, "CHANNELS"),
        Claim(
            MODEL,
            "once such a step fails or gains under 0.1 %, up to two",
            lambda: (100 * recal.SMALL_GAIN,),
            "models/recalibration.py SMALL_GAIN",
        ),
        Claim(MODEL, "`output_mean_mm` (20 × 3)", lambda: (grid.COLUMNS * grid.ROWS,), "the 20 feature points"),
        Claim(MODEL, "the patch's rest reading (6 counts", channels, "CHANNELS"),
        Claim(MODEL, "strain stream (6 counts, fourth differences)", channels, "CHANNELS"),
        Claim(
            MODEL,
            "else against its default of 150 counts",
            lambda: (health.DEFAULT_NOISE_COUNTS,),
            "host/gauge_health.py DEFAULT_NOISE_COUNTS",
        ),
        Claim(MODEL, "mean (6) and covariance (6 × 6)", channels, "CHANNELS"),
        Claim(
            MODEL,
            "labels with the stereo rig's noise (0.06 mm per coordinate)",
            lambda: (bench.LABEL_NOISE_MM,),
            "benchmarks/adaptation.py",
        ),
        Claim(
            MODEL,
            "≤ 5 % worse; - time, 510 samples of c on this 2-core machine: the winner's fit < 1 s, `auto` < 3 s,"
            " `shapesense adapt` command to ONNX written < 2 s",
            lambda: (
                100 * (bench.TARGETS["best_method_worst"] - 1),
                timing.TARGETS_S["winner_fit_median_s"],
                timing.TARGETS_S["auto_median_s"],
                timing.TARGETS_S["adapt_command_median_s"],
            ),
            "benchmarks/adaptation.py TARGETS, adaptation_timing.py TARGETS_S",
        ),
        Claim(
            MODEL,
            "a fresh venv with `.[commission]`) ≤ 350 MB on disk",
            lambda: (install.TARGETS["commission_install_mb"],),
            "benchmarks/commission_install.py TARGETS",
        ),
        Claim(
            MODEL,
            "one gauge out ≤ 2× the six-gauge error",
            lambda: (degraded.TARGET_ONE_RATIO,),
            "benchmarks/degraded_inference.py",
        ),
    ]
