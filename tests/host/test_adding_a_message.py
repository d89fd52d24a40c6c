"""PROTOCOL.md's "Adding a message" checklist, followed for a test-only command on a copy of the spec: the first
steps give the generated constants, length, offsets and layout, and the shared vectors are seen to lack it
until step 5 adds one (so the checklist's "the tests named fail until each is done" stays true)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SPEC = (ROOT / "firmware" / "PROTOCOL.md").read_text()
VECTORS = json.loads((ROOT / "firmware" / "protocol_vectors.json").read_text())


def _generator():
    spec = importlib.util.spec_from_file_location("gen_protocol", ROOT / "tools" / "gen_protocol.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _with_test_command(text: str) -> str:
    """Step 1: its type id in the `message` table, and its section with the payload's layout."""
    row = "| CMD_SET_BACKEND | 0x46 | host → device: select the sampling backend, stored (MSG_ACK) |\n"
    section = "### CMD_SET_BACKEND (0x46), 1-byte payload\n"
    added = (
        "### CMD_TEST_ONLY (0x47), 3-byte payload\n\n| offset | field | type | meaning |\n|---|---|---|---|\n"
        "| 0 | level | u8 | a test-only level |\n| 1 | count | u16 | a test-only count |\n\n"
    )
    assert row in text and section in text
    text = text.replace(row, row + "| CMD_TEST_ONLY | 0x47 | host → device: a test-only command (MSG_ACK) |\n")
    return text.replace(section, added + section)


def _generated(text: str) -> dict:
    """Step 2: what tools/gen_protocol.py generates for the host from that text, as a module's names."""
    gen = _generator()
    tables = gen.parse_constants(text)
    tables.append(("payload_lengths", gen.parse_payload_lengths(text, tables)))
    layouts = gen.parse_layouts(text)
    tables.append(("payload_offsets", gen.offset_rows(layouts)))
    names: dict = {}
    exec(gen.render_python(tables, layouts), names)  # the generated module's text, run
    return names


def test_the_first_steps_give_the_new_commands_constants_length_offsets_and_layout():
    generated = _generated(_with_test_command(SPEC))
    assert generated["CMD_TEST_ONLY"] == 0x47 and generated["CMD_TEST_ONLY_PAYLOAD_BYTES"] == 3
    assert (generated["CMD_TEST_ONLY_LEVEL_OFFSET"], generated["CMD_TEST_ONLY_COUNT_OFFSET"]) == (0, 1)
    assert generated["PAYLOAD_LAYOUTS"][0x47] == "<BH"
    assert generated["FIXED_PAYLOAD_BYTES"][0x47] == 3
    # the real spec generates none of it: the copy is what changed
    assert "CMD_TEST_ONLY" not in _generated(SPEC)


def test_the_shared_vectors_lack_the_new_command_until_step_5_adds_one():
    generated = _generated(_with_test_command(SPEC))
    named = {k: v for k, v in generated.items() if k.startswith(("MSG_", "CMD_"))}
    types = {v for k, v in named.items() if not k.endswith(("_BYTES", "_OFFSET"))}
    covered = {case["type"] for case in VECTORS["frames"]} | {case["type"] for case in VECTORS["commands"]}
    # what tests/host/test_protocol_codec.py::test_every_message_type_has_vectors… would name
    assert types - covered == {0x47}
