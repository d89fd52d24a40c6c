"""``shapesense commission``: collect → adapt → verify → install for one patch, or any step on its own."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

STEPS = ("all", "collect", "adapt", "verify", "install")


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    parser.add_argument("step", nargs="?", choices=STEPS, default="all", help="one step, or all (default)")
    parser.add_argument("--session", type=Path, required=True, help="session folder (resumable)")
    parser.add_argument("--port", help="the patch's serial port (collect)")
    parser.add_argument("--camera", type=int, help="side-by-side USB stereo camera index (collect)")
    parser.add_argument("--video", type=Path, help="or a recorded side-by-side video (collect)")
    parser.add_argument("--video-start", type=float, help="host monotonic time of the video's first frame, s")
    parser.add_argument("--rig", type=Path, help="rig.json from `shapesense calibrate stereo` (collect)")
    parser.add_argument("--samples", type=int, default=500, help="samples to collect")
    parser.add_argument("--base", type=Path, help="base model directory (adapt; default: the shipped one)")
    parser.add_argument("--registry", type=Path, help="the daemon's model registry (install)")
    parser.add_argument("--force", action="store_true", help="install even a FAIL verdict")


def _progress(session) -> None:
    """A live progress line: samples toward the target and rejections by reason."""
    n = len(session.counts)
    rejected = ", ".join(f"{k} {v}" for k, v in session.rejected.items())
    print(f"\rsamples {n:4d}  rejected: {rejected}", end="", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Runs the chosen steps."""
    from shapesense.calibration import commission
    from shapesense.calibration import ground_truth as gt
    from shapesense.calibration.collect import Session, collect, live_camera, side_by_side_video
    from shapesense.calibration.strain_recorder import StrainRecorder
    from shapesense.host.run_cli import BASE_MODEL

    steps = STEPS[1:] if args.step == "all" else (args.step,)
    session_dir, model_dir, report_dir = args.session, args.session / "model", args.session / "report"
    try:
        if "collect" in steps:
            if not (args.port and args.rig and (args.camera is not None or args.video)):
                raise ValueError("collect needs --port, --rig and --camera or --video")
            rig = gt.RigGeometry.from_json(json.loads(args.rig.read_text()))
            session = Session.open(session_dir)
            recorder = StrainRecorder(args.port).start()
            try:
                if args.video:
                    frames = side_by_side_video(args.video, args.video_start or 0.0)
                else:
                    frames = live_camera(args.camera)
                print(
                    "hold the patch flat for the first frames (the rest frame), then bend it through every "
                    "family and level",
                    file=sys.stderr,
                )
                collect(frames, recorder.log, rig, session, args.samples, progress=_progress)
            finally:
                recorder.stop()
            print(f"\n{len(session.counts)} samples in {session_dir}", file=sys.stderr)
        if "adapt" in steps:
            data = Session.open(session_dir).dataset()
            data.save(session_dir / "collected.npz")
            report = commission.adapt_session(data, args.base or BASE_MODEL, model_dir)
            print(
                f"adapted on {report['samples']} samples: held-out error {report['before']['mean_distance_mm']:.2f}"
                f" -> {report['after']['mean_distance_mm']:.2f} mm"
            )
        if "verify" in steps:
            report = commission.verify(model_dir, report_dir)
            print(
                f"{report['verdict']}: mean error {report['after']['mean_distance_mm']:.2f} mm "
                f"(threshold {report['threshold_mm']} mm); report in {report_dir}"
            )
        if "install" in steps:
            if not args.registry:
                raise ValueError("install needs --registry")
            report = json.loads((report_dir / "report.json").read_text())
            path = commission.install(model_dir, args.registry, report["patch_id"] or "", report, args.force)
            print(f"installed {path}; a running daemon switches to it")
    except (ValueError, OSError, TimeoutError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
