"""The firmware builds within budget, and the PlatformIO file is valid for users with the internet."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"


def _build_id() -> int:
    """The sources' hash as tools/build_id.py computes it."""
    out = subprocess.run([sys.executable, FIRMWARE.parent / "tools" / "build_id.py", "--print"], capture_output=True)
    return int(out.stdout, 16)


def test_the_committed_build_id_is_the_sources_hash():
    run = subprocess.run([sys.executable, FIRMWARE.parent / "tools" / "build_id.py", "--check"], capture_output=True)
    assert run.returncode == 0, run.stdout  # make rewrites src/build_id.h when a source changes: commit it
    assert f"#define BUILD_ID 0x{_build_id():08x}UL" in (FIRMWARE / "src" / "build_id.h").read_text()


def test_platformio_pins_its_platform_and_framework():
    config = (FIRMWARE / "platformio.ini").read_text()
    assert "platform = atmelavr@" in config and "platformio/framework-arduino-avr@" in config


def test_size_within_budget():
    from shapesense.sim.firmware import board

    board.build()  # under the build lock: another test worker may be building the same files
    out = subprocess.run(["make", "-s", "-C", FIRMWARE, "size"], check=True, capture_output=True, text=True).stdout
    report = json.loads(out.strip().splitlines()[-1])
    assert 0 < report["flash_bytes"] < 16384
    assert 0 < report["ram_bytes"] < 1024
    assert (FIRMWARE / "build" / "shapesense.hex").stat().st_size > 0


def test_firmware_uses_no_heap():
    symbols = subprocess.run(
        ["avr-nm", FIRMWARE / "build" / "shapesense.elf"], check=True, capture_output=True, text=True
    ).stdout
    assert " malloc" not in symbols and " free" not in symbols


def test_platformio_config_has_uno_and_nano():
    pio = Path(sys.executable).parent / "pio"
    if not pio.exists():
        pio = shutil.which("pio")
    if not pio:
        pytest.skip("platformio is not installed (make setup installs it)")
    result = subprocess.run([pio, "project", "config", "--json-output"], cwd=FIRMWARE, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    envs = [section for section, _ in json.loads(result.stdout)]
    assert "env:uno" in envs and "env:nano" in envs


@pytest.mark.firmware
def test_the_sketch_folder_builds_as_the_arduino_ide_builds_it_and_runs(tmp_path):
    sys.path.insert(0, str(FIRMWARE.parent / "tools"))
    import arduino_sketch
    from shapesense.host import protocol as p
    from shapesense.sim.firmware.board import Injection, run_for

    report = arduino_sketch.build(FIRMWARE, tmp_path)  # firmware/firmware.ino + src/, the core's own recipes
    assert 0 < report["flash_bytes"] < 16384 and 0 < report["ram_bytes"] < 1024
    props = arduino_sketch.read_properties(arduino_sketch.PLATFORM / "platform.txt")
    assert "-std=gnu++11" in props["compiler.cpp.flags"]  # the IDE's flags, not the Makefile's
    run = run_for(1.0, elf=Path(report["elf"]), injections=[Injection.command(0.2, p.start_command())])
    hello = run.of_type(p.Hello)[0]
    assert hello.protocol_version == p.pc.PROTOCOL_VERSION
    assert hello.build_id == _build_id() != 0  # the same source hash as make's build (src/build_id.h)
    samples = run.samples()
    assert len(samples) > 50 and not run.wrong_values() and p.frames_lost(samples) == 0
    with pytest.raises(ValueError, match="needs"):
        arduino_sketch.build(FIRMWARE / "src", tmp_path / "x")  # not a sketch folder: no src.ino
