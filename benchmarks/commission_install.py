"""`make bench` (commission_install): the commissioning install without torch, as a technician's laptop gets it.

Fresh venvs are built from this checkout with pip from PyPI (network needed): `.[commission]` (the jig flow,
`shapesense adapt` and every method `auto` chooses among, the report) and `.[camera]` (the stereo rig's
OpenCV on top), and their size on disk is set against this checkout's development venv (`.[train,dev,view]`,
torch in it). In the `.[commission]` venv, from a cold start (5 repeats, medians): `shapesense adapt` on
510 samples of c, command to ONNX written; and the jig commissioning tool's start-up to its first prompt
("place the patch on former …") through a running daemon serving a virtual patch.
"""

from __future__ import annotations

import json
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.benchmarks.adaptation import cached_dataset
from shapesense.benchmarks.adaptation_timing import adapt_command
from shapesense.benchmarks.checkout import REPO

TARGETS = {"commission_install_mb": 350.0, "adapt_command_median_s": 2.0, "first_prompt_median_s": 1.5}
INSTALLS = ("commission", "camera")


def megabytes(folder: Path) -> float:
    """Size on disk of a folder (du, MiB)."""
    out = subprocess.run(["du", "-sm", str(folder)], check=True, capture_output=True, text=True).stdout
    return float(out.split()[0])


def fresh_venv(where: Path, extra: str) -> Path:
    """A new venv with this checkout installed (not editable) with one extra; its python."""
    subprocess.run([sys.executable, "-m", "venv", str(where)], check=True)
    python = where / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-compile", f"{REPO}[{extra}]"],
        check=True,
        capture_output=True,
        cwd=where,
    )
    return python


def first_prompt_s(python: Path, tmp: Path) -> float:
    """Seconds from starting `shapesense commission --jig` until its first prompt, through a running daemon."""
    from shapesense.host.registry import SHIPPED_BASE_MODEL
    from shapesense.host.run_cli import spawn_daemon
    from shapesense.sim.devices.virtual_device import VirtualPatch
    from shapesense.sim.physics.sensor_array import builtin_array

    sock, session = tmp / "s.sock", tmp / f"session-{time.monotonic_ns()}"
    with VirtualPatch(tmp / "tty", array=builtin_array("b"), seed=3, patch_id="B1"):
        registry = tmp / "registry"  # the tool installs where the daemon serves: it checks that first
        daemon = spawn_daemon(
            tmp / "tty", sock, SHIPPED_BASE_MODEL, tmp / "state", tmp / "daemon.log", registry=registry
        )
        try:
            command = [str(python), "-m", "shapesense", "commission", "--jig", "--session", str(session)]
            start = time.perf_counter()
            tool = subprocess.Popen([*command, "--socket", str(sock)], stderr=subprocess.PIPE, text=True, cwd=tmp)
            seen = None
            for line in tool.stderr:
                if "place the patch on former" in line:
                    seen = time.perf_counter() - start
                    break
            tool.send_signal(signal.SIGINT)
            tool.wait(20)
            if seen is None:
                raise RuntimeError("the jig tool ended without a prompt")
            return seen
        finally:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(10)


def run_benchmark(quick: bool = False) -> dict:
    """Sizes, the cold adapt command and the first prompt in the commission venv."""
    from shapesense.sim.physics.sensor_array import builtin_array

    repeats = 1 if quick else 5
    result: dict = {"targets": TARGETS, "installs_mb": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pythons = {}
        for extra in INSTALLS:
            pythons[extra] = fresh_venv(tmp / extra, extra)
            result["installs_mb"][extra] = megabytes(tmp / extra)
        result["installs_mb"]["development (train, dev, view)"] = megabytes(Path(sys.prefix))
        torch = Path(sys.prefix) / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
        result["torch_mb"] = megabytes(torch / "site-packages" / "torch")
        probe = subprocess.run([str(pythons["commission"]), "-c", "import torch"], capture_output=True)
        result["commission_has_torch"] = probe.returncode == 0
        data = tmp / "c.npz"
        cached_dataset(builtin_array("c"), 510 + 1000, 501).subset(np.arange(510)).save(data)
        env = {"PATH": f"{pythons['commission'].parent}:/usr/bin:/bin", "HOME": str(tmp)}
        runs = [adapt_command(data, tmp / f"adapted{i}", env, pythons["commission"]) for i in range(repeats)]
        prompts = [first_prompt_s(pythons["commission"], tmp) for _ in range(repeats)]
        shutil.rmtree(tmp / "camera")
    result["adapt"] = {f"{k}_median_s": round(statistics.median(r[k] for r in runs), 3) for k in runs[0]}
    result["adapt_command_median_s"] = result["adapt"]["command_median_s"]
    result["first_prompt_median_s"] = round(statistics.median(prompts), 3)
    result["all_s"] = {"adapt": runs, "first_prompt": prompts}
    result["met"] = {
        "commission_install_mb": result["installs_mb"]["commission"] <= TARGETS["commission_install_mb"],
        "adapt_command_median_s": result["adapt_command_median_s"] <= TARGETS["adapt_command_median_s"],
        "first_prompt_median_s": result["first_prompt_median_s"] <= TARGETS["first_prompt_median_s"],
        "no_torch": not result["commission_has_torch"],
    }
    return result


def summary(result: dict) -> str:
    """The sizes and the times against their targets."""
    verdict = {k: "met" if v else "MISSED" for k, v in result["met"].items()}
    lines = ["| install | MB on disk |", "|---|---|"]
    lines += [f"| `{name}` | {mb:.0f} |" for name, mb in result["installs_mb"].items()]
    lines += [
        "",
        f"torch alone: {result['torch_mb']:.0f} MB; torch importable in the commission venv:"
        f" {result['commission_has_torch']} ({verdict['no_torch']})",
        f"commission install: {result['installs_mb']['commission']:.0f} MB (target ≤"
        f" {TARGETS['commission_install_mb']:g} MB, {verdict['commission_install_mb']})",
        f"`shapesense adapt`, 510 samples of c, in the commission venv, command to ONNX written:"
        f" {result['adapt_command_median_s']:.2f} s median (target ≤ {TARGETS['adapt_command_median_s']:g} s,"
        f" {verdict['adapt_command_median_s']}); of it auto {result['adapt']['auto_median_s']:.2f} s (the card's"
        f" `finetune_s`), its final fit on cross-validation's all-sample fits"
        f" {result['adapt']['winner_fit_median_s']:.2f} s",
        f"the jig tool's start-up to its first prompt: {result['first_prompt_median_s']:.2f} s median (target ≤"
        f" {TARGETS['first_prompt_median_s']:g} s, {verdict['first_prompt_median_s']})",
        "",
        "all runs (s): " + json.dumps(result["all_s"]),
    ]
    return "\n".join(lines)
