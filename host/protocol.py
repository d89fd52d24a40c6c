"""Host side of the wire protocol (firmware/PROTOCOL.md): COBS, CRC, messages, incremental decoder.

Pure: bytes in, messages out. Nothing here touches a serial port or a clock.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from shapesense.host import protocol_constants as pc
from shapesense.host.errors import ShapeSenseError

# ---------------------------------------------------------------- CRC and COBS


def crc16_ccitt_false(data: bytes, crc: int = pc.CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ pc.CRC_POLY) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """COBS-encodes ``data`` (no delimiter appended); the result holds no zero byte."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Decodes one COBS block (without its delimiter); raises ValueError when it is malformed."""
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        i += 1
        if code == 0:
            raise ValueError("zero byte inside a COBS frame")
        block = data[i : i + code - 1]
        if len(block) < code - 1:
            raise ValueError("COBS block runs past the frame")
        if 0 in block:
            raise ValueError("zero byte inside a COBS frame")
        out += block
        i += code - 1
        if code < 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------- messages


@dataclass(frozen=True)
class Hello:
    """MSG_HELLO: the device's identity and state."""

    protocol_version: int
    firmware_version: tuple[int, int, int]
    build_id: int
    backend: int
    channels: int
    sample_rate_hz: float
    streaming: bool
    reset_cause: int
    patch_id: str

    TYPE = pc.MSG_HELLO


@dataclass(frozen=True)
class Sample:
    """MSG_SAMPLE: six signed 24-bit readings with per-channel status bits."""

    sequence: int
    mcu_time_us: int
    readings: tuple[int, int, int, int, int, int]
    fresh_mask: int = 0x3F
    timeout_mask: int = 0
    saturated_mask: int = 0

    TYPE = pc.MSG_SAMPLE


@dataclass(frozen=True)
class Ack:
    """MSG_ACK: the command of this type was carried out."""

    command: int

    TYPE = pc.MSG_ACK


@dataclass(frozen=True)
class ErrorReply:
    """MSG_ERROR: a refused command or a bad frame (command 0xFF when unreadable)."""

    code: int
    command: int

    TYPE = pc.MSG_ERROR


@dataclass(frozen=True)
class Pong:
    """MSG_PONG: the host's ping timestamp echoed beside the MCU clock."""

    host_time: int
    mcu_time_us: int

    TYPE = pc.MSG_PONG


@dataclass(frozen=True)
class Command:
    """A host → device command: its type and raw payload."""

    type: int
    payload: bytes = b""


def hello_command() -> Command:
    """CMD_HELLO: ask the device to identify itself."""
    return Command(pc.CMD_HELLO)


def start_command() -> Command:
    """CMD_START: start streaming samples."""
    return Command(pc.CMD_START)


def stop_command() -> Command:
    """CMD_STOP: stop streaming samples."""
    return Command(pc.CMD_STOP)


PATCH_ID_CHARACTERS = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-")


def valid_patch_id(raw: bytes) -> bool:
    """Whether raw may be a patch id (PROTOCOL.md, CMD_SET_PATCH_ID): [A-Za-z0-9._-]{1,16}, not only dots.

    The firmware checks the same rule; the host names files after the id, so it must not name a path."""
    return 1 <= len(raw) <= pc.PATCH_ID_BYTES and set(raw) <= PATCH_ID_CHARACTERS and set(raw) != {ord(".")}


def set_patch_id_command(patch_id: str) -> Command:
    """CMD_SET_PATCH_ID: store a patch id ([A-Za-z0-9._-]{1,16}, not only dots) in the device's EEPROM."""
    raw = patch_id.encode("ascii", errors="replace")
    if not valid_patch_id(raw):
        raise ValueError(f"patch id must be 1-{pc.PATCH_ID_BYTES} characters from A-Z a-z 0-9 . _ - : {patch_id!r}")
    return Command(pc.CMD_SET_PATCH_ID, raw)


