"""``shapesense sim``: the digital twin's command line (datasets, array parameter files)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds the subcommand's arguments."""
    sub = parser.add_subparsers(dest="action", required=True)
    ds = sub.add_parser("dataset", help="write a simulated dataset (.npz, models/DATASET.md)")
    source = ds.add_mutually_exclusive_group()
    source.add_argument("--array", default="a", help="built-in array: a (reference), b, c or d")
    source.add_argument("--array-params", type=Path, help="JSON parameter file of a custom array")
    source.add_argument("--random", type=int, metavar="SEED", help="a random array drawn with this seed")
    ds.add_argument("--severity", type=float, default=1.6, help="how far a --random array is from a (c: 1.6)")
    ds.add_argument("--samples", type=int, default=6400)
    ds.add_argument("--seed", type=int, default=1)
    ds.add_argument("--out", type=Path, required=True)
    dev = sub.add_parser("device", help="a virtual patch on a pty, streaming until stopped")
    dev.add_argument("--link", type=Path, required=True, help="symlink to create for the port")
    dev.add_argument("--array", default="a", help="built-in array a, b, c or d")
    dev.add_argument("--array-params", type=Path, help="JSON parameter file of a custom array")
    dev.add_argument("--rate", type=float, default=80.0, help="frames per second (10, 80 or faster)")
    dev.add_argument("--seed", type=int, default=0)
    dev.add_argument("--patch-id", default="", help="the patch id it reports (default: unset)")
    dev.add_argument("--corrupt-rate", type=float, default=0.0, help="probability per byte of a flipped bit")
    dev.add_argument("--drop-rate", type=float, default=0.0, help="probability per byte of dropping it")
    dev.add_argument("--garbage-every", type=float, default=0.0, help="seconds between garbage bursts")
    dev.add_argument("--freeze-channel", type=int, help="this channel repeats its first reading")
    dev.add_argument("--saturate-channel", type=int, help="this channel reads full scale")
    dev.add_argument("--rest-s", type=float, default=0.0, help="held flat this long first (a rehearsal's rest)")
    dev.add_argument(
        "--patches",
        type=int,
        default=1,
        metavar="N",
        help="N virtual patches at once (a garment): links LINK-1 … LINK-N, ids PATCH_ID-1 … (default P1 … PN),"
        " seeds SEED … SEED+N-1; serve them all with `shapesense run --port LINK-1 … --port LINK-N`",
    )
    dev.add_argument(
        "--replay",
        type=Path,
        metavar="FILE",
        help="play a recorded session back (`shapesense record`, `watch --json`, the view's Record) at its rate,"
        " under its patch id (or --patch-id), round and round",
    )
    dev.add_argument(
        "--jig-technician",
        action="store_true",
        help="instead of random bending, press the patch onto the jig's formers as `shapesense commission --jig`"
        " guides (every former, the jig's presses, hold and move times), starting after --rest-s",
    )
    dev.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:CH@START[=VALUE][/DURATION]",
        help="a gauge failure from START s on (repeatable): open, stuck, saturated, noise, drift, intermittent,"
        " bond_loss (sim/physics/gauge_faults.py), e.g. stuck:2@10 or noise:4@5=20000/3",
    )
    views = sub.add_parser("views", help="render stereo pairs with ground truth (PNG + truth.json)")
    views.add_argument("--board", choices=("patch", "calibration"), default="patch")
    views.add_argument("--pairs", type=int, default=13)
    views.add_argument("--seed", type=int, default=0)
    views.add_argument("--out", type=Path, required=True, help="folder to write")
    video = sub.add_parser("video", help="render a side-by-side stereo video of a deformation sequence")
    video.add_argument("--seconds", type=float, default=5.0)
    video.add_argument("--fps", type=float, default=30.0)
    video.add_argument("--motion-seed", type=int, default=2, help="DeformationSequence seed (device seed + 2)")
    video.add_argument("--codec", choices=("mjpg", "ffv1"), default="mjpg")
    video.add_argument("--rest-s", type=float, default=0.0, help="held flat this long first (as the device's)")
    video.add_argument("--out", type=Path, required=True, help="video file (suffix set by the codec)")
    ref = sub.add_parser(
        "jig-reference", help="record the reference patch (array a) on every jig former into a base model's card"
    )
    ref.add_argument("--base", type=Path, required=True, help="base model directory (its card is updated)")
    ref.add_argument("--presses", type=int, help="presses per former (default: the jig's)")
    ref.add_argument("--seed", type=int, default=20)
    ref.add_argument("--jig", type=Path, help="jig file (default: the shipped calibration/jig/jig.json)")
    ap = sub.add_parser("array", help="write an array's parameters as JSON (built-in or random), to edit or reuse")
    ap.add_argument("array_id", nargs="?", help="a, b, c or d")
    ap.add_argument("--random", type=int, metavar="SEED", help="a random array drawn with this seed instead")
    ap.add_argument("--severity", type=float, default=1.6, help="how far a --random array is from a (c: 1.6)")
    ap.add_argument("--out", type=Path, help="file to write (default: stdout)")


