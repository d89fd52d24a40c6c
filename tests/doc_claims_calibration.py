"""The technician's docs in numbers: calibration/JIG.md and calibration/README.md (tests/doc_claim.py)."""

from __future__ import annotations

from doc_claim import Claim, asserted_constant, module

JIG = "calibration/JIG.md"
README = "calibration/README.md"


def _jig():
    return module("calibration.jig.formers").Jig.load()


def _radius(former_id: int) -> float:
    return abs(_jig().former(former_id).radius_mm)


def claims() -> list[Claim]:
    """Every claim of the jig's doc."""
    session, commission = module("calibration.jig.session"), module("calibration.jig.commission")
    twin = module("sim.physics.jig")
    plate, bench = module("sim.physics.plate"), module("benchmarks.jig_commissioning")
    test = "tests/calibration/test_jig_commissioning.py"
    jig = _jig()
    return [
        Claim(JIG, "a 6 × 6 + offset map", lambda: (module("host.protocol_constants").CHANNELS,), "CHANNELS"),
        Claim(
            JIG,
            "| 2, 3 | long trough / ridge, R 80 mm (across the patch's 65 mm side) | | 4, 5 | short trough / ridge,"
            " R 80 mm | | 6, 7 | diagonal trough (+45°) / ridge (−45°), R 90 mm | | 8–11 | edge formers: flat to 4 mm"
            " past the centre, then a R 80 mm trough, towards +long, −long, +short, −short | | 12 | long ridge,"
            " R 140 mm |",
            lambda: (
                _radius(2),
                plate.PLATE_LENGTH_MM,
                _radius(4),
                _radius(6),
                jig.former(8).arc_from_mm,
                _radius(8),
                _radius(12),
            ),
            "calibration/jig/jig.json",
        ),
        Claim(
            JIG,
            "its mid-surface is the arc at |R| ∓ 0.3 mm",
            lambda: (plate.PLATE_THICKNESS_MM / 2,),
            "half the patch's thickness",
        ),
        Claim(
            JIG,
            "The patch sits in a recess 1 mm larger than it on every side with a 1.5 mm rim: placement within 1 mm"
            " and about 2°. Radii are 80 mm and more",
            lambda: (
                jig.pocket_clearance_mm,
                jig.rim_height_mm,
                jig.tolerance["offset_mm"],
                min(abs(f.radius_mm) for f in jig.formers if f.radius_mm),
            ),
            "jig.json",
        ),
        Claim(JIG, "press it into the recess and hold 2 s", lambda: (jig.hold_s,), "jig.json hold_s"),
        Claim(
            JIG,
            "(30 000 counts from the last press), no channel spans more than 3000 counts over 0.25 s for 1.5 s",
            lambda: (
                session.MOVED_COUNTS,
                session.STEADY_RANGE_COUNTS,
                session.STEADY_WINDOW_S,
                session.STEADY_FRACTION * jig.hold_s,
            ),
            "calibration/jig/session.py",
        ),
        Claim(
            JIG,
            "more than 1.5 mm from its former's shape",
            lambda: (session.MAP_CHECK_MM,),
            "session.py MAP_CHECK_MM",
        ),
        Claim(
            JIG,
            "a later flat press more than 20 % of the gentlest former's strain",
            lambda: (100 * session.FLAT_RATIO,),
            "session.py FLAT_RATIO",
        ),
        Claim(
            JIG,
            "4 × the median former's (and 1 mm)",
            lambda: (commission.CONSISTENT_FACTOR, commission.CONSISTENT_FLOOR_MM),
            "calibration/jig/commission.py",
        ),
        Claim(
            JIG,
            '"on bends of R 80–140 mm"',
            lambda: tuple(
                f(abs(f_.radius_mm) for f_ in jig.formers if f_.kind in module("calibration.jig.formers").BEND_KINDS)
                for f in (min, max)
            ),
            "the whole-width formers' radii (Jig.radii_mm)",
        ),
        Claim(
            JIG,
            "A full session: 12 formers × 3 presses × (2 s hold + 4 s move) = 216 s",
            lambda: (jig.hold_s, jig.move_s, jig.session_s()),
            "jig.json, Jig.session_s",
        ),
        Claim(
            JIG,
            "(rotation uniform in ±2°, offset uniform in a 1 mm disc",
            lambda: (jig.tolerance["offset_mm"],),
            "the jig's tolerance, as sim/physics/jig.py draws it",
        ),
        Claim(
            JIG,
            "(98–100 % of the curvature, the ends lifting off over up to 6 mm)",
            lambda: (100 * twin.CONFORMITY[0], 100 * twin.CONFORMITY[1], twin.EDGE_LIFT_MM),
            "sim/physics/jig.py",
        ),
        Claim(
            JIG,
            "follows 20–60 % of the curvature",
            lambda: tuple(100 * v for v in twin.LOOSE_CONFORMITY),
            "sim/physics/jig.py LOOSE_CONFORMITY",
        ),
        Claim(
            JIG,
            "at 1, 2 and 5 presses per former and at 0.5 mm / 1°, 1 mm / 2° and 2 mm / 5° placement",
            lambda: tuple(t[0] for t in bench.TOLERANCES),
            "benchmarks/jig_commissioning.py TOLERANCES",
        ),
        Claim(
            JIG,
            "with 12 formers × 3 presses at 1 mm / 2°",
            lambda: (jig.tolerance["offset_mm"],),
            "the jig's tolerance (the benchmark's MAIN setting)",
        ),
        Claim(
            JIG,
            "(12 × 3 × (2 s + 4 s) = 216 s of guidance)",
            lambda: (len(jig.formers), jig.presses, jig.hold_s, jig.move_s, jig.session_s()),
            "jig.json, Jig.session_s",
        ),
        Claim(
            JIG,
            "placement within 2 mm / 5° costs little (the 1×/2×/5×",
            lambda: (bench.TOLERANCES[-1][0], bench.PRESSES[0]),
            "the benchmark's widest tolerance, its presses",
        ),
        Claim(
            JIG,
            "within 0.35 mm and 0.85× the base tared",
            lambda: (*asserted_constant(test, "INSTALLED_MM"), *asserted_constant(test, "INSTALLED_OVER_TARED")),
            "what the end-to-end test asserts",
        ),
    ]


