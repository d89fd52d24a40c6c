"""One exception hierarchy (host/errors.py): every exception class in the tree derives from ShapeSenseError."""

from __future__ import annotations

import ast
import builtins
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("host", "models", "calibration", "sim", "view", "cli", "benchmarks")
BUILTIN_ERRORS = {name for name, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, BaseException)}


def _exception_classes() -> dict[str, tuple[str, list[str]]]:
    """Every class in the product's sources whose base is an exception: name -> (file, base names)."""
    found: dict[str, tuple[str, list[str]]] = {}
    for part in PARTS:
        for path in (ROOT / part).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef):
                    bases = [b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases]
                    found[node.name] = (str(path.relative_to(ROOT)), bases)
    exceptions: dict[str, tuple[str, list[str]]] = {}
    changed = True
    while changed:  # a class is an exception when a base is a built-in exception or one found so far
        changed = False
        for name, (file, bases) in found.items():
            if name not in exceptions and any(b in BUILTIN_ERRORS or b in exceptions for b in bases):
                exceptions[name] = (file, bases)
                changed = True
    return exceptions


def test_every_exception_in_the_tree_is_a_shapesense_error():
    exceptions = _exception_classes()
    assert {"ModelError", "StreamLostError", "DatasetError", "FrameError"} <= set(exceptions)  # the scan works
    outside = {
        name: file
        for name, (file, bases) in exceptions.items()
        if name != "ShapeSenseError" and not any(b == "ShapeSenseError" or b in exceptions for b in bases)
    }
    assert not outside, f"exceptions that do not derive from host/errors.py ShapeSenseError: {outside}"


def test_the_hierarchy_is_real_and_keeps_the_builtin_bases():
    from shapesense.calibration.strain_recorder import StreamLostError
    from shapesense.host.errors import ShapeSenseError
    from shapesense.host.inference import ModelError

    assert issubclass(ModelError, ShapeSenseError) and issubclass(ModelError, ValueError)
    assert issubclass(StreamLostError, ShapeSenseError) and issubclass(StreamLostError, OSError)


def test_the_errors_table_lists_every_exception():
    doc = (ROOT / "host" / "README.md").read_text()
    table = doc[doc.index("## Errors") :]
    for name in _exception_classes():
        assert f"`{name}`" in table, f"host/README.md's Errors table does not list {name}"


def test_a_product_error_no_command_caught_exits_2_with_its_message(monkeypatch, capsys):
    from shapesense.host import patch_id_cli
    from shapesense.host.inference import ModelError
    from shapesense.main import main

    def broken(_args):
        raise ModelError("model.onnx: not a usable model (truncated)")

    monkeypatch.setattr(patch_id_cli, "run", broken)
    assert main(["patch-id", "NEWC"]) == 2
    assert "error: model.onnx: not a usable model (truncated)" in capsys.readouterr().err
