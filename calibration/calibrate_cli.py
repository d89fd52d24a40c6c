"""``shapesense calibrate stereo``: calibrates the stereo rig from chessboard views and writes rig.json."""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    sub = parser.add_subparsers(dest="action", required=True)
    stereo = sub.add_parser("stereo", help="calibrate the stereo rig from chessboard views")
    source = stereo.add_mutually_exclusive_group(required=True)
    source.add_argument("--left", nargs="+", type=Path, help="left images (pair with --right, same order)")
    source.add_argument("--folder", type=Path, help="a folder of left*.* and right*.* images")
    source.add_argument("--video", type=Path, help="a side-by-side stereo video (left | right per frame)")
    stereo.add_argument("--right", nargs="+", type=Path, help="right images")
    stereo.add_argument("--every", type=int, default=15, help="with --video: use every N-th frame")
    stereo.add_argument(
        "--board", type=board_size, default=(9, 6), help="inner corners of the board, COLSxROWS (default 9x6)"
    )
    stereo.add_argument(
        "--square", type=square_mm, required=True, help="side of one printed square, mm (T and the baseline in mm)"
    )
    stereo.add_argument("--out", type=Path, required=True, help="rig file to write (JSON)")
    stereo.add_argument("--force", action="store_true", help="write the rig even when the quality gates fail")


def board_size(text: str) -> tuple[int, int]:
    """argparse type of --board: 'COLSxROWS' inner corners, each at least 2."""
    cols, sep, rows = text.lower().partition("x")
    if not (sep and cols.strip().isdigit() and rows.strip().isdigit() and int(cols) >= 2 and int(rows) >= 2):
        raise argparse.ArgumentTypeError(f"{text!r}: give the board's inner corners as COLSxROWS, e.g. 9x6")
    return int(cols), int(rows)


def square_mm(text: str) -> float:
    """argparse type of --square: a positive length in mm."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < 1000:
        raise argparse.ArgumentTypeError(f"{text!r}: give the printed square's side in mm, e.g. 25")
    return value


def run(args: argparse.Namespace) -> int:
    """Runs the calibration and prints the verdict."""
    from shapesense.calibration import stereo

    try:
        board = args.board
        if args.video:
            pairs = stereo.load_video_pairs(args.video, args.every)
        elif args.folder:
            lefts = sorted(Path(p) for p in glob.glob(str(args.folder / "left*")))
            rights = sorted(Path(p) for p in glob.glob(str(args.folder / "right*")))
            pairs = stereo.load_pairs(lefts, rights)
        else:
            pairs = stereo.load_pairs(args.left, args.right or [])
        result = stereo.calibrate(pairs, board, args.square, strict=not args.force)
    except stereo.CalibrationRefused as exc:
        print(f"REFUSED: {exc}", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for problem in result.problems:
        print(f"warning (forced): {problem}", file=sys.stderr)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(result.to_json() + "\n")
    tmp.replace(args.out)
    print(
        f"{args.out}: {len(result.pairs_used)} pairs (rejected {len(result.pairs_rejected)}); RMS left "
        f"{result.rms_left:.3f} px, right {result.rms_right:.3f} px, stereo {result.stereo_rms:.3f} px; coverage "
        f"{100 * result.coverage_left:.0f} / {100 * result.coverage_right:.0f} %; rectified epipolar error "
        f"{result.epipolar_error_px:.3f} px; baseline {float((result.T**2).sum() ** 0.5):.3f} mm"
    )
    return 0
