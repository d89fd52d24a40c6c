"""`make bench` (commissioning): both commissioning flows run the way a technician runs them, judged on data
they never touched.

Per patch (b, c, d and random arrays of severity 0.6–2.0): a virtual patch on a pty, a real `shapesense run`
daemon with a registry, and
- the camera flow: `shapesense commission --session S --socket D --rig R` with the documented defaults
  (500 distinct samples, coverage-driven stop, auto, verdict, install into the daemon's registry), the
  camera being the twin's rig (sim/devices/twin_camera.py: labels with the labelling benchmark's error) and
  the technician the rehearsal one (sim/physics/camera_technician.py), in real time;
- the jig flow: `shapesense commission --jig --session S --socket D` with the shipped jig (3 presses per
  former at its pace), the twin's jig technician pressing with placement errors within the jig's tolerance;
then the installed models (what the daemon now serves, read from the registry) on an independent set of
1000 twin samples of every family and level, against `shapesense adapt` (auto) and the paper's method on
170 independent labelled samples of the same patch. Rows: installed and reported error per flow, their
ratio, the ratio to adapt on 170, and the technician's time.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RANDOM_ARRAYS = 10
TEST_SAMPLES = 1000
REFERENCE_SAMPLES = 170
SESSION_LIMIT_S = 900.0  # the camera's recording stops here (a technician gives up)
RESULTS = Path(__file__).resolve().parent.parent / "calibration" / "commissioning_results.md"
ROWS = Path("bench/cache/commissioning")  # one finished patch's row a file: a stopped run resumes there
# what a row's figures depend on (the twin's firmware simulation, sim/firmware, plays no part in the flows)
CODE = ("calibration", "host", "models", "sim/physics", "sim/devices", "sim/render", "sim/dataset_gen.py")
CODE += ("benchmarks/commissioning.py", "benchmarks/adaptation.py")  # its test sets come from the latter


def patches(quick: bool) -> list:
    """ArrayParams of b, c, d and the random arrays (one in a quick run)."""
    from shapesense.sim.physics.sensor_array import builtin_array, random_array

    count = 1 if quick else RANDOM_ARRAYS
    severities = np.linspace(0.6, 2.0, count) if count > 1 else [1.6]
    arrays = [builtin_array(k) for k in ("bc" if quick else "bcd")]
    return arrays + [random_array(900 + i, round(float(s), 2)) for i, s in enumerate(severities)]


JIG_FAMILIES = ("bend_long", "bend_short", "diagonal")  # the test families of the jig's whole-width formers


def jig_levels(jig=None) -> tuple[int, ...]:
    """The levels whose bends' radii overlap the jig's whole-width formers' (R 80–140 mm: levels 2 and 3)."""
    from shapesense.calibration.jig.formers import BEND_KINDS, Jig
    from shapesense.sim.physics import plate

    jig = jig or Jig.load()
    radii = [abs(f.radius_mm) for f in jig.formers if f.kind in BEND_KINDS]
    return tuple(
        lv
        for lv in range(1, plate.LEVELS + 1)
        if plate.level_radii_mm(lv)[0] <= max(radii) and plate.level_radii_mm(lv)[1] >= min(radii)
    )


def jig_range(test, levels: tuple[int, ...] | None = None) -> np.ndarray:
    """The test samples (N,) bool of the kind the jig's whole-width formers press: bends along any axis at the
    levels of their radii (`jig_levels`); what the jig's report states its bends figure for."""
    names = np.array(test.metadata["families"])[np.maximum(test.family, 0)]
    levels = jig_levels() if levels is None else levels
    return np.isin(names, JIG_FAMILIES) & (test.family >= 0) & np.isin(test.level, levels)


