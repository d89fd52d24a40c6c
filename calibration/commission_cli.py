"""``shapesense commission``: collect → adapt → verify → install for one patch, or any step on its own."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from shapesense.calibration.commission_steps import STEPS
from shapesense.calibration.jig.formers import JIG_FILE
from shapesense.calibration.sample_rules import HOLD_SPEED_MM_S
from shapesense.models import method_names


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("step", nargs="?", choices=STEPS, default="all", help="one step, or all (default)")
    parser.add_argument("--session", type=Path, required=True, help="session folder (resumable)")
    parser.add_argument(
        "--socket",
        type=Path,
        help="the running daemon's socket (collect; the default: the daemon's own default socket)",
    )
    parser.add_argument("--port", help="or the patch's serial port itself, when no daemon runs (collect)")
    parser.add_argument("--camera", type=int, help="side-by-side USB stereo camera index (collect)")
    parser.add_argument("--cameras", type=int, nargs=2, metavar=("LEFT", "RIGHT"), help="or two cameras")
    parser.add_argument("--video", type=Path, help="or a recorded side-by-side video (collect)")
    parser.add_argument("--folder", type=Path, help="or a folder of left*/right* image pairs (collect)")
    parser.add_argument("--video-start", type=float, help="host monotonic time of the first recorded frame, s")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate of a folder without times.json")
    parser.add_argument("--rig", type=Path, help="rig.json from `shapesense calibrate stereo` (collect)")
    parser.add_argument(
        "--every",
        type=int,
        default=2,
        help="label every Nth frame (default 2: 15 pairs/s of a 30 fps camera, as the paper; 1 for a 15 fps one)",
    )
    parser.add_argument(
        "--samples",
        type=int,
        default=1500,
        help="distinct samples to collect at least (flat and near-duplicate frames do not count); collection goes on"
        " until every family and level is covered, and `all` adapts only with this many",
    )
    parser.add_argument(
        "--max-speed",
        type=float,
        default=HOLD_SPEED_MM_S,
        metavar="MM_S",
        help=f"label only frames whose points move slower than this (default {HOLD_SPEED_MM_S:g} mm/s: the patch"
        " held still; a faster frame is rejected as `motion`)",
    )
    parser.add_argument(
        "--max-samples", type=int, help="stop here even with cells still wanted (default: twice --samples)"
    )
    parser.add_argument("--base", type=Path, help="base model directory (adapt; default: the shipped one)")
    parser.add_argument(
        "--registry", type=Path, help="the model registry to install into (default: the one the running daemon serves)"
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="skip the rig and gauge checks; install even a FAIL verdict, or into a registry the daemon does not serve",
    )
    parser.add_argument(
        "--exclude-gauge",
        type=int,
        action="append",
        default=[],
        metavar="N",
        help="leave a failing gauge out (channel 0..5, as `shapesense watch` names it; repeatable): it is not"
        " checked, and its input is filled from the other gauges' (collect, adapt)",
    )
    parser.add_argument(
        "--max-error-mm", type=float, default=5.0, help="PASS limit on the held-out mean error (the paper's 5 mm)"
    )
    parser.add_argument(
        "--min-cell-samples",
        type=int,
        default=3,
        help="PASS needs this many distinct samples of each family at each level 1..5 (0: no coverage rule)",
    )
    parser.add_argument(
        "--jig",
        nargs="?",
        type=Path,
        const=JIG_FILE,
        metavar="JIG.json",
        help="camera-free: press the patch onto the printed jig's formers instead (calibration/JIG.md; default"
        " the shipped calibration/jig/jig.json); collect guides former by former, adapt fits the input map",
    )
    parser.add_argument("--presses", type=int, help="presses per former with --jig (default: the jig's, 3)")
    parser.add_argument(
        "--redo", type=int, action="append", default=[], metavar="FORMER", help="with --jig: press this former again"
    )
    parser.add_argument(
        "--record-reference",
        action="store_true",
        help="with --jig: this is the reference patch (the base model's own): its presses become the base's jig"
        " reference recording (--base), instead of an adapted model",
    )
    parser.add_argument(
        "--method",
        default="auto",
        choices=method_names.CHOICES,
        help="adaptation method (auto: picked by cross-validation on the collected samples)",
    )


def _open(folder: Path, collecting: bool = True):
    """Opens (resumes) a session, saying what was wrong with its files (and, to collect, what it resumes)."""
    from shapesense.calibration.collect import Session

    session = Session.open(folder)
    for warning in session.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if session.counts and collecting:
        print(f"resuming: {len(session.counts)} samples already in {folder}", file=sys.stderr)
    return session


def _frames(args: argparse.Namespace, session):
    """The chosen camera source (shapesense.calibration.camera_sources); a recording resumes after the
    session's last sample."""
    from shapesense.calibration import camera_sources as cams

    after = session.times[-1] if session.times else None
    if after is not None and (args.video or args.folder):
        print(f"resuming the recording after t = {after:.3f} s (the last sample collected)", file=sys.stderr)
    if args.video:
        return cams.side_by_side_video(args.video, args.video_start or 0.0, after_s=after)
    if args.folder:
        return cams.image_folder(args.folder, args.video_start or 0.0, args.fps, after_s=after)
    if args.cameras:
        return cams.two_cameras(*args.cameras)
    return cams.live_camera(args.camera)


