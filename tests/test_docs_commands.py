"""Every command the technician's docs give is one the tool takes: each `shapesense …` line of their shell
blocks is parsed by the tool's own parser, verbatim (a renamed or removed flag fails here, not in the field).
The commissioning tests run the flows themselves (tests/calibration)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from shapesense.main import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = ("README.md", "calibration/README.md", "calibration/JIG.md", "host/README.md")


def documented_commands(path: Path) -> list[str]:
    """The `shapesense` command lines in a Markdown file's sh blocks (continuations joined, `&` dropped)."""
    commands = []
    for block in re.findall(r"```(?:sh|bash|console)\n(.*?)```", path.read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0] == "shapesense":
                commands.append(" ".join(shlex.quote(w) for w in words if w != "&"))
    return commands


COMMANDS = [(doc, command) for doc in DOCS if (ROOT / doc).exists() for command in documented_commands(ROOT / doc)]


def test_the_technicians_docs_give_commands():
    docs = {doc for doc, _ in COMMANDS}
    assert {"calibration/README.md", "calibration/JIG.md"} <= docs
    assert any("commission --jig --session" in c for _, c in COMMANDS)  # the jig flow as JIG.md gives it


@pytest.mark.parametrize(("doc", "command"), COMMANDS, ids=[f"{d}: {c[:60]}" for d, c in COMMANDS])
def test_a_documented_command_is_one_the_tool_takes(doc, command):
    parser = build_parser()
    try:
        args = parser.parse_args(shlex.split(command)[1:])
    except SystemExit as exc:
        pytest.fail(f"{doc} documents a command the tool refuses ({exc.code}): {command}")
    assert args.command


def test_the_collection_figures_in_the_technicians_doc_are_the_tools():
    import argparse

    from shapesense.calibration import collect, commission_cli

    parser = argparse.ArgumentParser()
    commission_cli.configure(parser)
    doc = " ".join((ROOT / "calibration/README.md").read_text().split())
    assert f"within {collect.DISTINCT_COUNTS:,.0f} counts".replace(",", " ") in doc
    assert f"toward `--samples` ({parser.get_default('samples')})" in doc
    assert f"`--max-speed`, {parser.get_default('max_speed'):g} mm/s by default" in doc