def served(model_dir: Path, test) -> tuple[np.ndarray, np.ndarray | None]:
    """Under an installed model, as the daemon runs it (its card's tare and commissioned range): each test
    sample's mean point error (N,) mm, and its SHAPE `in_range` (N,) bool (None when the card has no range)."""
    from shapesense.models.evaluate import OnnxModel

    model = OnnxModel(model_dir)
    inputs = model.normalise(test.strain_counts)  # (N, 6)
    errors = np.linalg.norm(model.model.predict(inputs) - test.points_mm, axis=-1).mean(axis=1)
    return errors, model.model.in_range(inputs)


def installed_error(model_dir: Path, test) -> float:
    """Mean point error (mm) of an installed model on a test set."""
    return float(served(model_dir, test)[0].mean())


def _reference(base: Path, params, seed: int, test, tmp: Path) -> dict:
    """`shapesense adapt` (auto) and the paper's method on 170 independent samples, on the test set."""
    from shapesense.benchmarks.adaptation import cached_dataset
    from shapesense.models.adapt import AdaptConfig, adapt_and_save

    data = cached_dataset(params, REFERENCE_SAMPLES, 8000 + seed)
    out = {}
    for method in ("auto", "paper"):
        adapt_and_save(base, data, tmp / method, AdaptConfig(method=method, use_all=True))
        out[method] = installed_error(tmp / method, test)
    return out


@contextlib.contextmanager
def _served(params, seed: int, patch_id: str, motion, tmp: Path, base: Path):
    """A virtual patch moved by `motion` and a real daemon serving it with a registry: (patch, socket, registry)."""
    from shapesense.host.run_cli import spawn_daemon
    from shapesense.sim.devices.virtual_device import VirtualPatch

    sock, registry = tmp / "d.sock", tmp / "registry"
    with VirtualPatch(tmp / "tty", array=params, seed=seed, patch_id=patch_id, motion=motion) as patch:
        daemon = spawn_daemon(tmp / "tty", sock, base, tmp / "state", tmp / "daemon.log", registry=registry)
        try:
            yield patch, sock, registry
        finally:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(10)


class _ReadAloud(io.TextIOBase):
    """The tool's terminal, read by the technician as it is written: every message goes on to `listener` too."""

    def __init__(self, out, listener):
        self.out, self.listener = out, listener

    def write(self, text: str) -> int:
        """Writes through and lets the technician read the message (wrapped lines and all)."""
        self.out.write(text)
        self.listener(text)
        return len(text)

    def flush(self) -> None:
        """Flushes the terminal."""
        self.out.flush()


def _command(argv: list[str]) -> argparse.Namespace:
    """The commission command line as a technician types it, parsed by the tool's own parser."""
    from shapesense.calibration import commission_cli

    parser = argparse.ArgumentParser()
    commission_cli.configure(parser)
    return parser.parse_args(argv)


def camera_flow(params, seed: int, base: Path, test, tmp: Path) -> dict:
    """The documented camera commissioning through the daemon; the installed model on the test set."""
    from shapesense.calibration import commission_cli
    from shapesense.sim.devices.twin_camera import twin_frames
    from shapesense.sim.physics.camera_technician import CameraTechnician
    from shapesense.sim.render.stereo_rig import default_rig

    patch_id = f"CAM{seed}"
    (tmp / "rig.json").write_text(default_rig().to_json())
    technician = CameraTechnician(seed)
    with _served(params, seed, patch_id, technician, tmp, base) as (patch, sock, registry):
        args = _command(["--session", str(tmp / "session"), "--socket", str(sock), "--rig", str(tmp / "rig.json")])
        start = time.monotonic()
        frames = _Timed(twin_frames(technician, patch._t0, SESSION_LIMIT_S, seed=seed))
        with contextlib.redirect_stderr(_ReadAloud(sys.stderr, technician.hear)):  # the guidance, followed
            code = commission_cli.run(args, frames)
        command_s = time.monotonic() - start
    result = _flow_result(code, registry / patch_id, tmp / "session", test, command_s)
    result["guidance_s"] = None if frames.last is None else round(frames.last - start, 1)
    return result


class _Timed:
    """The camera's frames, noting when the collection took its last one (the end of the guided bending)."""

    def __init__(self, frames):
        self.frames, self.last = iter(frames), None

    def __iter__(self):
        return self

    def __next__(self):
        frame = next(self.frames)
        self.last = time.monotonic()
        return frame


