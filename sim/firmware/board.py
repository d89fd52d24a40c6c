"""Runs the real firmware ELF in simavr through the C harness (sim/firmware/simavr_harness.c).

Two ways: ``run_for`` simulates a fixed time and returns the captured bytes (fast, for tests and
benchmarks); ``SimulatedBoard`` bridges the UART to a pseudo-terminal at real-time pace, so that
pyserial talks to the simulated board as to a real one.
"""

from __future__ import annotations

import fcntl
import json
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from shapesense.host import protocol

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
ELF = FIRMWARE_DIR / "build" / "shapesense.elf"
OPTIBOOT_HEX = Path("/usr/share/arduino/hardware/arduino/avr/bootloaders/optiboot/optiboot_atmega328.hex")  # Debian
HARNESS = FIRMWARE_DIR / "build" / "simavr_harness"


def build() -> None:
    """Builds the firmware and the harness (make is incremental: a no-op when up to date).

    One build at a time across processes (a lock file in the build folder): two simulations started at once
    (test workers, two demos) would otherwise compile into the same files and one could load the other's
    half-written ELF."""
    build_dir = FIRMWARE_DIR / "build"
    build_dir.mkdir(exist_ok=True)
    with open(build_dir / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        result = subprocess.run(
            ["make", "-s", "-C", str(FIRMWARE_DIR), "all", "harness"], capture_output=True, text=True
        )
    if result.returncode:
        raise RuntimeError(f"firmware build failed:\n{result.stdout}\n{result.stderr}")


@dataclass
class Injection:
    """Bytes sent to the firmware at a simulated time."""

    at_s: float
    data: bytes

    @classmethod
    def command(cls, at_s: float, command: protocol.Command) -> Injection:
        """A framed host command at ``at_s``."""
        return cls(at_s, protocol.encode_frame(command))


@dataclass
class SimRun:
    """What a fixed-time simulation produced."""

    wire: bytes
    stats: dict
    readouts: list[tuple[float, int, int]]  # (time_us, chip, value) for every value the chips shifted out
    conversions: list[tuple[float, int, int, int]] = field(default_factory=list)  # (time_us, chip, index, value)
    messages: list = field(default_factory=list)
    decoder: protocol.FrameDecoder = field(default_factory=protocol.FrameDecoder)

    def samples(self) -> list[protocol.Sample]:
        """The sample frames, in order."""
        return [m for m in self.messages if isinstance(m, protocol.Sample)]

    def of_type(self, kind: type) -> list:
        """The decoded messages of one class, in order."""
        return [m for m in self.messages if isinstance(m, kind)]

    def wrong_values(self, chips: range = range(6)) -> list[tuple[int, int]]:
        """(sequence, chip) of every fresh reading that is not a new conversion of that chip: each chip's
        fresh readings must be its converted values in order, each one at most once (a subsequence)."""
        converted: dict[int, list[int]] = {c: [] for c in chips}
        for _, chip, _, value in self.conversions:
            if chip in converted:
                converted[chip].append(value)
        position = dict.fromkeys(chips, 0)
        wrong = []
        for sample in self.samples():
            for chip in chips:
                if not sample.fresh_mask & (1 << chip):
                    continue
                values, start = converted[chip], position[chip]
                try:
                    position[chip] = values.index(sample.readings[chip], start) + 1
                except ValueError:
                    wrong.append((sample.sequence, chip))
        return wrong


@dataclass
class ChipFaults:
    """Line faults of the emulated HX711s, as (chip, simulated time s) pairs, and each chip's oscillator."""

    spread: list[float] | None = None  # chip c at rate × (1 + spread[c])
    phase_us: list[float] | None = None  # chip c's first conversion
    alive: list[tuple[int, float]] = field(default_factory=list)  # reconnects (after `dead`)
    stuck_low: list[tuple[int, float]] = field(default_factory=list)
    release: list[tuple[int, float]] = field(default_factory=list)

    def options(self) -> list[str]:
        """The harness's command-line options."""
        args = []
        if self.spread is not None:
            args += ["--spread", ",".join(f"{v:.6f}" for v in self.spread)]
        if self.phase_us is not None:
            args += ["--phase", ",".join(f"{v:.1f}" for v in self.phase_us)]
        for flag, events in (("--alive", self.alive), ("--stuck-low", self.stuck_low), ("--release", self.release)):
            for chip, t in events:
                args += [flag, f"{chip}:{t}"]
        return args


def _options(
    rate_hz: float,
    injections: list[Injection],
    reset_at: list[float],
    hang_at: list[float],
    dead: dict[int, float],
    adc_mv: list[int] | None,
    values_file: Path | None,
    eeprom: Path | None,
) -> list[str]:
    args = ["--rate", str(rate_hz)]
    for inj in injections:
        args += ["--inject", f"{inj.at_s}:{inj.data.hex()}"]
    for t in reset_at:
        args += ["--reset-at", str(t)]
    for t in hang_at:
        args += ["--hang-at", str(t)]
    for chip, t in dead.items():
        args += ["--dead", f"{chip}:{t}"]
    if adc_mv:
        args += ["--adc", ",".join(str(int(v)) for v in adc_mv)]
    if values_file:
        args += ["--values", str(values_file)]
    if eeprom:
        args += ["--eeprom", str(eeprom)]
    return args


def run_for(seconds: float, *, timeout_s: float = 600, **options) -> SimRun:
    """Simulates ``seconds`` of the board and returns its UART stream, decoded, with the harness's stats.

    options: those of `start_run` (rate_hz, injections, reset_at, hang_at: times the firmware hangs in a loop
    that never returns, so that only its watchdog resets it, dead, adc_mv, values, eeprom, chips,
    bootloader: an Intel HEX file run from the boot section at every reset, as on an Uno; elf: another
    firmware build than the Makefile's).
    """
    return start_run(seconds, **options).result(timeout_s)


def start_run(
    seconds: float,
    *,
    rate_hz: float = 80,
    injections: list[Injection] = (),
    reset_at: list[float] = (),
    hang_at: list[float] = (),
    dead: dict[int, float] | None = None,
    adc_mv: list[int] | None = None,
    values: list[list[int]] | None = None,
    eeprom: Path | None = None,
    chips: ChipFaults | None = None,
    bootloader: Path | None = None,
    elf: Path | None = None,
) -> RunningSim:
    """Starts a fixed-time simulation in the background (e.g. a soak beside other tests); see `run_for`."""
    build()
    tmp = tempfile.TemporaryDirectory(prefix="shapesense-sim-")
    tmp_path = Path(tmp.name)
    values_file = None
    if values:
        values_file = tmp_path / "values.txt"
        values_file.write_text("".join(" ".join(str(int(v)) for v in row) + "\n" for row in values))
    args = [str(HARNESS), "--elf", str(elf or ELF), "--seconds", str(seconds), "--out", str(tmp_path / "uart.bin")]
    args += ["--stats", str(tmp_path / "stats.json"), "--readout-log", str(tmp_path / "readouts.txt")]
    args += ["--conversion-log", str(tmp_path / "conversions.txt")]
    args += _options(rate_hz, list(injections), list(reset_at), list(hang_at), dead or {}, adc_mv, values_file, eeprom)
    args += chips.options() if chips else []
    args += ["--bootloader", str(bootloader)] if bootloader else []
    process = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return RunningSim(process, tmp)


@dataclass
class RunningSim:
    """A fixed-time simulation running in the background."""

    process: subprocess.Popen
    tmp: tempfile.TemporaryDirectory

    def result(self, timeout_s: float = 600) -> SimRun:
        """Waits for the simulation to end and decodes what it produced."""
        try:
            _, stderr = self.process.communicate(timeout=timeout_s)
            if self.process.returncode:
                raise RuntimeError(f"simavr harness failed ({self.process.returncode}): {stderr.strip()}")
            tmp_path = Path(self.tmp.name)
            wire = (tmp_path / "uart.bin").read_bytes()
            stats = json.loads((tmp_path / "stats.json").read_text())
            readouts = [_parse(line, (float, int, int)) for line in _lines(tmp_path / "readouts.txt")]
            conversions = [_parse(line, (float, int, int, int)) for line in _lines(tmp_path / "conversions.txt")]
        finally:
            if self.process.poll() is None:
                self.process.kill()
                self.process.wait()
            self.tmp.cleanup()
        run = SimRun(wire, stats, readouts, conversions)
        run.messages = [m for m in run.decoder.feed(wire) if not isinstance(m, protocol.FrameError)]
        return run


def stack_headroom(run: SimRun, elf: Path = ELF) -> dict:
    """How deep the run's stack went and the SRAM left between it and the static data (bytes): the
    harness's lowest SP after any instruction, against the ELF's `_end` (the first byte past .data, .bss and
    .noinit; the firmware has no heap)."""
    symbols = subprocess.run(["avr-nm", str(elf)], check=True, capture_output=True, text=True).stdout
    end = next(int(line.split()[0], 16) & 0xFFFF for line in symbols.splitlines() if line.endswith(" _end"))
    lowest, ramend = run.stats["lowest_sp"], run.stats["ramend"]
    return {
        "deepest_stack_bytes": ramend - lowest,
        "headroom_bytes": lowest + 1 - end,
        "sram_bytes": ramend + 1 - 0x100,
    }


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _parse(line: str, types: tuple) -> tuple:
    return tuple(kind(field) for kind, field in zip(types, line.split(), strict=True))


class SimulatedBoard:
    """The firmware in simavr with its UART on a pseudo-terminal; ``link`` is the port path to open.

    ``set_values`` feeds the emulated HX711s live (the digital twin's strain, in counts). bootloader: an
    Intel HEX file in the boot section (OPTIBOOT_HEX: an Uno's), so that avrdude can flash the board through
    the port; reset_on_open (the default with a bootloader): the board resets whenever a program opens the
    port, as an Uno's DTR line resets it. tx_log: a file that gets every byte the board sends, as it goes,
    also while no program has the port open (what it said after a flash, before anyone opened it again).
    elf: another firmware image to run (default: this checkout's, built first).
    """

    def __init__(
        self,
        link: Path,
        *,
        rate_hz: float = 80,
        eeprom: Path | None = None,
        bootloader: Path | None = None,
        reset_on_open: bool | None = None,
        tx_log: Path | None = None,
        elf: Path | None = None,
    ):
        build()
        self.link = Path(link)
        args = [str(HARNESS), "--elf", str(elf or ELF), "--pty", str(self.link), "--control"]
        args += ["--out", str(tx_log)] if tx_log else []
        args += _options(rate_hz, [], [], [], {}, None, None, eeprom)
        args += ["--bootloader", str(bootloader)] if bootloader else []
        args += ["--reset-on-open"] if (bootloader is not None if reset_on_open is None else reset_on_open) else []
        self.process = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
        )
        deadline = time.monotonic() + 10
        while not self.link.exists():
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("simavr harness did not create its pty")
            time.sleep(0.01)

    def _send(self, line: str) -> None:
        assert self.process.stdin is not None
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()

    def set_values(self, counts: list[int]) -> None:
        """Sets the six values the emulated HX711s will convert next."""
        self._send("V " + " ".join(str(int(c)) for c in counts))

    def reset(self) -> None:
        """Pulses the board's reset line (as opening the port does on an Arduino)."""
        self._send("RESET")

    def close(self) -> None:
        """Stops the simulation and removes the port link."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def __enter__(self) -> SimulatedBoard:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
