"""``shapesense commission --jig``: camera-free commissioning's steps (calibration/JIG.md)."""

from __future__ import annotations

import argparse
import sys


def run_jig(args: argparse.Namespace) -> int:
    """The jig flow's steps (calibration/jig/commission.py): collect (guided presses), adapt, verify, install;
    with --record-reference, collect and write the presses into the base model's card instead."""
    from shapesense.calibration import commission_steps as common
    from shapesense.calibration.jig import commission as jig_commission
    from shapesense.calibration.jig.formers import Jig
    from shapesense.calibration.jig.session import JigSession
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.models.base_runtime import BaseRuntime

    model_dir, report_dir = args.session / "model", args.session / "report"
    base_dir = args.base or SHIPPED_BASE_MODEL
    jig, session = None, None

    def opened():  # the jig and the session, read once by the first step that runs
        nonlocal jig, session
        if session is None:
            jig, session = Jig.load(args.jig), JigSession.open(args.session)
            for former in args.redo:
                print(f"former {former}: {session.drop(jig.former(former).id)} presses dropped", file=sys.stderr)
        return jig, session

    def record_reference() -> int:
        jig, session = opened()
        if args.base is None:
            raise ValueError("--record-reference writes into a base model's card: name it with --base")
        doc = jig_commission.record_reference(session, jig, base_dir)
        print(f"{base_dir}: jig reference of {len(doc['former_ids'])} presses written into its card")
        return 0

    def collect() -> int | None:
        jig, session = opened()
        if args.record_reference and args.base is None:
            raise ValueError("--record-reference writes into a base model's card: name it with --base")
        presses = args.presses or jig.presses
        plan = session.plan(jig, presses)
        if session.former_ids:
            print(f"resuming: {len(session.former_ids)} presses already in {args.session}", file=sys.stderr)
        print(
            f"{len(plan)} presses on {len(jig.formers)} formers, about {jig.session_s(presses) / 60:.1f} min",
            file=sys.stderr,
        )
        if plan:
            recorder = common.open_recorder(args)
            try:
                if not args.record_reference:  # the reference patch's model is the base: no install
                    common.check_identity(recorder.samples.patch_id, session, args)
                say, check = jig_commission.say_to_stderr, not args.record_reference
                jig_commission.guide(session, jig, recorder, BaseRuntime(base_dir), presses, say, check)
            finally:
                recorder.stop()
        return record_reference() if args.record_reference else None

    def adapt() -> int | None:
        if args.record_reference:
            return record_reference()
        jig, session = opened()
        report = jig_commission.adapt(session, jig, base_dir, model_dir)
        print(
            f"adapted on {report['presses']} presses with {report['installed']} ({report['selection']['why']}):"
            f" base {report['before']['mean_distance_mm']:.2f} mm on the formers' shapes, left-out error"
            f" {report['after']['mean_distance_mm']:.2f} mm"
        )
        return None

    def verify() -> dict:
        if args.record_reference:
            raise ValueError("--record-reference records the base's reference: it has no verdict to verify")
        jig, _ = opened()
        report = jig_commission.verify(model_dir, report_dir, args.max_error_mm, jig)
        kinds = report["after_by_kind"]
        named = {"bends": report["bends_range"], "edges": "the edge bends"}
        by_kind = ", ".join(f"{kinds[k]:.2f} mm on {what}" for k, what in named.items() if k in kinds)
        print(
            f"{report['verdict']}: left-out error {report['after']['mean_distance_mm']:.2f} mm on the formers'"
            f" shapes: {by_kind}. Shapes beyond them (tighter bends, twists, corners, folds) are not measured"
            f" by the jig. Limit {report['threshold_mm']} mm; from-scratch ridge"
            f" {report['from_scratch_mm']['ridge']:.2f} mm; report: {report_dir / 'report.html'}"
        )
        return report

    saved = f"the accepted presses are saved in {args.session}"
    errors = (ValueError, OSError, TimeoutError, KeyError)
    return common.run_flow(args, common.Flow(collect, adapt, verify, saved, errors))
