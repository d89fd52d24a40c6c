"""Commissioning and `shapesense adapt` on the `commission` install (README.md): no torch, no OpenCV.

The commands run in a fresh Python process whose path starts with `torch` and `cv2` packages that cannot be
imported, as on a field laptop where they were never installed: anything on their way that imports either
fails them. The daemon and the virtual patch run in this process, as they would beside the tool.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from daemon_helpers import DaemonThread, shipped_base_copy
from shapesense.calibration.jig.formers import JIG_FILE, Jig
from shapesense.host.daemon import DaemonConfig
from shapesense.models.evaluate import OnnxModel
from shapesense.sim import dataset_gen
from shapesense.sim.devices.virtual_device import VirtualPatch
from shapesense.sim.physics.jig import JigTechnician, press_schedule
from shapesense.sim.physics.sensor_array import builtin_array, random_array

pytestmark = pytest.mark.slow  # fits and a whole jig session


ABSENT = ("torch", "cv2")  # what the commission install leaves out (pyproject.toml)


def _without_torch(tmp_path) -> dict:
    """An environment whose Python cannot import torch or cv2."""
    shims = tmp_path / "absent"
    for name in ABSENT:
        (shims / name).mkdir(parents=True, exist_ok=True)
        (shims / name / "__init__.py").write_text(
            f"raise ModuleNotFoundError(\"No module named '{name}'\", name={name!r})\n"
        )
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(shims), os.environ.get("PYTHONPATH", "")])}


def _shapesense(args: list[str], env: dict, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "shapesense", *args], env=env, capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize("name", ABSENT)
def test_the_shims_really_keep_torch_and_opencv_out(tmp_path, name):
    probe = subprocess.run([sys.executable, "-c", f"import {name}"], env=_without_torch(tmp_path), capture_output=True)
    assert probe.returncode != 0 and f"No module named '{name}'".encode() in probe.stderr


TORCH_FREE = ("shapesense.calibration", "shapesense.host")  # every module of these imports on that install
TORCH_FREE_MODULES = ("adapt", "base_runtime", "baselines", "fits", "fitted", "mlp_fit", "model_files", "onnx_compose")


def test_every_commissioning_module_imports_without_torch_or_opencv(tmp_path):
    camera = {  # the camera flow's modules: OpenCV is the camera install's
        f"shapesense.calibration.{name}"
        for name in ("camera_sources", "collect", "ground_truth", "rig_check", "stereo")
    }
    probe = f"""
import importlib, pkgutil
absent = []
for package in {TORCH_FREE!r}:
    for info in pkgutil.walk_packages(importlib.import_module(package).__path__, package + "."):
        try:
            importlib.import_module(info.name)
        except ModuleNotFoundError as exc:
            absent.append((info.name, exc.name))
for name in {TORCH_FREE_MODULES!r}:
    importlib.import_module("shapesense.models." + name)
print(absent)
"""
    done = subprocess.run([sys.executable, "-c", probe], env=_without_torch(tmp_path), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    absent = dict(eval(done.stdout))  # noqa: S307 (our own probe's repr)
    assert set(absent) <= camera and set(absent.values()) <= {"cv2"}, absent


def test_adapt_auto_runs_without_torch_and_the_torch_methods_say_what_they_need(tmp_path):
    env = _without_torch(tmp_path)
    data = tmp_path / "c.npz"
    dataset_gen.generate(builtin_array("c"), 400, seed=5).save(data)
    done = _shapesense(["adapt", "--data", str(data), "--out", str(tmp_path / "m"), "--samples", "170"], env)
    assert done.returncode == 0, done.stderr
    card = json.loads((tmp_path / "m" / "card.json").read_text())
    report = card["metrics"]["adaptation"]
    assert report["after"]["mean_distance_mm"] < 0.5 * report["before"]["mean_distance_mm"]
    truth = dataset_gen.generate(builtin_array("c"), 300, seed=50)  # samples the adaptation never saw
    served = np.linalg.norm(OnnxModel(tmp_path / "m").predict(truth.strain_counts) - truth.points_mm, axis=-1)
    assert served.mean() < 0.5 * report["before"]["mean_distance_mm"]
    refused = _shapesense(["adapt", "--data", str(data), "--out", str(tmp_path / "p"), "--method", "paper"], env)
    assert refused.returncode == 2 and "need torch" in refused.stderr and "[train]" in refused.stderr
    assert not (tmp_path / "p" / "model.onnx").exists()


def test_a_whole_jig_commissioning_runs_without_torch_through_the_daemon(tmp_path):
    doc = json.loads(JIG_FILE.read_text())
    doc.update(hold_s=1.2, move_s=0.6, presses=1)  # the shipped jig's formers at a test's pace
    (tmp_path / "jig.json").write_text(json.dumps(doc))
    jig = Jig.load(tmp_path / "jig.json")
    technician = JigTechnician(press_schedule(jig, 1, np.random.default_rng(5)), jig.hold_s, jig.move_s, start_s=4.0)
    array = random_array(12, 1.0)
    base, sock, registry = shipped_base_copy(tmp_path / "base"), tmp_path / "s.sock", tmp_path / "registry"
    with (
        VirtualPatch(tmp_path / "tty", array=array, seed=6, patch_id="NT12", motion=technician),
        DaemonThread(DaemonConfig(str(tmp_path / "tty"), sock, base, registry, tmp_path)) as daemon,
    ):
        args = ["commission", "--jig", str(tmp_path / "jig.json"), "--session", str(tmp_path / "session")]
        done = _shapesense([*args, "--socket", str(sock), "--registry", str(registry)], _without_torch(tmp_path))
        installed = registry / "NT12" / "card.json"
        installed_id = json.loads(installed.read_text())["model_id"] if installed.exists() else None
        deadline = time.monotonic() + 10
        while daemon.channel.registry.model.model_id != installed_id and time.monotonic() < deadline:
            time.sleep(0.1)
        served_id = daemon.channel.registry.model.model_id
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "session" / "report" / "report.json").read_text())
    assert report["verdict"] == "PASS" and served_id == installed_id == report["model_id"]
    truth = dataset_gen.generate(array, 400, seed=78)
    installed_model = OnnxModel(registry / "NT12")
    after = np.linalg.norm(installed_model.predict(truth.strain_counts) - truth.points_mm, axis=-1).mean()
    tared = OnnxModel(base).predict(truth.strain_counts, installed_model.model.card_tare)
    assert after < np.linalg.norm(tared - truth.points_mm, axis=-1).mean()
