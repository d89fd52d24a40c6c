"""The patch over serial: find the port, open it (surviving the Arduino's reset), identify, stream, reconnect.

`PatchLink.run()` loops until stopped: connect → HELLO (protocol version checked, patch id read) → START
→ read and decode frames, handing every batch of samples (one read's worth) to `on_samples` → on an
unplug or a silent line, close and reconnect with backoff (50 ms doubling to 1 s) as soon as the port is
back. Events go to `on_event(kind, details)`: connected, disconnected, error.
"""

from __future__ import annotations

import glob
import logging
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import serial
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.host.errors import ShapeSenseError

log = logging.getLogger("shapesense.serial")
USB_IDS = {
    (0x2341, None),
    (0x2A03, None),
    (0x1A86, 0x7523),
    (0x0403, 0x6001),
    (0x10C4, 0xEA60),
}  # Arduino, CH340, FTDI, CP210x
HELLO_TIMEOUT_S = 3.0  # the bootloader holds the board for a second or two after the reset that opening causes
HELLO_RETRY_S = 0.25  # CMD_HELLO is sent again this often until a MSG_HELLO comes
SILENCE_S = 1.0  # streaming but no byte for this long: the link is re-established


class ProtocolMismatchError(ShapeSenseError, RuntimeError):
    """The device speaks another protocol version."""


@dataclass
class LinkStats:
    """Counters of the serial link since the daemon started."""

    frames: int = 0
    sequence_gaps: int = 0  # frames lost, from 16-bit sequence gaps
    connects: int = 0
    disconnects: int = 0
    decoder: p.DecoderStats = field(default_factory=p.DecoderStats)


def find_port() -> str | None:
    """A likely patch port: the twin's link, /dev/serial/by-id, then a USB id known for Arduino boards."""
    runtime = os.environ.get("XDG_RUNTIME_DIR", "/run")
    for candidate in (f"{runtime}/shapesense/ttyPATCH", "/dev/shapesense"):
        if os.path.exists(candidate):
            return candidate
    by_id = sorted(glob.glob("/dev/serial/by-id/*"))
    for path in by_id:
        if any(tag in path for tag in ("Arduino", "ShapeSense", "1a86", "CH340", "FTDI", "CP210")):
            return path
    try:
        from serial.tools import list_ports

        for info in list_ports.comports():
            if info.vid is not None and any(info.vid == v and (pid is None or info.pid == pid) for v, pid in USB_IDS):
                return info.device
    except (ImportError, OSError):
        pass
    return by_id[0] if by_id else None


