"""PROTOCOL.md's "Adding a message" checklist, followed for a test-only command on a copy of the spec: the first
steps give the generated constants, length, offsets and layout, and the shared vectors are seen to lack it
until step 5 adds one (so the checklist's "the tests named fail until each is done" stays true); and on a copy
of the firmware and its tools, as a developer follows it: after steps 1 and 2 the board in simavr refuses the
command as unknown; with step 4 (its check in codec.cpp, its case in app.cpp's switch) the rebuilt image
answers it, and refuses a payload of the wrong length. The host side (step 3) is the command built from the
layout the generator made."""

from __future__ import annotations

import importlib.util
import json
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.sim.firmware.board import FIRMWARE_DIR, SimulatedBoard

ROOT = Path(__file__).resolve().parents[2]
SPEC = (ROOT / "firmware" / "PROTOCOL.md").read_text()
VECTORS = json.loads((ROOT / "firmware" / "protocol_vectors.json").read_text())
TOOLS = ("gen_protocol.py", "build_id.py", "arduino_sketch.py", "firmware_size.py")  # what firmware/Makefile runs
TEST_ONLY = 0x47  # the test's command's type id (the next free one after CMD_SET_BACKEND)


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


def _replace_once(path: Path, anchor: str, new: str) -> None:
    text = path.read_text()
    assert text.count(anchor) == 1, f"{path.name}: the anchor {anchor!r} is not there once"
    path.write_text(text.replace(anchor, new))


def _step_4(firmware: Path) -> None:
    """The C++ codec's check of the command and the firmware's handler (its case in the switch)."""
    _replace_once(
        firmware / "src" / "protocol" / "codec.cpp",
        "        default:\n            return ERR_UNKNOWN_COMMAND;",
        "        case CMD_TEST_ONLY:\n"
        "            return c.length == CMD_TEST_ONLY_PAYLOAD_BYTES ? 0 : ERR_BAD_LENGTH;\n"
        "        default:\n            return ERR_UNKNOWN_COMMAND;",
    )
    _replace_once(
        firmware / "src" / "app.cpp",
        "        case CMD_PING: {",
        "        case CMD_TEST_ONLY:\n            send_ack(command.type);\n            break;\n"
        "        case CMD_PING: {",
    )


def _build(firmware: Path, build: Path) -> Path:
    run = subprocess.run(
        ["make", "-s", "-C", str(firmware), "all", f"BUILD={build}"], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stdout + run.stderr
    return build / "shapesense.elf"


def _replies(link: Path, frames: list[bytes], timeout_s: float = 10.0) -> list:
    """Sends each frame once the board answers HELLO; the ACK or ERROR replies, in order."""
    decoder, replies, deadline = p.FrameDecoder(), [], time.monotonic() + timeout_s
    with serial.Serial(str(link), 250000, timeout=0.05) as port:
        while not any(isinstance(m, p.Hello) for m in decoder.feed(port.read(256))):
            assert time.monotonic() < deadline, "the board never said HELLO"
            port.write(p.encode_frame(p.hello_command()))
        for frame in frames:
            port.write(frame)
        while len(replies) < len(frames):
            assert time.monotonic() < deadline, f"replies so far: {replies}"
            replies += [m for m in decoder.feed(port.read(256)) if isinstance(m, p.Ack | p.ErrorReply)]
    return replies


@pytest.mark.firmware
@pytest.mark.slow  # two firmware builds, two boards in simavr
def test_the_checklist_gets_a_new_command_from_the_spec_into_the_firmware_in_simavr(tmp_path):
    tree = tmp_path / "tree"
    shutil.copytree(FIRMWARE_DIR, tree / "firmware", ignore=shutil.ignore_patterns("build"))
    (tree / "tools").mkdir()
    for tool in TOOLS:
        shutil.copy(ROOT / "tools" / tool, tree / "tools" / tool)
    (tree / "host").mkdir()
    spec = tree / "firmware" / "PROTOCOL.md"
    spec.write_text(_with_test_command(spec.read_text()))  # step 1
    generate = subprocess.run([sys.executable, str(tree / "tools" / "gen_protocol.py")], capture_output=True, text=True)
    assert generate.returncode == 0, generate.stdout + generate.stderr  # step 2, as the checklist gives it
    header = (tree / "firmware" / "src" / "protocol" / "protocol_constants.h").read_text()
    assert "CMD_TEST_ONLY_PAYLOAD_BYTES" in header and "CMD_TEST_ONLY_COUNT_OFFSET" in header
    loaded = importlib.util.spec_from_file_location("copy_constants", tree / "host" / "protocol_constants.py")
    constants = importlib.util.module_from_spec(loaded)
    loaded.loader.exec_module(constants)
    # step 3: the host's command, from the layout the generator made of the spec
    command = p.Command(constants.CMD_TEST_ONLY, struct.pack(constants.PAYLOAD_LAYOUTS[TEST_ONLY], 3, 500))
    frames = [p.encode_frame(command), p.encode_frame(p.Command(TEST_ONLY, command.payload[:2]))]

    before = _build(tree / "firmware", tmp_path / "build-before")
    with SimulatedBoard(tmp_path / "before", elf=before):
        refused = _replies(tmp_path / "before", frames[:1])
    assert refused == [p.ErrorReply(pc.ERR_UNKNOWN_COMMAND, TEST_ONLY)]  # the constants alone do nothing

    _step_4(tree / "firmware")
    after = _build(tree / "firmware", tmp_path / "build-after")
    with SimulatedBoard(tmp_path / "after", elf=after):
        answered = _replies(tmp_path / "after", frames)
    assert answered == [p.Ack(TEST_ONLY), p.ErrorReply(pc.ERR_BAD_LENGTH, TEST_ONLY)]
