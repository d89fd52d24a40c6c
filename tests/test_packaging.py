"""The project installs as one package, ``shapesense``, both editable and as a built wheel."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ["shapesense.host", "shapesense.models", "shapesense.calibration", "shapesense.sim"]


def test_editable_install_maps_folders_to_subpackages():
    import importlib

    for name in SUBPACKAGES:
        module = importlib.import_module(name)
        folder = name.split(".")[1]
        assert Path(module.__file__).parent == ROOT / folder, name


def test_no_bare_generic_packages_in_site_packages():
    import site

    for site_dir in site.getsitepackages():
        for bare in ("host", "models", "calibration", "sim", "cli"):
            assert not (Path(site_dir) / bare).exists(), f"bare package {bare} in {site_dir}"


@pytest.mark.slow
def test_built_wheel_holds_only_the_shapesense_package(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            tmp_path,
            ROOT,
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("shapesense-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top_levels = {n.split("/")[0] for n in names}
    assert top_levels == {"shapesense", wheel.name.split("-py3")[0] + ".dist-info"}
    for name in SUBPACKAGES:
        assert name.replace(".", "/") + "/__init__.py" in names
    for module in [*(ROOT / "sim").rglob("*.py"), *(ROOT / "calibration").rglob("*.py")]:  # pyproject lists each
        assert "shapesense/" + module.relative_to(ROOT).as_posix() in names
    assert "shapesense/calibration/jig/jig.json" in names  # the shipped jig, the jig flow's default
    # The wheel's package imports on its own, from the unpacked wheel rather than the checkout.
    target = tmp_path / "unpacked"
    zipfile.ZipFile(wheel).extractall(target)
    probe = "import shapesense.host, shapesense.main; print(shapesense.host.__file__)"
    out = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert out.strip().startswith(str(target))
