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


FOLDER_OF = {"shapesense": "cli", **{f"shapesense.{f}": f for f in ALLOWED if f != "cli"}}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    package = next(name for name, folder in FOLDER_OF.items() if rel.parts[0] == folder)
    parts = [*package.split("."), *rel.parts[1:]]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_level_imports(path: Path, modules: set[str]) -> set[str]:
    """The project modules a file imports when it is imported (not inside functions): an import of a name
    from a module counts as that module, or the submodule when the name is one."""
    found = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in modules else node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return found & modules


def test_no_two_files_import_each_other_even_through_others():
    files: dict[str, Path] = {}
    for folder in ALLOWED:
        for path in (ROOT / folder).rglob("*.py"):
            files[_module_name(path)] = path
    graph = {name: _module_level_imports(path, set(files)) - {name} for name, path in files.items()}
    state: dict[str, int] = {}  # 1 on the path being walked, 2 done
    cycles = []

    def walk(name: str, trail: list[str]) -> None:
        state[name] = 1
        for nxt in sorted(graph[name]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join([*trail[trail.index(nxt) :], nxt]) if nxt in trail else f"{name} -> {nxt}")
            elif nxt not in state:
                walk(nxt, [*trail, nxt])
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            walk(name, [name])
    assert len(files) > 100 and any(graph.values())  # the scan sees the tree and its imports
    assert not cycles, cycles