def _over_range(report: dict) -> str:
    """The commissioning's figure (commission.reported_figure) and the held-out error, both with every level
    weighted alike (calibration/range_figure.py), for the verdict line."""
    parts = []
    for key, what in (("reported", "every sample when not fitted on"), ("after_over_range", "held out")):
        figure = report.get(key)
        if figure:
            spread = f" ± {figure['standard_error_mm']:.2f}" if figure.get("standard_error_mm") is not None else ""
            parts.append(f"{what}: {figure['mean_distance_mm']:.2f}{spread} mm")
    return f" {'; '.join(parts)};" if parts else ""


def _collect_step(args: argparse.Namespace, source=None):
    """Checks the rig, the patch's identity and the gauges, then collects until the guide says enough.

    source: camera frames to use instead of the command line's camera (a rehearsal's twin rig)."""
    from shapesense.calibration import commission_steps as common
    from shapesense.calibration import gauge_check, rig_check
    from shapesense.calibration import ground_truth as gt
    from shapesense.calibration.collect import collect
    from shapesense.calibration.collect_guide import Guide
    from shapesense.calibration.gauge_check import GaugeCheck

    sources = [args.camera is not None, bool(args.cameras), bool(args.video), bool(args.folder)]
    if not (args.rig and sum(sources) + (source is not None) == 1):
        raise ValueError("collect needs --rig and one of --camera, --cameras, --video, --folder")
    if args.max_speed <= 0:
        raise ValueError(f"--max-speed must be above 0 mm/s, got {args.max_speed}")
    if args.every < 1:
        raise ValueError(f"--every must be 1 or more, got {args.every}")
    rig_doc = json.loads(args.rig.read_text())
    if not args.force:
        rig_check.check_rig_file(rig_doc)
    rig = gt.RigGeometry.from_json(rig_doc)
    session = _open(args.session)
    check = GaugeCheck(tuple(args.exclude_gauge))
    if session.saved and session.excluded_gauges != list(check.excluded):
        print(
            f"warning: the session's earlier samples left out gauges {session.excluded_gauges}, now"
            f" {list(check.excluded)}: its samples will be adapted with the new choice",
            file=sys.stderr,
        )
    session.excluded_gauges = list(check.excluded)
    recorder = common.open_recorder(args)
    try:
        common.check_identity(recorder.samples.patch_id, session, args)
    except ValueError:
        recorder.stop()
        raise
    recorder.samples.check = None if args.force else check
    recorder.samples.ignored_mask = sum(1 << c for c in check.excluded)
    guide = Guide(args.samples, args.max_samples, args.min_cell_samples, session.distinct)  # as the verdict counts

    def enough(s) -> bool:  # a gauge that fails while collecting stops it (gauge_check.py)
        failed_s = check.first_failure_s()
        if failed_s is not None:
            dropped = s.discard_since(failed_s - gauge_check.DISCARD_S)
            guide.say(f"{dropped} unsaved samples of the last seconds dropped")
            check.raise_if_failing()
        return guide.enough(s)

    try:
        guide.say(
            "hold the patch flat for the first frames (the rest frame, the rig and gauge checks), then bend it"
            " through every family and level"
        )
        if not args.force:
            time.sleep(gauge_check.CHECK_S)  # the gauge check's flat hold
            check.raise_if_failing()
            check.collecting = True
            guide.say(check.summary())
        frames = _frames(args, session) if source is None else source
        collect(
            frames,
            recorder.log,
            rig,
            session,
            args.samples,
            args.every,
            guide,
            not args.force,
            enough,
            recorder.fault,
            args.max_speed,
        )
    except KeyboardInterrupt:
        if session.distinct < args.samples:
            raise
        guide.say(f"stopped by the technician at {session.distinct} distinct samples")
    finally:
        recorder.stop()
        session.flush()
        guide(session)
        guide.close()
    print(f"{session.distinct} distinct samples in {args.session}; {guide.status(session, 10)}", file=sys.stderr)
    return session


