"""The ``shapesense`` console command lists and dispatches its subcommands."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from shapesense.main import COMMANDS, main

BIN = Path(sys.executable).parent


def test_help_lists_every_registered_subcommand():
    out = subprocess.run([BIN / "shapesense", "--help"], check=True, capture_output=True, text=True).stdout
    for name in COMMANDS:
        assert name in out


def test_no_subcommand_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_help_does_not_import_torch_or_opencv():
    probe = (
        "import sys; from shapesense.main import build_parser; build_parser(); "
        "print('torch' in sys.modules, 'cv2' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stdout
    assert out.split() == ["False", "False"]