def set_analog_rate_command(rate_hz: int, oversampling: int = 0) -> Command:
    """CMD_SET_ANALOG_RATE: the analog backend's frame rate and conversions averaged per frame."""
    layout = pc.PAYLOAD_LAYOUTS[pc.CMD_SET_ANALOG_RATE]
    return Command(pc.CMD_SET_ANALOG_RATE, struct.pack(layout, rate_hz, oversampling))


def ping_command(host_time: int) -> Command:
    """CMD_PING: a clock-sync probe carrying a 64-bit host timestamp."""
    return Command(pc.CMD_PING, struct.pack(pc.PAYLOAD_LAYOUTS[pc.CMD_PING], host_time & 0xFFFFFFFFFFFFFFFF))


def set_backend_command(backend: int) -> Command:
    """CMD_SET_BACKEND: select BACKEND_HX711 or BACKEND_ANALOG."""
    return Command(pc.CMD_SET_BACKEND, struct.pack(pc.PAYLOAD_LAYOUTS[pc.CMD_SET_BACKEND], backend))


Message = Hello | Sample | Ack | ErrorReply | Pong | Command

# ---------------------------------------------------------------- payloads

# The payloads' layouts, generated from PROTOCOL.md's field tables (tools/gen_protocol.py)
_HELLO = struct.Struct(pc.PAYLOAD_LAYOUTS[pc.MSG_HELLO])
_SAMPLE = struct.Struct(pc.PAYLOAD_LAYOUTS[pc.MSG_SAMPLE])  # readings as 18 raw bytes: six i24
_PONG = struct.Struct(pc.PAYLOAD_LAYOUTS[pc.MSG_PONG])
FIXED_PAYLOAD_BYTES = pc.FIXED_PAYLOAD_BYTES  # generated from PROTOCOL.md's message headings


def frames_lost(samples: list[Sample]) -> int:
    """Frames missing between consecutive sample sequence numbers (16-bit wrap)."""
    return sum((b.sequence - a.sequence - 1) % 65536 for a, b in zip(samples, samples[1:], strict=False))


def encode_payload(message: Message) -> tuple[int, bytes]:
    """Returns (type, payload bytes) for a message."""
    if isinstance(message, Command):
        return message.type, message.payload
    if isinstance(message, Hello):
        major, minor, patch = message.firmware_version
        patch_id = message.patch_id.encode("ascii").ljust(pc.PATCH_ID_BYTES, b"\0")
        rate = round(message.sample_rate_hz * 100)
        return message.TYPE, _HELLO.pack(
            message.protocol_version,
            major,
            minor,
            patch,
            message.build_id,
            message.backend,
            message.channels,
            rate,
            int(message.streaming),
            message.reset_cause,
            patch_id,
        )
    if isinstance(message, Sample):
        readings = b"".join(int(r).to_bytes(3, "little", signed=True) for r in message.readings)
        masks = (message.fresh_mask, message.timeout_mask, message.saturated_mask)
        return message.TYPE, _SAMPLE.pack(message.sequence, message.mcu_time_us, readings, *masks)
    if isinstance(message, Ack):
        return message.TYPE, bytes([message.command])
    if isinstance(message, ErrorReply):
        return message.TYPE, bytes([message.code, message.command])
    if isinstance(message, Pong):
        return message.TYPE, _PONG.pack(message.host_time, message.mcu_time_us)
    raise TypeError(f"not a protocol message: {message!r}")


class FrameError(ShapeSenseError, ValueError):
    """A frame that could not be read; ``kind`` is one of FrameDecoder's counter names."""

    def __init__(self, kind: str, detail: str, raw: bytes = b""):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.raw = raw