def readme_claims() -> list[Claim]:
    """Every claim of calibration/README.md."""
    stereo, gt, rules = (
        module("calibration.stereo"),
        module("calibration.ground_truth"),
        module("calibration.sample_rules"),
    )
    rig, gauge, recorder, coll = (
        module("calibration.rig_check"),
        module("calibration.gauge_check"),
        module("calibration.strain_recorder"),
        module("calibration.collect"),
    )
    blocks, verdict, cover, grid = (
        module("models.time_blocks"),
        module("calibration.commission"),
        module("calibration.coverage"),
        module("host.point_grid"),
    )
    plots, labelling, plate = (
        module("calibration.report_plots"),
        module("benchmarks.labelling"),
        module("sim.physics.plate"),
    )
    commissioning, coverage_test = "tests/calibration/test_commissioning.py", "tests/calibration/test_coverage.py"
    jig = _jig()
    bends = [abs(f.radius_mm) for f in jig.formers if f.kind in module("calibration.jig.formers").BEND_KINDS]
    return [
        Claim(README, "(3–11 px half-size", lambda: gt.SUBPIX_HALF_WINDOW_PX, "ground_truth.py"),
        Claim(
            README,
            "| stereo RMS | ≤ 0.5 px | beyond this the triangulated labels lose the 0.2 mm the commissioning needs |"
            " | coverage | ≥ 25 % of a 10 × 10 grid",
            lambda: (
                stereo.MAX_STEREO_RMS_PX,
                labelling.TARGET_ERROR_MM,
                100 * stereo.MIN_COVERAGE,
                stereo.COVERAGE_GRID,
            ),
            "calibration/stereo.py's gates, the labelling target",
        ),
        Claim(
            README,
            "scaled to ~320 px wide (the SB detector at ~427 px",
            lambda: tuple(width for _, width in gt.ROUGH_PASSES),
            "ground_truth.py ROUGH_PASSES",
        ),
        Claim(README, "it has 6 × 5 squares", lambda: (gt.PATTERN[0] + 1,), "the checker's inner corners, + 1"),
        Claim(
            README,
            "(x along the 65 mm side, y along the 53 mm side",
            lambda: (plate.PLATE_LENGTH_MM, plate.PLATE_WIDTH_MM),
            "sim/physics/plate.py",
        ),
        Claim(
            README,
            "Target: ≥ 15 pairs/s at ≤ 0.2 mm label error",
            lambda: (labelling.TARGET_ERROR_MM,),
            "benchmarks/labelling.py",
        ),
        Claim(README, "(largest |z| under 0.2 mm)", lambda: (rules.REST_FLAT_MM,), "sample_rules.REST_FLAT_MM"),
        Claim(README, "that bracket it within 50 ms", lambda: (1000 * rules.MAX_GAP_S,), "sample_rules.MAX_GAP_S"),
        Claim(README, "`--max-speed`, 4 mm/s by default", lambda: (rules.HOLD_SPEED_MM_S,), "sample_rules"),
        Claim(
            README,
            "held-still frames read saturated in 98 % of 50 or more",
            lambda: (100 * rules.BEYOND_RANGE_SHARE,),
            "sample_rules.BEYOND_RANGE_SHARE",
        ),
        Claim(
            README,
            "clock-sync error median under 2 ms, at most 10 ms",
            lambda: tuple(1000 * v for v in asserted_constant(commissioning, "SYNC_MEDIAN_S, SYNC_MAX_S")),
            "what the commissioning test asserts",
        ),
        Claim(
            README,
            "match the twin's ground truth within 0.3 mm per point",
            lambda: asserted_constant(commissioning, "LABEL_MAX_MM"),
            "what the commissioning test asserts",
        ),
        Claim(
            README,
            "(within 10 %, plus the labels' noise)",
            lambda: tuple(100 * v for v in asserted_constant(commissioning, "LABEL_ADAPT_RATIO")),
            "what the commissioning test asserts",
        ),
        Claim(
            README,
            "puts the twin's frames within 5 ms of their true times",
            lambda: tuple(
                1000 * v for v in asserted_constant("tests/host/test_daemon_hardening.py", "CLOCK_MAPPING_S")
            ),
            "what the daemon test asserts",
        ),
        Claim(README, "is waited for (up to 5 s)", lambda: (coll.LIVE_LEAD_S,), "collect.LIVE_LEAD_S"),
        Claim(
            README,
            "(stereo RMS ≤ 0.5 px, not written with `--force`)",
            lambda: (stereo.MAX_STEREO_RMS_PX,),
            "stereo.MAX_STEREO_RMS_PX",
        ),
        Claim(
            README,
            "must measure the printed 12 mm spacing within 2 %",
            lambda: (grid.SPACING_MM, 100 * rig.MAX_SPACING_ERROR),
            "rig_check.py",
        ),
        Claim(README, "and be flat within 0.3 mm rms", lambda: (rig.MAX_FLATNESS_MM,), "rig_check.MAX_FLATNESS_MM"),
        Claim(README, "During the first 2 s (the flat hold)", lambda: (gauge.CHECK_S,), "gauge_check.CHECK_S"),
        Claim(
            README, "a sample within 150 000 counts", lambda: (rules.DISTINCT_COUNTS,), "sample_rules.DISTINCT_COUNTS"
        ),
        Claim(README, "no strain frame for 2 s", lambda: (recorder.STALL_S,), "strain_recorder.STALL_S"),
        Claim(
            README,
            "cut into blocks of 4 s (shorter for a session under 80 s: 20 blocks)",
            lambda: (blocks.BLOCK_S, blocks.BLOCK_S * blocks.MIN_BLOCKS),
            "models/time_blocks.py",
        ),
        Claim(
            README,
            "the training samples within 1 s of a held-out one",
            lambda: (blocks.BUFFER_S,),
            "time_blocks.BUFFER_S",
        ),
        Claim(README, "(the 5 × 4 grid of per-point", lambda: (grid.COLUMNS,), "host/point_grid.py"),
        Claim(
            README,
            "and each gauge's 1–99 % range",
            lambda: plots.GAUGE_PERCENTILES,
            "report_plots.GAUGE_PERCENTILES",
        ),
        Claim(README, "(default 5.0 mm, the paper's criterion)", lambda: (verdict.PASS_THRESHOLD_MM,), "commission.py"),
        Claim(
            README,
            "(`LABEL_RESOLUTION_MM`, 0.02 mm)",
            lambda: (verdict.LABEL_RESOLUTION_MM,),
            "commission.py LABEL_RESOLUTION_MM",
        ),
        Claim(
            README,
            "(its 1–99 % span of readings over the session at least 0.5 % of the median gauge's",
            lambda: (*plots.GAUGE_PERCENTILES, 100 * verdict.DEAD_GAUGE_FRACTION),
            "report_plots.GAUGE_PERCENTILES, commission.DEAD_GAUGE_FRACTION",
        ),
        Claim(
            README,
            "the running daemon notices it within 0.5 s",
            lambda: (module("host.daemon").MODEL_POLL_S,),
            "host/daemon.py MODEL_POLL_S",
        ),
        Claim(README, "L2–L3 for R 80–140 mm", lambda: (min(bends), max(bends)), "the jig's whole-width formers"),
        Claim(README, "a large residual (> 30 %", lambda: (100 * cover.LOCAL_RESIDUAL,), "coverage.LOCAL_RESIDUAL"),
        Claim(
            README,
            "(second differences over 12 mm spans) as a fraction of the family's full scale, the R 45 mm bend",
            lambda: (grid.SPACING_MM, cover.TIGHTEST_RADIUS_MM),
            "host/point_grid.py, coverage.TIGHTEST_RADIUS_MM",
        ),
        Claim(
            README,
            "recognised ≥ 95 % of the time, multi-corner ≥ 70 % (two adjacent corners look like one wide lift); bend"
            " levels are within one of the generated level ≥ 95 %",
            lambda: tuple(
                100 * v
                for v in (
                    *asserted_constant(coverage_test, "RECOGNISED"),
                    *asserted_constant(coverage_test, "MULTI_CORNER_RECOGNISED"),
                    *asserted_constant(coverage_test, "RECOGNISED"),
                )
            ),
            "what tests/calibration/test_coverage.py asserts",
        ),
    ]
