"""A virtual patch on a pseudo-terminal: speaks the wire protocol exactly as the firmware does.

The strain comes from the twin (plate → gauges → bridges → HX711 counts) driven by a smooth random
sequence of deformations. Faults can be injected for tests: corrupted, dropped and garbage bytes, a
frozen or saturated channel, and unplugging (the pty disappears and comes back, as a USB unplug does).
"""

from __future__ import annotations

import collections
import dataclasses
import os
import pty
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.sim.physics import plate
from shapesense.sim.physics.gauge_faults import FaultState, GaugeFault
from shapesense.sim.physics.motion import DeformationSequence
from shapesense.sim.physics.sensor_array import ArrayParams, Electronics, builtin_array, gauge_strains

FIRMWARE_VERSION = (0, 1, 0)
BUILD_ID = 0x7717_0001  # marks the Python twin (the real firmware reports its source hash)
# A stall of the device's thread longer than this skips the ticks beyond it. A real board never skips a tick
# and the host's tty layer buffers 64 KB (about 25 s of frames), so a host that stalls for a second loses
# nothing; at 0.25 s a one-second stall of a loaded test machine took most of a 1.2 s jig press out of the
# stream (a fresh run's commissioning missed the press). The pty's own buffer still loses what overflows it.
MAX_CATCH_UP_S = 2.0


@dataclass
class Faults:
    """What to do to the byte stream and the channels; all off by default."""

    corrupt_rate: float = 0.0  # probability per byte of flipping one bit
    drop_rate: float = 0.0  # probability per byte of dropping it
    garbage_every_s: float = 0.0  # a burst of random bytes this often (0: never)
    garbage_bytes: int = 40
    frozen_channel: int | None = None  # this channel repeats its first reading
    saturated_channel: int | None = None  # this channel reads the ADC's positive limit
    # gauge failures from chosen times (sim/physics/gauge_faults.py)
    gauges: list[GaugeFault] = field(default_factory=list)


@dataclass(frozen=True)
class SentSample:
    """Ground truth of one sample frame the device produced."""

    sequence: int
    counts: tuple[int, ...]
    points_mm: np.ndarray  # (20, 3), relative to point 11
    sent_monotonic: float = 0.0  # time.monotonic() just after the frame's last byte was written
    intact: bool = True  # False when fault injection damaged or dropped any of its bytes