def run(args: argparse.Namespace) -> int:
    """Runs the chosen action."""
    if args.action in ("views", "video"):
        return _run_render(args)
    if args.action == "jig-reference":
        from shapesense.sim.physics.jig import record_reference

        try:
            doc = record_reference(args.base, args.jig, args.presses, args.seed)
        except (ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{args.base}: reference recording of {len(doc['former_ids'])} presses written into its card")
        return 0
    from shapesense.sim import dataset_gen
    from shapesense.sim.physics.sensor_array import ArrayParams, builtin_array, random_array

    try:
        if args.action == "array":
            if (args.random is None) == (args.array_id is None):
                raise ValueError("give a built-in array id or --random SEED")
            params = random_array(args.random, args.severity) if args.random is not None else None
            text = (params or builtin_array(args.array_id)).to_json()
            if args.out:
                args.out.write_text(text + "\n")
            else:
                print(text)
            return 0
        if getattr(args, "random", None) is not None:
            params = random_array(args.random, args.severity)
        elif args.array_params:
            params = ArrayParams.load(args.array_params)
        else:
            params = builtin_array(args.array)
    except (ValueError, TypeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.action == "device":
        return _run_device(args, params)
    if args.samples < 1:
        print("error: --samples must be at least 1", file=sys.stderr)
        return 2
    start = time.perf_counter()
    dataset = dataset_gen.generate(params, args.samples, args.seed)
    dataset.save(args.out)
    print(f"{args.out}: {len(dataset)} samples of array {params.array_id} in {time.perf_counter() - start:.1f} s")
    return 0


def _run_render(args: argparse.Namespace) -> int:
    """Renders stereo views or a video with the twin's rig."""
    from shapesense.sim.render import stereo_capture

    start = time.perf_counter()
    try:
        if args.action == "video":
            truth = stereo_capture.write_video(
                args.out, args.seconds, args.fps, args.motion_seed, args.codec, rest_s=args.rest_s
            )
        elif args.board == "calibration":
            truth = stereo_capture.write_calibration_views(args.out, args.pairs, args.seed)
        else:
            truth = stereo_capture.write_patch_views(args.out, args.pairs, args.seed)
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {truth} and its images in {time.perf_counter() - start:.1f} s")
    return 0


def _run_device(args: argparse.Namespace, params) -> int:
    """Serves the virtual patch until SIGINT/SIGTERM."""
    import signal

    from shapesense.sim.devices.virtual_device import Faults, VirtualPatch
    from shapesense.sim.physics.gauge_faults import GaugeFault

    faults = Faults(
        args.corrupt_rate,
        args.drop_rate,
        args.garbage_every,
        40,
        args.freeze_channel,
        args.saturate_channel,
        [GaugeFault.parse(text) for text in args.fault],
    )
    motion = None
    if args.jig_technician:
        import numpy as np
        from shapesense.calibration.jig.formers import Jig
        from shapesense.sim.physics.jig import JigTechnician, press_schedule

        jig = Jig.load()
        schedule = press_schedule(jig, jig.presses, np.random.default_rng(args.seed + 7))
        motion = JigTechnician(schedule, jig.hold_s, jig.move_s, start_s=args.rest_s)
    if args.patches > 1:
        if args.replay or args.jig_technician:
            print("error: --patches plays random bending only (not --replay or --jig-technician)", file=sys.stderr)
            return 2
        return _run_devices(args, params, faults)
    source, rate, patch_id = None, args.rate, args.patch_id
    if args.replay:
        from shapesense.sim.devices.replay import Recording

        recording = Recording.load(args.replay)  # RecordingError: the command stops, saying why
        source, rate, patch_id = recording.player(), recording.rate_hz, args.patch_id or recording.patch_id
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with VirtualPatch(
        args.link,
        array=params,
        rate_hz=rate,
        seed=args.seed,
        patch_id=patch_id,
        faults=faults,
        rest_s=args.rest_s,
        motion=motion,
        source=source,
    ) as patch:
        print(f"virtual patch (array {params.array_id}) on {args.link} -> {args.link.resolve()}", flush=True)
        if source is not None:
            print(
                f"replaying {args.replay}: {len(recording.frames)} frames at {rate:.1f} frames/s as patch"
                f" {patch_id or '(no id)'}, round and round",
                flush=True,
            )
        elif motion is None:
            print(rehearsal_hint(patch._t0, args.seed, args.rest_s, args.link), flush=True)
        else:
            print(
                f"a jig technician: flat for {args.rest_s:g} s, then {len(motion.schedule)} presses (hold"
                f" {motion.hold_s:g} s, move {motion.move_s:g} s) until {motion.end_s:.0f} s; start `shapesense"
                f" commission --jig --session DIR --port {args.link}` (or --socket through a daemon) within the"
                f" first {args.rest_s:g} s",
                flush=True,
            )
        _until_stopped(stop)
    return 0


def _until_stopped(stop: list) -> None:
    """Returns on Ctrl-C or once SIGTERM's handler put something in `stop`."""
    try:
        while not stop:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass


def _run_devices(args: argparse.Namespace, params, faults) -> int:
    """Serves args.patches virtual patches (each its own link, id and seed) until SIGINT/SIGTERM."""
    import contextlib
    import signal

    from shapesense.sim.devices.virtual_device import VirtualPatch

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with contextlib.ExitStack() as stack:
        links = []
        for i in range(1, args.patches + 1):
            link = args.link.with_name(f"{args.link.name}-{i}")
            patch_id = f"{args.patch_id}-{i}" if args.patch_id else f"P{i}"
            stack.enter_context(
                VirtualPatch(
                    link,
                    array=params,
                    rate_hz=args.rate,
                    seed=args.seed + i - 1,
                    patch_id=patch_id,
                    faults=faults,
                    rest_s=args.rest_s,
                )  # fmt: skip
            )
            print(f"virtual patch {patch_id} (array {params.array_id}) on {link} -> {link.resolve()}", flush=True)
            links.append(str(link))
        print("serve them: shapesense run " + " ".join(f"--port {link}" for link in links), flush=True)
        _until_stopped(stop)
    return 0


def rehearsal_hint(t0: float, seed: int, rest_s: float, link: Path) -> str:
    """What a technician rehearsing commissioning needs to pair a rendered video with this device's motion."""
    video = f"shapesense sim video --motion-seed {seed + 2} --rest-s {rest_s:g} --seconds 40 --out session"
    return (
        f"its motion: DeformationSequence({seed + 2}) from host monotonic time {t0:.6f} s (flat for {rest_s:g} s)\n"
        f"rehearsal video of this motion (render it before starting the device): {video}\n"
        f"  then, within the {rest_s:g} s of rest (20 s leaves time to start it): shapesense commission"
        f" --socket <daemon socket> --video session.avi --video-start {t0:.6f} --rig <rig.json> --session <dir>"
        f" (or --port {link} with no daemon)"
    )
