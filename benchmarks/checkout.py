"""An earlier commit of this repository, importable as `shapesense` (a benchmark's side-by-side baseline).

`git archive` writes the commit's tree into a folder, and a package tree mirrors the project's layout
(pyproject.toml `package-dir`: `shapesense` is cli/, `shapesense.host` is host/, …) with links into it.
A Python process with that folder first on PYTHONPATH imports the earlier code instead of the installed
checkout (the editable install's finder comes after the path), with the same venv's packages.
"""

from __future__ import annotations

import io
import os
import subprocess
import tarfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PARTS = ("host", "models", "calibration", "sim", "view", "benchmarks")  # shapesense.<part> is <part>/


def checkout(commit: str, where: Path) -> dict:
    """The environment (os.environ plus PYTHONPATH) whose `python -m shapesense` runs `commit`'s code."""
    source, packages = Path(where) / "source", Path(where) / "packages"
    archive = subprocess.run(["git", "-C", str(REPO), "archive", commit], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(source, filter="data")
    package = packages / "shapesense"
    package.mkdir(parents=True)
    for item in (source / "cli").iterdir():
        (package / item.name).symlink_to(item)
    for part in PARTS:
        (package / part).symlink_to(source / part)
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(packages), os.environ.get("PYTHONPATH", "")])}