def decode_payload(msg_type: int, payload: bytes) -> Message:
    """Parses the payload of one frame whose CRC was good; raises FrameError when it is wrong."""
    expected = FIXED_PAYLOAD_BYTES.get(msg_type)
    if msg_type == pc.CMD_SET_PATCH_ID:
        if not 1 <= len(payload) <= pc.PATCH_ID_BYTES:
            raise FrameError("length_errors", f"SET_PATCH_ID payload of {len(payload)} bytes")
        return Command(msg_type, payload)
    if expected is None:
        raise FrameError("unknown_types", f"unknown message type 0x{msg_type:02x}")
    if len(payload) != expected:
        raise FrameError("length_errors", f"type 0x{msg_type:02x}: {len(payload)} bytes, expected {expected}")
    if msg_type == pc.MSG_SAMPLE:
        sequence, mcu_time, raw, fresh, timeout, saturated = _SAMPLE.unpack(payload)
        readings = tuple(int.from_bytes(raw[3 * c : 3 * c + 3], "little", signed=True) for c in range(pc.CHANNELS))
        return Sample(sequence, mcu_time, readings, fresh, timeout, saturated)  # type: ignore[arg-type]
    if msg_type == pc.MSG_HELLO:
        f = _HELLO.unpack(payload)
        patch_id = f[10].rstrip(b"\0").decode("ascii", errors="replace")
        return Hello(f[0], (f[1], f[2], f[3]), f[4], f[5], f[6], f[7] / 100.0, bool(f[8]), f[9], patch_id)
    if msg_type == pc.MSG_ACK:
        return Ack(payload[0])
    if msg_type == pc.MSG_ERROR:
        return ErrorReply(payload[0], payload[1])
    if msg_type == pc.MSG_PONG:
        return Pong(*_PONG.unpack(payload))
    return Command(msg_type, payload)


def encode_frame(message: Message) -> bytes:
    """One complete frame on the wire: COBS(type, payload, CRC-16 LE) followed by 0x00."""
    msg_type, payload = encode_payload(message)
    if len(payload) > pc.MAX_PAYLOAD_BYTES:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {pc.MAX_PAYLOAD_BYTES}")
    body = bytes([msg_type]) + payload
    body += struct.pack("<H", crc16_ccitt_false(body))
    return cobs_encode(body) + b"\0"


def decode_raw_frame(encoded: bytes) -> tuple[int, bytes]:
    """Checks framing and CRC of one frame without its delimiter; returns (type, payload) or raises FrameError."""
    if not encoded:
        raise FrameError("framing_errors", "empty frame")
    if len(encoded) > pc.MAX_ENCODED_BYTES - 1:
        raise FrameError("framing_errors", f"frame of {len(encoded)} bytes is too long", encoded)
    try:
        body = cobs_decode(encoded)
    except ValueError as exc:
        raise FrameError("framing_errors", str(exc), encoded) from None
    if len(body) < 3:
        raise FrameError("framing_errors", f"frame of {len(body)} bytes is too short", encoded)
    (crc,) = struct.unpack_from("<H", body, len(body) - 2)
    if crc16_ccitt_false(body[:-2]) != crc:
        raise FrameError("crc_errors", "CRC mismatch", encoded)
    return body[0], body[1:-2]


def decode_frame(encoded: bytes) -> Message:
    """Decodes one frame without its delimiter; raises FrameError on any fault."""
    return decode_payload(*decode_raw_frame(encoded))


# Encoded length (without delimiter) of each fixed-size device → host frame: type + payload + CRC + 1.
_RECOVERABLE_LENGTHS = sorted({n + 4 for t, n in FIXED_PAYLOAD_BYTES.items() if t < 0x40}, reverse=True)


@dataclass
class DecoderStats:
    """Counters kept by FrameDecoder."""

    frames: int = 0
    bytes: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    length_errors: int = 0
    unknown_types: int = 0
    overflows: int = 0
    recovered: int = 0

    @property
    def bad_frames(self) -> int:
        """Every frame that was dropped, whatever the cause."""
        return self.crc_errors + self.framing_errors + self.length_errors + self.unknown_types + self.overflows


