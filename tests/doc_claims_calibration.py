"""The technician's docs in numbers: calibration/JIG.md (tests/doc_claim.py)."""

from __future__ import annotations

from doc_claim import Claim, asserted_constant, module

JIG = "calibration/JIG.md"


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
