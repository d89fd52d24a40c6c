"""Runs the real firmware ELF in simavr through the C harness (firmware/sim/simavr_harness.c).

Two ways: ``run_for`` simulates a fixed time and returns the captured bytes (fast, for tests and
benchmarks); ``SimulatedBoard`` bridges the UART to a pseudo-terminal at real-time pace, so that
pyserial talks to the simulated board as to a real one.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from shapesense.host import protocol

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
ELF = FIRMWARE_DIR / "build" / "shapesense.elf"
HARNESS = FIRMWARE_DIR / "build" / "simavr_harness"


def build() -> None:
    """Builds the firmware and the harness (make is incremental: a no-op when up to date)."""
    result = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), "all", "harness"], capture_output=True, text=True)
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
    messages: list = field(default_factory=list)
    decoder: protocol.FrameDecoder = field(default_factory=protocol.FrameDecoder)

    def samples(self) -> list[protocol.Sample]:
        """The sample frames, in order."""
        return [m for m in self.messages if isinstance(m, protocol.Sample)]

    def of_type(self, kind: type) -> list:
        """The decoded messages of one class, in order."""
        return [m for m in self.messages if isinstance(m, kind)]


def _options(
    rate_hz: float,
    injections: list[Injection],
    reset_at: list[float],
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
    for chip, t in dead.items():
        args += ["--dead", f"{chip}:{t}"]
    if adc_mv:
        args += ["--adc", ",".join(str(int(v)) for v in adc_mv)]
    if values_file:
        args += ["--values", str(values_file)]
    if eeprom:
        args += ["--eeprom", str(eeprom)]
    return args


def run_for(
    seconds: float,
    *,
    rate_hz: float = 80,
    injections: list[Injection] = (),
    reset_at: list[float] = (),
    dead: dict[int, float] | None = None,
    adc_mv: list[int] | None = None,
    values: list[list[int]] | None = None,
    eeprom: Path | None = None,
    timeout_s: float = 600,
) -> SimRun:
    """Simulates ``seconds`` of the board and returns its UART stream, decoded, with the harness's stats."""
    build()
    with tempfile.TemporaryDirectory(prefix="shapesense-sim-") as tmp:
        tmp_path = Path(tmp)
        values_file = None
        if values:
            values_file = tmp_path / "values.txt"
            values_file.write_text("".join(" ".join(str(int(v)) for v in row) + "\n" for row in values))
        args = [
            str(HARNESS),
            "--elf",
            str(ELF),
            "--seconds",
            str(seconds),
            "--out",
            str(tmp_path / "uart.bin"),
        ]
        args += ["--stats", str(tmp_path / "stats.json"), "--readout-log", str(tmp_path / "readouts.txt")]
        args += _options(rate_hz, list(injections), list(reset_at), dead or {}, adc_mv, values_file, eeprom)
        result = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s)
        if result.returncode:
            raise RuntimeError(f"simavr harness failed ({result.returncode}): {result.stderr.strip()}")
        wire = (tmp_path / "uart.bin").read_bytes()
        stats = json.loads((tmp_path / "stats.json").read_text())
        readouts = []
        for line in (tmp_path / "readouts.txt").read_text().splitlines():
            t, chip, value = line.split()
            readouts.append((float(t), int(chip), int(value)))
    run = SimRun(wire, stats, readouts)
    run.messages = [m for m in run.decoder.feed(wire) if not isinstance(m, protocol.FrameError)]
    return run


class SimulatedBoard:
    """The firmware in simavr with its UART on a pseudo-terminal; ``link`` is the port path to open.

    ``set_values`` feeds the emulated HX711s live (the digital twin's strain, in counts).
    """

    def __init__(self, link: Path, *, rate_hz: float = 80, eeprom: Path | None = None):
        build()
        self.link = Path(link)
        args = [str(HARNESS), "--elf", str(ELF), "--pty", str(self.link), "--control"]
        args += _options(rate_hz, [], [], {}, None, None, eeprom)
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

    def set_chip_dead(self, chip: int, dead: bool = True) -> None:
        """Makes one emulated HX711 stop (or resume) answering."""
        self._send(f"{'DEAD' if dead else 'ALIVE'} {chip}")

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