class VirtualPatch:
    """The virtual device; `start()` serves it on a pty, `link` is a stable symlink to the port."""

    def __init__(
        self,
        link: Path,
        *,
        array: ArrayParams | None = None,
        rate_hz: float = 80.0,
        seed: int = 0,
        patch_id: str = "",
        faults: Faults | None = None,
        history: int = 4096,
        protocol_version: int = pc.PROTOCOL_VERSION,  # another value plays an out-of-date firmware
        rest_s: float = 0.0,  # held flat this long before the motion starts (a commissioning rehearsal)
        motion=None,  # what the patch does: anything with at(t_s) -> Deformation (default: random bending)
        source=None,  # or recorded frames: anything with next_frame() -> RecordedFrame (sim/devices/replay.py)
    ):
        self.link = Path(link)
        self.protocol_version = protocol_version
        self.array = array or builtin_array("a")
        self.rate_hz = rate_hz
        self.patch_id = patch_id
        self.faults = faults or Faults()
        self.sent: collections.deque[SentSample] = collections.deque(maxlen=history)
        self.streaming = False
        self.sequence = 0
        self._rng = np.random.default_rng(seed)
        self._electronics = Electronics(self.array, np.random.default_rng(seed + 1))
        self._motion = motion or DeformationSequence(np.random.default_rng(seed + 2), rest_s=rest_s)
        self._source = source
        self._rx = b""
        self._master = self._slave = -1
        self._plugged = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._frozen: int | None = None
        self._gauge_faults = FaultState(self.faults.gauges, self.array.offset_counts, np.random.default_rng(seed + 3))

    def inject(self, fault: GaugeFault) -> None:
        """Adds a gauge failure while running (its start_s is on this patch's clock: seconds since creation)."""
        with self._lock:
            self._gauge_faults.faults.append(fault)

    def clock_s(self) -> float:
        """This patch's clock: seconds since it was created (what GaugeFault.start_s counts)."""
        return time.monotonic() - self._t0

    # ------------------------------------------------------------ lifecycle

    def start(self) -> VirtualPatch:
        """Creates the pty and the link, sends HELLO (as at boot), and serves in a thread."""
        self.plug()
        self._thread = threading.Thread(target=self._serve, name="virtual-patch", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stops serving and removes the port."""
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=5)
        self.unplug()

    def plug(self) -> None:
        """Connects: a new pty appears behind the link; the device boots (HELLO, not streaming)."""
        with self._lock:
            if self._plugged.is_set():
                return
            self._master, self._slave = pty.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(os.ttyname(self._slave))
            tmp.replace(self.link)
            self.streaming = False
            self._rx = b""
            self._plugged.set()
        self._send(p.encode_frame(self._hello()))

    def unplug(self) -> None:
        """Disconnects as a USB unplug does: the port disappears and open handles fail."""
        with self._lock:
            if not self._plugged.is_set():
                return
            self._plugged.clear()
            self.link.unlink(missing_ok=True)
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._master = self._slave = -1

    def __enter__(self) -> VirtualPatch:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------ protocol

    def _hello(self) -> p.Hello:
        return p.Hello(
            self.protocol_version,
            FIRMWARE_VERSION,
            BUILD_ID,
            pc.BACKEND_HX711,
            pc.CHANNELS,
            min(self.rate_hz, 655.35),  # the HELLO field is u16 centi-Hz
            self.streaming,
            1,
            self.patch_id,
        )

    def _handle(self, command: p.Command) -> bytes:
        error = p.command_error(command)
        if error:
            return p.encode_frame(p.ErrorReply(error, command.type))
        if command.type == pc.CMD_HELLO:
            return p.encode_frame(self._hello())
        if command.type == pc.CMD_PING:
            (host_time,) = struct.unpack("<Q", command.payload)
            return p.encode_frame(p.Pong(host_time, self._mcu_us()))
        if command.type == pc.CMD_START:
            self.streaming = True
        elif command.type == pc.CMD_STOP:
            self.streaming = False
        elif command.type == pc.CMD_SET_PATCH_ID:
            self.patch_id = command.payload.decode("ascii")
        return p.encode_frame(p.Ack(command.type))

    def _receive(self, data: bytes) -> None:
        """Splits host bytes into frames and answers each as the firmware does (validate_command)."""
        self._rx += data
        *frames, self._rx = self._rx.split(b"\0")
        if len(self._rx) > pc.MAX_ENCODED_BYTES:
            self._rx = b""
            frames.append(b"\xff" * (pc.MAX_ENCODED_BYTES + 1))  # overlong: answered as a bad frame
        for chunk in frames:
            if not chunk:
                continue
            try:
                msg_type, payload = p.decode_raw_frame(chunk)
            except p.FrameError as error:
                code = pc.ERR_BAD_CRC if error.kind == "crc_errors" else pc.ERR_BAD_FRAME
                self._send(p.encode_frame(p.ErrorReply(code, 0xFF)))
                continue
            self._send(self._handle(p.Command(msg_type, payload)))

    def _mcu_us(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6) & 0xFFFFFFFF

    def _replayed(self, t_s: float) -> bytes:
        """The next recorded frame, at this tick, with its gap before it and its masks."""
        frame = self._source.next_frame()
        self.sequence += frame.step - 1  # frames lost on the recorded line are missing again
        mcu_us = int(t_s * 1e6) & 0xFFFFFFFF
        sample = p.Sample(self.sequence & 0xFFFF, mcu_us, frame.readings, frame.fresh, frame.timeout, frame.saturated)
        points = frame.points_mm if frame.points_mm is not None else np.zeros((20, 3), np.float32)
        self.sent.append(SentSample(sample.sequence, sample.readings, points))
        self.sequence += 1
        return p.encode_frame(sample)

    def _sample(self, t_s: float) -> bytes:
        if self._source is not None:
            return self._replayed(t_s)
        deformation = self._motion.at(t_s)
        counts = self._electronics.counts(gauge_strains(deformation, self.array)[None, :], 1 / self.rate_hz)[0]
        saturated = 0
        if self.faults.frozen_channel is not None:
            c = self.faults.frozen_channel
            self._frozen = int(counts[c]) if self._frozen is None else self._frozen
            counts[c] = self._frozen
        if self.faults.saturated_channel is not None:
            counts[self.faults.saturated_channel] = pc.ADC_MAX_COUNTS
        counts, timeout = self._gauge_faults.apply(t_s, counts)
        for c in range(pc.CHANNELS):
            if counts[c] in (pc.ADC_MAX_COUNTS, pc.ADC_MIN_COUNTS) and not timeout >> c & 1:
                saturated |= 1 << c
        fresh = 0x3F & ~timeout
        mcu_us = int(t_s * 1e6) & 0xFFFFFFFF  # the board timestamps a sample when it takes it
        sample = p.Sample(self.sequence & 0xFFFF, mcu_us, tuple(int(v) for v in counts), fresh, timeout, saturated)
        self.sent.append(SentSample(sample.sequence, sample.readings, plate.feature_points(deformation)))
        self.sequence += 1
        return p.encode_frame(sample)

    # ------------------------------------------------------------ I/O

    def _damage(self, data: bytes) -> bytes:
        f = self.faults
        if not (f.corrupt_rate or f.drop_rate):
            return data
        out = bytearray()
        for byte in data:
            if f.drop_rate and self._rng.random() < f.drop_rate:
                continue
            if f.corrupt_rate and self._rng.random() < f.corrupt_rate:
                byte ^= 1 << int(self._rng.integers(8))
            out.append(byte)
        return bytes(out)

    def _send(self, data: bytes) -> bool:
        """Writes bytes (after fault injection); True when they all went out unchanged."""
        with self._lock:
            if self._master < 0:
                return False
            damaged = self._damage(data)
            try:
                return os.write(self._master, damaged) == len(data) and damaged == data
            except OSError:
                return False  # nobody reading, or the buffer is full: the bytes are lost, as on a real line

    def _serve(self) -> None:
        period = 1.0 / self.rate_hz
        next_sample = time.monotonic()
        next_garbage = time.monotonic() + (self.faults.garbage_every_s or 1e12)
        while not self._stop.is_set():
            if not self._plugged.wait(timeout=0.05):
                next_sample = time.monotonic()
                continue
            now = time.monotonic()
            timeout = max(0.0, min(next_sample, next_garbage) - now)
            master = self._master
            if master < 0:
                continue
            try:
                readable, _, _ = select.select([master], [], [], timeout)
                data = os.read(master, 512) if readable else b""
            except (OSError, ValueError):
                continue
            self._receive(data)
            now = time.monotonic()
            if now >= next_garbage:
                next_garbage = now + self.faults.garbage_every_s
                self._send(bytes(self._rng.integers(1, 256, self.faults.garbage_bytes, dtype=np.uint8)))
            if now >= next_sample:
                # The board samples at every tick of its own clock, however late this thread gets to it: a
                # starved thread must not add timing noise the firmware would not have (skipping to the present
                # put a stall's motion into one frame: the gauge health saw it as noise). The ticks it missed go
                # out now, back to back, as a board's frames queued in the link arrive after a host stall; past
                # MAX_CATCH_UP_S of them the clock jumps to the present (frames that never existed).
                if now - next_sample > MAX_CATCH_UP_S:
                    next_sample = now - period
                tick = next_sample
                next_sample += period
                if self.streaming:
                    intact = self._send(self._sample(tick - self._t0))
                    if self.sent:
                        self.sent[-1] = dataclasses.replace(
                            self.sent[-1], sent_monotonic=time.monotonic(), intact=intact
                        )