class PatchLink:
    """One patch on one port (or auto-detected), kept connected."""

    def __init__(
        self,
        port: str | None,
        on_samples: Callable[[list[p.Sample], float, float], None],
        on_event: Callable[[str, dict], None],
        baud: int = pc.BAUD_RATE,
        on_reply: Callable[[p.Message, float], None] | None = None,
    ):
        self.port_arg = port
        self.on_samples, self.on_event, self.baud = on_samples, on_event, baud
        self.on_reply = on_reply  # PONG, ACK and ERROR messages, with their host arrival time (monotonic)
        self.stats = LinkStats()
        self.hello: p.Hello | None = None
        self.connected = False
        self._serial: serial.Serial | None = None
        self._last_seq: int | None = None
        self._pending: list[bytes] = []
        self._poller: select.poll | None = None  # of the open port

    def send(self, frame: bytes) -> None:
        """Queues a command frame for the device (sent from the link's thread)."""
        self._pending.append(frame)

    def run(self, should_stop: Callable[[], bool], idle: Callable[[], None] = lambda: None) -> None:
        """Connects and streams until should_stop(); `idle` runs between reads (the daemon's clock pings)."""
        backoff = 0.05
        while not should_stop():
            port = self.port_arg or find_port()
            if not port or not os.path.exists(port):
                idle()
                time.sleep(backoff)
                backoff = min(backoff * 2, 1.0)
                continue
            try:
                self._connect(port)
                backoff = 0.05
                self._stream(should_stop, idle)
            except ProtocolMismatchError as exc:
                self.on_event("error", {"message": str(exc), "port": port})
                backoff = 5.0
            except (serial.SerialException, OSError, TimeoutError) as exc:
                if self.connected:
                    log.warning("patch on %s lost: %s", port, exc)
                else:
                    log.info("cannot connect to %s: %s", port, exc)
            finally:
                self._close(port)
            if not should_stop():
                time.sleep(backoff)
                backoff = min(backoff * 2, 1.0)

    def _connect(self, port: str) -> None:
        """Opens the port, waits for HELLO (asking for it), checks the version, starts streaming."""
        self._serial = serial.Serial(port, self.baud, timeout=0.01, exclusive=True)
        decoder = p.FrameDecoder(self.stats.decoder)
        deadline = time.monotonic() + HELLO_TIMEOUT_S
        next_ask = 0.0
        hello = None
        while hello is None:
            now = time.monotonic()
            if now > deadline:
                raise TimeoutError(f"no HELLO from {port} within {HELLO_TIMEOUT_S} s")
            if now >= next_ask:
                self._serial.write(p.encode_frame(p.hello_command()))
                next_ask = now + HELLO_RETRY_S
            for message in decoder.feed(self._serial.read(256)):
                if isinstance(message, p.Hello):
                    hello = message
        if hello.protocol_version != pc.PROTOCOL_VERSION:
            raise ProtocolMismatchError(
                f"device on {port} speaks protocol v{hello.protocol_version}; this daemon speaks "
                f"v{pc.PROTOCOL_VERSION}: update the firmware or the host"
            )
        self.hello = hello
        self._decoder = decoder
        self._serial.write(p.encode_frame(p.start_command()))
        self._last_seq = None
        self.connected = True
        self.stats.connects += 1
        self.on_event(
            "connected",
            {
                "port": port,
                "patch_id": hello.patch_id,
                "firmware": ".".join(map(str, hello.firmware_version)),
                "protocol": hello.protocol_version,
                "rate_hz": hello.sample_rate_hz,
                "reset_cause": hello.reset_cause,
                "connection": self.stats.connects,  # +1 per (re)connection: seq restarts after it
            },
        )

    def _stream(self, should_stop: Callable[[], bool], idle: Callable[[], None]) -> None:
        """Reads until the link fails or goes silent: waits for bytes (≤ 50 ms), then takes all that are there."""
        assert self._serial is not None
        last_byte = next_check = time.monotonic()
        while not should_stop():
            while self._pending:
                self._serial.write(self._pending.pop(0))
            chunk = self._read_available(0.05)
            arrival_wall, arrival_mono = time.time(), time.monotonic()
            if chunk:
                last_byte = arrival_mono
                samples = []
                for message in self._decoder.feed(chunk):
                    if isinstance(message, p.Sample):
                        samples.append(message)
                    elif isinstance(message, p.Hello):  # the board reset: ask it to stream again
                        self.hello = message
                        self._serial.write(p.encode_frame(p.start_command()))
                    elif self.on_reply is not None and not isinstance(message, p.FrameError):
                        self.on_reply(message, arrival_mono)
                if samples:
                    self._count(samples)
                    self.on_samples(samples, arrival_wall, arrival_mono)
            elif arrival_mono - last_byte > SILENCE_S:
                raise TimeoutError("the patch went silent")
            if not chunk or arrival_mono >= next_check:
                next_check = arrival_mono + 0.25
                if not os.path.exists(self._serial.port):
                    raise OSError("the port disappeared")
                idle()

    def _read_available(self, timeout_s: float) -> bytes:
        """Every byte waiting on the port, after waiting up to timeout_s for the first (one select, one read).

        pyserial's read(n) costs several system calls and timer objects per call; at 80–800 frames/s that
        is most of the link's CPU, so the open port's descriptor is read directly.
        """
        assert self._serial is not None
        fd = self._serial.fileno()
        if self._poller is None:  # poll, not select: no limit on descriptor numbers (many clients)
            self._poller = select.poll()
            self._poller.register(fd, select.POLLIN)
        if not self._poller.poll(timeout_s * 1000):
            return b""
        try:
            chunk = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):  # the port is non-blocking; a spurious wakeup
            return b""
        if not chunk:  # readable but empty: the device end is gone
            raise OSError("the port closed")
        return chunk

    def _count(self, samples: list[p.Sample]) -> None:
        """Frame and sequence-gap counters."""
        self.stats.frames += len(samples)
        if self._last_seq is not None:
            self.stats.sequence_gaps += (samples[0].sequence - self._last_seq - 1) % 65536
        self.stats.sequence_gaps += p.frames_lost(samples)
        self._last_seq = samples[-1].sequence

    def _close(self, port: str) -> None:
        """Closes the port; reports a disconnect if it was connected."""
        self._poller = None
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
            self._serial = None
        if self.connected:
            self.connected = False
            self.stats.disconnects += 1
            self.on_event("disconnected", {"port": port})