@dataclass
class FrameDecoder:
    """Incremental decoder: feed() any bytes, get the messages and errors completed by them.

    Never raises on input. After garbage it resynchronises at the next 0x00. When garbage without
    a delimiter is glued to the front of a good fixed-size frame, that frame is recovered from the
    tail of the chunk (see PROTOCOL.md, "Framing").
    """

    stats: DecoderStats = field(default_factory=DecoderStats)
    _buffer: bytearray = field(default_factory=bytearray)
    _overflowed: bool = False

    def feed(self, data: bytes) -> list[Message | FrameError]:
        """Consumes ``data``; returns what the delimiters in it completed, in order."""
        out: list[Message | FrameError] = []
        self.stats.bytes += len(data)
        start = 0
        while True:
            end = data.find(b"\0", start)
            if end < 0:
                self._append(data[start:])
                return out
            self._append(data[start:end])
            chunk, overflowed = bytes(self._buffer), self._overflowed
            self._buffer.clear()
            self._overflowed = False
            start = end + 1
            if chunk or overflowed:
                out.append(self._decode_chunk(chunk, overflowed))

    def _append(self, data: bytes) -> None:
        self._buffer += data
        # Keep only the tail: enough for the longest frame, which is all recovery can use.
        if len(self._buffer) > pc.MAX_ENCODED_BYTES:
            del self._buffer[: len(self._buffer) - pc.MAX_ENCODED_BYTES]
            self._overflowed = True

    def _decode_chunk(self, chunk: bytes, overflowed: bool) -> Message | FrameError:
        try:
            if overflowed:
                raise FrameError("overflows", "more bytes than the longest frame before a delimiter", chunk)
            message = decode_frame(chunk)
        except FrameError as error:
            recovered = self._recover(chunk)
            if recovered is not None:
                self.stats.recovered += 1
                self.stats.frames += 1
                setattr(self.stats, error.kind, getattr(self.stats, error.kind) + 1)
                return recovered
            setattr(self.stats, error.kind, getattr(self.stats, error.kind) + 1)
            return error
        self.stats.frames += 1
        return message

    @staticmethod
    def _recover(chunk: bytes) -> Message | None:
        for length in _RECOVERABLE_LENGTHS:
            if len(chunk) > length:
                try:
                    message = decode_frame(chunk[-length:])
                except FrameError:
                    continue
                if not isinstance(message, Command):
                    return message
        return None


def command_error(command: Command) -> int:
    """Checks a host command against the command table: 0 when valid, else an ERR_* code."""
    t, p = command.type, command.payload
    if t in (pc.CMD_HELLO, pc.CMD_START, pc.CMD_STOP):
        return 0 if not p else pc.ERR_BAD_LENGTH
    if t == pc.CMD_SET_PATCH_ID:
        if not 1 <= len(p) <= pc.PATCH_ID_BYTES:
            return pc.ERR_BAD_LENGTH
        return 0 if valid_patch_id(p) else pc.ERR_BAD_VALUE
    if t == pc.CMD_SET_ANALOG_RATE:
        if len(p) != pc.CMD_SET_ANALOG_RATE_PAYLOAD_BYTES:
            return pc.ERR_BAD_LENGTH
        rate, oversampling = struct.unpack(pc.PAYLOAD_LAYOUTS[t], p)
        ok = pc.ANALOG_RATE_MIN_HZ <= rate <= pc.ANALOG_RATE_MAX_HZ and oversampling <= pc.ANALOG_OVERSAMPLING_MAX
        return 0 if ok else pc.ERR_BAD_VALUE
    if t == pc.CMD_PING:
        return 0 if len(p) == pc.CMD_PING_PAYLOAD_BYTES else pc.ERR_BAD_LENGTH
    if t == pc.CMD_SET_BACKEND:
        if len(p) != pc.CMD_SET_BACKEND_PAYLOAD_BYTES:
            return pc.ERR_BAD_LENGTH
        return 0 if p[pc.CMD_SET_BACKEND_BACKEND_OFFSET] in (pc.BACKEND_HX711, pc.BACKEND_ANALOG) else pc.ERR_BAD_VALUE
    return pc.ERR_UNKNOWN_COMMAND


def raw_frame(msg_type: int, payload: bytes) -> bytes:
    """A frame with any type and payload, valid CRC; for tests and for sending unchecked commands."""
    body = bytes([msg_type]) + payload
    return cobs_encode(body + struct.pack("<H", crc16_ccitt_false(body))) + b"\0"