def _adapt_step(args: argparse.Namespace) -> None:
    """Adapts the base model on the session's samples (commission.adapt_session) and says how it went."""
    from shapesense.calibration import commission
    from shapesense.host.registry import SHIPPED_BASE_MODEL

    session = _open(args.session, collecting=False)
    data = session.dataset()
    data.save(args.session / "collected.npz")
    if session.rest_counts is None:
        print("warning: no flat sample in the session: adapting without a tare", file=sys.stderr)
    excluded = tuple(sorted(set(args.exclude_gauge) | set(session.excluded_gauges)))
    base = args.base or SHIPPED_BASE_MODEL
    model_dir = args.session / "model"
    report = commission.adapt_session(
        data, base, model_dir, session.rest_counts, args.method, session.noise_counts, excluded
    )
    after = report["after"]
    blocks = after.get("by_block") or {}
    spread = f" ± {blocks['standard_error_mm']:.2f}" if blocks.get("blocks", 0) > 1 else ""
    print(
        f"adapted on {report['samples']} samples with {report['installed']} ({report['selection']['why']}):"
        f" held-out error {report['before']['mean_distance_mm']:.2f} -> {after['mean_distance_mm']:.2f}"
        f"{spread} mm on {report['held_out']} samples in {blocks.get('blocks', '?')} whole stretches of"
        f" {blocks.get('block_s', 0):.1f} s that the adaptation never saw"
    )


def _verify_step(args: argparse.Namespace) -> dict:
    """The verdict on the held-out samples (commission.verify), said in one line; returns the report."""
    from shapesense.calibration import commission
    from shapesense.calibration import commission_steps as common
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.models.dataset import Dataset

    model_dir, report_dir = args.session / "model", args.session / "report"
    collected = args.session / "collected.npz"
    data = Dataset.load(collected) if collected.exists() else None
    served = common.served_model_dir(args, model_dir)
    base = args.base or SHIPPED_BASE_MODEL
    limit, cells = args.max_error_mm, args.min_cell_samples
    report = commission.verify(model_dir, report_dir, data, base, limit, cells, served)
    print(
        f"{report['verdict']}: mean error {report['before']['mean_distance_mm']:.2f} mm before (what the"
        f" daemon served; {report['before_tared']['mean_distance_mm']:.2f} mm tared) ->"
        f" {report['after']['mean_distance_mm']:.2f} mm after (limit {report['threshold_mm']} mm; best"
        f" from-scratch fit {min(report['from_scratch_mm'].values(), default=float('nan')):.2f} mm);"
        f"{_over_range(report)} report: {report_dir / 'report.html'}"
    )
    if report.get("beyond_range"):
        from shapesense.calibration.report_html import beyond_range_sentence

        print(beyond_range_sentence(report["beyond_range"]))
    return report


def run(args: argparse.Namespace, source=None) -> int:
    """Runs the chosen steps; source: camera frames instead of the command line's camera (the twin's rig, for
    rehearsals and the commissioning benchmark: everything else runs as on the command line)."""
    from shapesense.calibration import commission_steps as common

    if args.jig is not None:
        from shapesense.calibration.jig.commission_cli import run_jig

        return run_jig(args)

    def collect() -> int | None:
        session = _collect_step(args, source)
        if session.distinct < args.samples and args.step == "all":
            print(
                f"{session.distinct} distinct samples of the {args.samples} asked for: not adapting. Collect more"
                " (the same command resumes), or adapt on these with `shapesense commission adapt` (then"
                " verify and install)",
                file=sys.stderr,
            )
            return 3
        return None

    saved = f"what was collected is saved in {args.session}"
    return common.run_flow(args, common.Flow(collect, lambda: _adapt_step(args), lambda: _verify_step(args), saved))
