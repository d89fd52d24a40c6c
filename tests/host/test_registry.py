"""The model registry (host/registry.py) on real model files: which model serves, reloads, broken files."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from shapesense.host.registry import SHIPPED_BASE_MODEL, ModelRegistry, safe_patch_id


def _registry(tmp_path: Path) -> ModelRegistry:
    shutil.copytree(SHIPPED_BASE_MODEL, tmp_path / "base")
    (tmp_path / "registry").mkdir()
    return ModelRegistry(tmp_path / "registry", tmp_path / "base")


def _install(tmp_path: Path, patch_id: str) -> Path:
    """A patch's own model: the registry's layout, REGISTRY/<id>/model.onnx."""
    shutil.copytree(SHIPPED_BASE_MODEL, tmp_path / "registry" / patch_id)
    return tmp_path / "registry" / patch_id / "model.onnx"


def test_the_base_serves_until_a_patch_with_its_own_model_connects(tmp_path):
    registry = _registry(tmp_path)
    (event,) = registry.poll()
    assert event.kind == "fallback" and "no patch connected yet" in event.message
    assert registry.model.path == tmp_path / "base" / "model.onnx"
    assert registry.poll() == []  # nothing changed: nothing reloaded
    (event,) = registry.select("P1")
    assert event.kind == "fallback" and "no model for patch 'P1'" in event.message
    own = _install(tmp_path, "P1")
    (event,) = registry.poll()
    assert event.kind == "loaded" and registry.model.path == own
    (event,) = registry.select("")
    assert event.kind == "fallback" and "the patch has no id" in event.message


def test_an_id_that_could_leave_the_registry_is_never_a_path(tmp_path):
    registry = _registry(tmp_path)
    for unsafe in ("../base", "a/b", "", "é", "x" * 17):
        assert not safe_patch_id(unsafe) and registry.patch_model_path(unsafe) is None
    assert registry.patch_model_path("SS-0042.v2") == tmp_path / "registry" / "SS-0042.v2" / "model.onnx"
    (event,) = registry.select("../base")
    assert event.kind == "fallback"


def test_a_broken_file_is_reported_once_and_the_previous_model_keeps_serving(tmp_path):
    registry = _registry(tmp_path)
    own = _install(tmp_path, "P2")
    assert registry.select("P2")[0].kind == "loaded"
    serving = registry.model
    good = own.read_bytes()
    broken = own.with_name("new.onnx")
    broken.write_bytes(b"not an onnx file")
    os.replace(broken, own)  # as the calibration tool replaces files: by rename
    (event,) = registry.poll()
    assert event.kind == "error" and f"still serving {serving.model_id}" in event.message
    assert registry.model is serving
    assert registry.poll() == []  # reported once; waits for the file to change
    fixed = own.with_name("fixed.onnx")
    fixed.write_bytes(good)
    os.replace(fixed, own)
    (event,) = registry.poll()
    assert event.kind == "loaded" and registry.model is not serving


def test_no_base_model_is_an_error_event_not_a_crash(tmp_path):
    registry = ModelRegistry(None, tmp_path / "missing")
    (event,) = registry.poll()
    assert event.kind == "error" and "no model at" in event.message and registry.model is None
