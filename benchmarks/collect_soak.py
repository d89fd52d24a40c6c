"""`make bench` (collect_soak): issue 16's collection soak on the twin.

A technician's long session, done many times over: the virtual patch streams through a real `shapesense run`
daemon, `shapesense commission collect` labels a rendered stereo video of the same motion through the
daemon's socket, and is interrupted with SIGINT (a Ctrl-C) at random moments and started again on the same
session folder, until the video ends. It counts crashes (any exit other than 0 or the interrupt's 130, or a
traceback), checks that no sample is lost or repeated across the resumes (times strictly increasing, the
saved count never falls), and compares every label with the renderer's truth.

The video is rendered once (two processes) and cached in bench/cache/soak. Its camera is a quarter of the
usual area (480 × 270, focal length scaled): the soak is about the session's robustness over thousands of
samples; label accuracy at 1280 × 720 is the labelling benchmark's. At 15 fps with `--every 1` the
collection uses every pair, as it would from a 30 fps camera with the default `--every 2`.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SAMPLES = 2000  # distinct samples the soak's collection takes (150 in a quick run)

CACHE = Path("bench/cache/soak")
SEED = 11  # the virtual patch's seed; it moves along DeformationSequence(SEED + 2), the video's motion seed
REST_S = 1.5  # flat first: the rest capture
FPS = 15.0
CAMERA = (480, 270, 393.75)  # width, height, focal length in px: default_rig's 1280 × 720 scaled by 3/8
LABEL_LIMIT_MM = 0.5  # a label farther than this from the renderer's truth is counted as wrong


def _render_part(args: tuple) -> str:
    """Renders frames `numbers` of the soak video into `path` (a worker process); returns the truth path."""
    from shapesense.sim.render import stereo_capture
    from shapesense.sim.render.stereo_rig import default_rig

    path, seconds, numbers = args
    rig = default_rig(*CAMERA[:2], focal_px=CAMERA[2])
    return str(
        stereo_capture.write_video(
            Path(path), seconds, fps=FPS, motion_seed=SEED + 2, rig=rig, rest_s=REST_S, frames=numbers
        )
    )


def soak_video(frames: int) -> Path:
    """The cached soak video's truth file (rendered in two processes and joined when missing)."""
    from shapesense.sim.dataset_gen import PHYSICS_VERSION
    from shapesense.sim.render import stereo_capture

    folder = CACHE / f"f{frames}-s{SEED}-r{REST_S}-{CAMERA[0]}x{CAMERA[1]}-p{PHYSICS_VERSION}"
    truth = folder / "soak.json"
    if truth.exists():
        return truth
    folder.mkdir(parents=True, exist_ok=True)
    seconds, half = frames / FPS, frames // 2
    parts = [(str(folder / "part0"), seconds, range(0, half)), (str(folder / "part1"), seconds, range(half, frames))]
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        paths = pool.map(_render_part, parts)
    joined = stereo_capture.join_videos([Path(p) for p in paths], folder / "soak")
    for p in paths:
        for suffix in (".json", ".avi"):
            Path(p).with_suffix(suffix).unlink(missing_ok=True)
    return joined


def run_benchmark(quick: bool = False) -> dict:
    """Collects from the whole video with `interruptions` SIGINTs in between; the counts, crashes and label errors."""
    from shapesense.calibration.collect import Session
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.host.run_cli import spawn_daemon
    from shapesense.sim.devices.virtual_device import VirtualPatch
    from shapesense.sim.physics.sensor_array import builtin_array

    target = 150 if quick else SAMPLES
    interruptions = 2 if quick else 6
    frames = int(REST_S * FPS) + (600 if quick else 3200)
    truth_path = soak_video(frames)
    truth = json.loads(truth_path.read_text())
    video = truth_path.with_name(truth["video"])
    rng = np.random.default_rng(0)
    runs: list[dict] = []
    # a child inherits an ignored SIGINT (a benchmark started in the background): Python would then install
    # no KeyboardInterrupt handler and the Ctrl-C under test would do nothing; a handled one resets on exec
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "rig.json").write_text(json.dumps(truth["rig"]))
        session_dir, sock = tmp / "session", tmp / "d.sock"
        with VirtualPatch(tmp / "tty", array=builtin_array("c"), seed=SEED, patch_id="SOAK", rest_s=REST_S) as patch:
            daemon = spawn_daemon(tmp / "tty", sock, SHIPPED_BASE_MODEL, tmp / "state", tmp / "daemon.log")
            video_end = patch._t0 + frames / FPS
            command = [sys.executable, "-m", "shapesense", "commission", "collect", "--socket", str(sock)]
            command += ["--video", str(video), "--video-start", str(patch._t0), "--rig", str(tmp / "rig.json")]
            command += ["--session", str(session_dir), "--every", "1", "--samples", str(target)]
            command += ["--max-samples", str(4 * target), "--max-speed", "400"]  # a rendered motion: never still
            span = (video_end - time.monotonic()) / (interruptions + 1)
            try:
                for i in range(interruptions + 1):
                    runs.append(_one_run(command, tmp / f"run{i}.log", span, i < interruptions, rng, session_dir))
                    if time.monotonic() > video_end:
                        break
                    time.sleep(float(rng.uniform(0.3, 1.5)))  # the technician looks up before starting again
            finally:
                daemon.send_signal(signal.SIGTERM)
                daemon.wait(10)
                signal.signal(signal.SIGINT, previous)
        session = Session.open(session_dir)
        data = session.dataset()
    return _summarise(runs, session, data, truth, patch._t0, target)


