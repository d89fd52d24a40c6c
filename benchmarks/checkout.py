"""An earlier commit of this repository, importable as `shapesense` (a benchmark's side-by-side baseline).

`git archive` writes the commit's tree into a folder, and a package tree mirrors the project's layout
(pyproject.toml `package-dir`: `shapesense` is cli/, `shapesense.host` is host/, …) with links into it.
A Python process started with `-S` (no site: the editable install's finder, which would still resolve a
module the earlier tree lacks to this checkout, is never installed) and that folder, then the venv's
site-packages, on PYTHONPATH runs the earlier code with the same packages.
"""

from __future__ import annotations

import io
import os
import site
import subprocess
import tarfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PARTS = ("host", "models", "calibration", "sim", "view", "benchmarks")  # shapesense.<part> is <part>/


PYTHON_FLAGS = ("-S",)  # what the python that runs the checkout needs (see above)


def checkout(commit: str, where: Path) -> dict:
    """The environment (os.environ plus PYTHONPATH) whose `python -S -m shapesense` runs `commit`'s code."""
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
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(packages), *site.getsitepackages()])}