def jig_flow(params, seed: int, base: Path, test, tmp: Path) -> dict:
    """The documented jig commissioning through the daemon (shipped jig, its presses and pace)."""
    from shapesense.calibration import commission_cli
    from shapesense.calibration.jig.formers import Jig
    from shapesense.sim.physics.jig import JigTechnician, press_schedule

    jig, patch_id = Jig.load(), f"JIG{seed}"
    schedule = press_schedule(jig, jig.presses, np.random.default_rng(seed))
    technician = JigTechnician(schedule, jig.hold_s, jig.move_s, start_s=4.0)  # the tool is up by then
    with _served(params, seed, patch_id, technician, tmp, base) as (_, sock, registry):
        args = _command(["--jig", "--session", str(tmp / "session"), "--socket", str(sock)])
        start = time.monotonic()
        code = commission_cli.run(args)
        command_s = time.monotonic() - start
    return _flow_result(code, registry / patch_id, tmp / "session", test, command_s)


def _flow_result(code: int, installed: Path, session: Path, test, command_s: float) -> dict:
    """Exit status, the installed model's independent error, what the tool reported, the time."""
    report_path = session / "report" / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    after = report.get("reported") or report.get("after") or {}  # camera: every sample when not fitted on
    errors, inside = served(installed, test) if (installed / "model.onnx").exists() else (None, None)  # (N,)
    return {
        "in_range_fraction": None if inside is None else round(float(inside.mean()), 3),
        "installed_in_range_mm": None if inside is None or not inside.any() else float(errors[inside].mean()),
        "installed_beyond_range_mm": None if inside is None or inside.all() else float(errors[~inside].mean()),
        "exit": code,
        "reported_held_out_mm": (report.get("after") or {}).get("mean_distance_mm"),
        "reported_over_range_mm": (report.get("after_over_range") or {}).get("mean_distance_mm"),
        "verdict": report.get("verdict"),
        "installed_mm": None if errors is None else float(errors.mean()),
        "installed_jig_range_mm": None if errors is None else float(errors[jig_range(test)].mean()),
        "reported_mm": after.get("mean_distance_mm"),
        "reported_bends_mm": (report.get("after_by_kind") or {}).get("bends"),  # jig: its whole-width formers
        "reported_standard_error_mm": after.get("standard_error_mm"),
        "samples": report.get("samples_adapted", report.get("presses")),
        "method": report.get("method"),
        "reasons": report.get("verdict_reasons", []),
        "beyond_range": report.get("beyond_range") or [],  # cells the patch's gauges read saturated
        "command_s": round(command_s, 1),
    }


