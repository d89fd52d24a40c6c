"""The packages' dependency direction (README "Layout"), checked on every module's imports."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# package folder -> the project packages its modules may import (besides its own)
ALLOWED = {
    "host": set(),  # the daemon: numpy, pyserial, onnxruntime; nothing of the project above it
    "view": {"host"},  # a client of the daemon
    "models": {"host"},
    "calibration": {"host", "models"},
    "sim": {"host", "models", "calibration"},  # the twin speaks the wire protocol, writes datasets and rig files
    "benchmarks": {"host", "models", "calibration", "sim", "view"},  # they wire the twin to the product
    "cli": {"host", "models", "calibration", "sim", "view", "benchmarks"},
}
HEAVY_FOR_HOST = {"torch", "cv2", "matplotlib", "aiohttp"}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_every_package_imports_only_the_layers_below_it():
    wrong = []
    for folder, allowed in ALLOWED.items():
        for path in sorted((ROOT / folder).rglob("*.py")):  # sub-packages included (sim/physics, ...)
            where = path.relative_to(ROOT)
            for name in _imports(path):
                parts = name.split(".")
                if parts[0] == "shapesense" and len(parts) > 1 and parts[1] in ALLOWED:
                    if parts[1] != folder and parts[1] not in allowed:
                        wrong.append(f"{where} imports {name}")
                if folder == "host" and parts[0] in HEAVY_FOR_HOST:
                    wrong.append(f"{where} imports {name}")
    assert not wrong, wrong


# sim's sub-packages (sim/README.md): the physics below everything, then the devices, the simulated board
# and the renderer, each on the physics alone; the top-level modules (datasets, command line) use any
SIM_ALLOWED = {"physics": set(), "devices": {"physics"}, "firmware": {"physics"}, "render": {"physics"}}


def test_the_twins_parts_import_only_its_physics():
    wrong = []
    for part, allowed in SIM_ALLOWED.items():
        for path in sorted((ROOT / "sim" / part).rglob("*.py")):
            for name in _imports(path):
                parts = name.split(".")
                if parts[:2] == ["shapesense", "sim"] and len(parts) > 2 and parts[2] in SIM_ALLOWED:
                    if parts[2] != part and parts[2] not in allowed:
                        wrong.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not wrong, wrong
    assert sorted(p.name for p in (ROOT / "sim").iterdir() if (p / "__init__.py").exists()) == sorted(SIM_ALLOWED)


def test_the_check_sees_a_wrong_import(tmp_path):
    bad = tmp_path / "x.py"
    bad.write_text("from shapesense.models.bundle import save\nimport torch\n")
    assert {"shapesense.models.bundle", "torch"} <= _imports(bad)


def _private_uses(path: Path) -> list[str]:
    """`from shapesense.x import _name` and `module._name` on a project module imported by name."""
    tree = ast.parse(path.read_text())
    modules, found = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("shapesense"):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append(f"from {node.module} import {alias.name}")
                modules.add(alias.asname or alias.name)  # may be a module (`from shapesense.x import y`)
        elif isinstance(node, ast.Import):
            modules.update(a.asname for a in node.names if a.name.startswith("shapesense") and a.asname)
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in modules
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            found.append(f"{node.value.id}.{node.attr}")
    return found


def test_no_module_uses_another_modules_private_names():
    wrong = [
        f"{path.relative_to(ROOT)}: {use}"
        for folder in ALLOWED
        for path in sorted((ROOT / folder).rglob("*.py"))
        for use in _private_uses(path)
    ]
    assert not wrong, "private names used across modules (make them public, or keep them inside):\n" + "\n".join(wrong)
