"""`make flash` rehearsed end to end: the simulated board behind Debian's Optiboot resets as a program opens its
port (an Uno's DTR line), avrdude writes a changed image through the bootloader, and the board then runs it."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from shapesense.host import protocol as p
from shapesense.sim.firmware.board import FIRMWARE_DIR, OPTIBOOT_HEX, SimulatedBoard

pytestmark = [pytest.mark.firmware, pytest.mark.slow]
CHANGED_ID = 0x5EED1E55  # the new image's build id (make's BUILD_ID, otherwise the source hash)
AFTER_FLASH_RESET_CAUSE = 0x02  # Optiboot 4.4 leaves through its watchdog, which reads as the reset pin
OTHER_LAYOUT_ID = 0x0DD1A40D  # an image whose static RAM is laid out otherwise
POWER_ON = 0x01  # what its first boot after the flash says (firmware/README.md, "Reset cause")
TOOLS = ("build_id.py", "arduino_sketch.py", "firmware_size.py")  # what firmware/Makefile runs


def _firmware_with_another_ram_layout(where: Path) -> Path:
    """A copy of the firmware (and the tools its Makefile runs) with 16 more bytes of static RAM in front of
    `.noinit`, as a developer's change that adds a buffer makes it."""
    shutil.copytree(FIRMWARE_DIR, where / "firmware", ignore=shutil.ignore_patterns("build"))
    (where / "tools").mkdir()
    for tool in TOOLS:
        shutil.copy(FIRMWARE_DIR.parent / "tools" / tool, where / "tools" / tool)
    app = where / "firmware" / "src" / "app.cpp"
    text = app.read_text()
    assert text.count("void setup() {") == 1
    app.write_text(
        text.replace(
            "void setup() {", "static volatile uint8_t added_buffer[16];\n\nvoid setup() {\n    added_buffer[0] = 1;"
        )
    )
    return where / "firmware"


def _hellos(sent: bytes) -> list[p.Hello]:
    """Every HELLO in what the board sent (Optiboot's STK500 replies in between are bytes no frame checks)."""
    return [m for m in p.FrameDecoder().feed(sent) if isinstance(m, p.Hello)]


def _hello(link: Path, timeout_s: float = 10.0) -> p.Hello:
    """Opens the port as the daemon does (which resets the board: the bootloader first), asks for HELLO."""
    decoder, next_ask = p.FrameDecoder(), 0.0
    deadline = time.monotonic() + timeout_s
    with serial.Serial(str(link), 250000, timeout=0.05) as port:
        while time.monotonic() < deadline:
            if time.monotonic() >= next_ask:
                port.write(p.encode_frame(p.hello_command()))
                next_ask = time.monotonic() + 0.25
            for message in decoder.feed(port.read(256)):
                if isinstance(message, p.Hello):
                    return message
    raise AssertionError(f"no HELLO on {link} within {timeout_s} s")


def test_make_flash_writes_a_changed_image_through_optiboot_and_the_board_then_runs_it(tmp_path):
    if not OPTIBOOT_HEX.exists():
        pytest.skip("Debian's arduino-core-avr (optiboot_atmega328.hex) is not installed")
    link, sent = tmp_path / "uno", tmp_path / "sent.bin"
    # as firmware/README.md gives it: the simulated Uno on a pty, then the Makefile's flash target on that port
    board = subprocess.Popen(
        [sys.executable, "-m", "shapesense", "firmware", "pty", "--link", str(link), "--bootloader"]
        + ["--tx-log", str(sent)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert "behind optiboot_atmega328.hex" in board.stdout.readline()
        assert _hello(link).build_id != CHANGED_ID
        flash = ["make", "-s", "-C", str(FIRMWARE_DIR), "flash", f"PORT={link}", f"BUILD={tmp_path / 'build'}"]
        # (a loaded machine runs the simulated board slower than real time, so Optiboot is still blinking its LED
        # when avrdude's first syncs arrive: as on the chip, the USART keeps two and loses the rest, and avrdude
        # gets in sync; with every byte kept and answered late, each reply was off by one)
        run = subprocess.run([*flash, f"BUILD_ID={CHANGED_ID:#x}"], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stdout + run.stderr
        assert "bytes of flash verified" in run.stderr  # avrdude read the image back through Optiboot
        deadline = time.monotonic() + 10  # Optiboot leaves by its watchdog; the new image says HELLO unasked
        while not (new := [h for h in _hellos(sent.read_bytes()) if h.build_id == CHANGED_ID]):
            assert time.monotonic() < deadline, _hellos(sent.read_bytes())
            time.sleep(0.1)
        # its first boot, before any program opened the port again: the same static-RAM layout, so the marker
        # the old image left in .noinit is where the new one looks (firmware/README.md, "Reset cause")
        assert new[0].reset_cause == AFTER_FLASH_RESET_CAUSE, new[0]
        assert _hello(link).build_id == CHANGED_ID  # and answers after the reset its open causes
        # then an image with another static-RAM layout: its first boot finds no marker where it looks
        other = _firmware_with_another_ram_layout(tmp_path / "other")
        flash[3], flash[-1] = str(other), f"BUILD={tmp_path / 'build-other'}"
        run = subprocess.run([*flash, f"BUILD_ID={OTHER_LAYOUT_ID:#x}"], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stdout + run.stderr
        deadline = time.monotonic() + 10
        while not (new := [h for h in _hellos(sent.read_bytes()) if h.build_id == OTHER_LAYOUT_ID]):
            assert time.monotonic() < deadline, _hellos(sent.read_bytes())
            time.sleep(0.1)
        assert new[0].reset_cause == POWER_ON, new[0]
        assert board.poll() is None
    finally:
        board.terminate()
        board.wait(timeout=10)


@pytest.mark.parametrize("reset_on_open", [True, False], ids=["dtr", "no-dtr"])
def test_opening_the_port_resets_the_board_as_an_unos_dtr_line_does(tmp_path, reset_on_open):
    if not OPTIBOOT_HEX.exists():
        pytest.skip("Debian's arduino-core-avr (optiboot_atmega328.hex) is not installed")
    link = tmp_path / "uno"
    with SimulatedBoard(link, bootloader=OPTIBOOT_HEX, reset_on_open=reset_on_open):
        causes = [_hello(link).reset_cause, _hello(link).reset_cause]  # MCUSR at boot (firmware/PROTOCOL.md)
    # the board powered up before the first open; each open then pulses RESET (EXTRF), or nothing happens
    assert causes == ([0x02, 0x02] if reset_on_open else [0x01, 0x01])


@pytest.mark.parametrize(("board", "baud"), [("uno", 115200), ("nano", 115200), ("nano-old", 57600)])
def test_the_board_chooses_the_bootloaders_baud(board, baud):
    run = subprocess.run(
        ["make", "-s", "-n", "-C", str(FIRMWARE_DIR), "flash", f"BOARD={board}", "PORT=/dev/ttyUSB0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert f"-P /dev/ttyUSB0 -b {baud} -D" in run.stdout


def test_an_unknown_board_is_refused_before_avrdude_runs():
    run = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE_DIR), "flash", "BOARD=mega", "PORT=/dev/null"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode != 0 and "BOARD=mega: not a board this Makefile knows" in run.stdout