def _one_run(command: list[str], log: Path, span_s: float, interrupt: bool, rng, session_dir: Path) -> dict:
    """One `commission collect`, interrupted after a random part of `span_s` when `interrupt`."""
    start = time.monotonic()
    with open(log, "w") as err:
        proc = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=err, env=os.environ | {"PYTHONUNBUFFERED": "1"}
        )
        if interrupt:
            try:
                proc.wait(timeout=float(rng.uniform(0.5, 1.5)) * span_s)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=600)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
    text = log.read_text(errors="replace")
    state = session_dir / "session.json"
    saved = json.loads(state.read_text())["samples"] if state.exists() else 0
    crashed = rc not in (0, 130) or "Traceback" in text
    return {
        "rc": rc,
        "interrupted": interrupt,
        "seconds": round(time.monotonic() - start, 2),
        "saved_after": saved,
        "crashed": crashed,
        "tail": text[-600:] if crashed else "",
    }


def _summarise(runs: list[dict], session, data, truth: dict, t0: float, target: int) -> dict:
    """Counts, resumes, ordering and the labels' distance from the truth."""
    fps = truth["fps"]
    records = truth["records"]
    errors = []
    for points, t in zip(data.points_mm, data.timestamps_s, strict=True):
        k = int(round((t - t0) * fps))
        errors.append(float(np.linalg.norm(points - np.asarray(records[k]["points_mm"]), axis=1).mean()))
    errors = np.array(errors)
    times = np.asarray(data.timestamps_s)
    saved = [r["saved_after"] for r in runs]
    return {
        "target_samples": target,
        "samples": len(data),
        "runs": len(runs),
        "interrupted_runs": sum(r["interrupted"] for r in runs),
        "crashes": sum(r["crashed"] for r in runs),
        "exit_codes": [r["rc"] for r in runs],
        "saved_after_each_run": saved,
        "saved_never_fell": all(b >= a for a, b in zip(saved, saved[1:], strict=False)),
        "times_strictly_increasing": bool(np.all(np.diff(times) > 0)),
        "rejected": session.rejected,
        "label_error_mm": {
            "mean": round(float(errors.mean()), 4) if len(errors) else None,
            "max": round(float(errors.max()), 4) if len(errors) else None,
            "over_limit": int((errors > LABEL_LIMIT_MM).sum()),
        },
        "camera": list(CAMERA),
        "crash_tails": [r["tail"] for r in runs if r["crashed"]],
        "met": {
            "samples": len(data) >= target,
            "no_crash": not any(r["crashed"] for r in runs),
            "nothing_lost_or_repeated": bool(np.all(np.diff(times) > 0))
            and all(b >= a for a, b in zip(saved, saved[1:], strict=False)),
        },
    }


def summary(result: dict) -> str:
    """Human-readable lines."""
    e = result["label_error_mm"]
    return (
        f"{result['samples']} samples (target {result['target_samples']}) in {result['runs']} runs of `commission "
        f"collect`, {result['interrupted_runs']} interrupted by SIGINT and resumed; crashes {result['crashes']}; "
        f"exit codes {result['exit_codes']}\n"
        f"saved after each run {result['saved_after_each_run']}; nothing lost or repeated: "
        f"{result['met']['nothing_lost_or_repeated']}; rejected {result['rejected']}\n"
        f"labels against the renderer's truth ({result['camera'][0]}×{result['camera'][1]} camera): mean "
        f"{e['mean']} mm, max {e['max']} mm, {e['over_limit']} over {LABEL_LIMIT_MM} mm"
    )