def run_benchmark(quick: bool = False) -> dict:
    """Every patch through both flows; the table and whether the targets hold (written after every patch, so
    a run stopped part-way leaves the patches it finished in the results file, marked partial).

    A patch's row is kept in ROWS under the committed code's hash: a run of the same code reuses it, and a
    second run of the same command started beside the first takes the patches the first has not claimed
    (the full run is 13 patches of ~15 min; two share a 2-core machine)."""
    from shapesense.benchmarks.adaptation import cached_dataset
    from shapesense.benchmarks.commissioning_report import line, result_of, results_markdown
    from shapesense.host.registry import SHIPPED_BASE_MODEL

    version, arrays = code_version(), patches(quick)
    saved = [ROWS / f"{p.array_id}-{i}-{version}.json" if version else None for i, p in enumerate(arrays)]

    def finished() -> list[dict]:
        return [json.loads(path.read_text()) for path in saved if path and path.exists()]

    rows = []
    for i, params in enumerate(arrays):
        if saved[i] and saved[i].exists():  # finished by an earlier run of the same code: a 13-patch run takes hours
            rows.append(json.loads(saved[i].read_text()))
            print(f"   {line(rows[-1])} (from {saved[i]})", flush=True)
            continue
        claim = saved[i].with_suffix(".claim") if saved[i] else None
        if claim and not _claim(claim):
            print(f"   {params.array_id}: being run by another run of this benchmark ({claim})", flush=True)
            continue
        try:
            test = cached_dataset(params, TEST_SAMPLES, 7000 + i)
            with tempfile.TemporaryDirectory() as name:
                tmp = Path(name)
                row = {"array": params.array_id, "reference_170": _reference(SHIPPED_BASE_MODEL, params, i, test, tmp)}
                for flow, run_flow in (("camera", camera_flow), ("jig", jig_flow)):
                    (tmp / flow).mkdir()
                    row[flow] = run_flow(params, 100 + i, SHIPPED_BASE_MODEL, test, tmp / flow)
            rows.append(_ratios(row))
            if saved[i]:
                saved[i].write_text(json.dumps(rows[-1]))
        finally:
            if claim:
                claim.unlink(missing_ok=True)
        print(f"   {line(rows[-1])}", flush=True)
        done = finished() if version else rows
        if len(done) < len(arrays):
            RESULTS.write_text(results_markdown(result_of(done, quick, len(arrays), version)))
    result = result_of(finished() if version else rows, quick, len(arrays), version)
    RESULTS.write_text(results_markdown(result))
    return result


def _claim(path: Path) -> bool:
    """Claims a patch for this process (a file holding its pid); False while another live process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            holder = int(path.read_text() or 0)
            os.kill(holder, 0)  # raises when no such process: a run that died left its claim
            return holder == os.getpid()
        except (ValueError, ProcessLookupError, FileNotFoundError):
            path.unlink(missing_ok=True)
            return _claim(path)
        except PermissionError:  # a live process of another user
            return False
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return True


def summary(result: dict) -> str:
    """The figures in a few lines (for `shapesense bench`)."""
    from shapesense.benchmarks.commissioning_report import summary_line

    return summary_line(result)


def code_version(root: Path = RESULTS.parents[1]) -> str | None:
    """A hash of the committed code a row's figures depend on (`CODE`, but the results file the run itself
    rewrites), or None outside git or when the working tree changes that code: a finished row is kept, and
    reused, only for a run of the same commit's code."""
    git, written = ["git", "-C", str(root)], str(RESULTS.relative_to(RESULTS.parents[1]))  # the run's own output
    listed = subprocess.run([*git, "ls-tree", "-r", "HEAD", "--", *CODE], capture_output=True, text=True)
    files = [line for line in listed.stdout.splitlines() if not line.endswith("\t" + written)]
    exclude = f":(exclude){written}"
    dirty = subprocess.run([*git, "status", "--porcelain", "--", *CODE, exclude], capture_output=True, text=True)
    if listed.returncode or not files or dirty.stdout.strip():
        return None
    return hashlib.sha256("\n".join(files).encode()).hexdigest()[:12]


def _ratios(row: dict) -> dict:
    """The ratios the targets are stated in."""
    auto, paper = row["reference_170"]["auto"], row["reference_170"]["paper"]
    for flow in ("camera", "jig"):
        r = row[flow]
        r["ratio_to_adapt_170"] = None if r["installed_mm"] is None else round(r["installed_mm"] / auto, 3)
        reported, installed = r["reported_mm"], r["installed_mm"]
        r["reported_over_installed"] = round(reported / installed, 3) if reported and installed else None
        in_range, bends = r["installed_jig_range_mm"], r.get("reported_bends_mm")
        r["reported_over_jig_range"] = round(bends / in_range, 3) if bends and in_range else None
        served = r.get("installed_in_range_mm")  # the error on what the daemon serves as in range
        r["reported_over_in_range"] = round(reported / served, 3) if reported and served else None
    cam, jig = row["camera"]["installed_mm"], row["jig"]["installed_mm"]
    row["jig_over_camera"] = round(jig / cam, 3) if cam and jig else None
    row["jig_below_paper_170"] = bool(jig is not None and jig < paper)
    return row
