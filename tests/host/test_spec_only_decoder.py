"""A second decoder, written from firmware/PROTOCOL.md alone (it shares no code with host/protocol.py or the
generator): it reads the message table and the field tables from the spec's text, and decodes every shared
vector as the spec says, both as a strict receiver and with the optional recovery the host does."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SPEC = (ROOT / "firmware" / "PROTOCOL.md").read_text()
VECTORS = json.loads((ROOT / "firmware" / "protocol_vectors.json").read_text())


def _constants() -> dict[str, int]:
    """Every `| NAME | value | meaning |` row of the spec's constant tables."""
    rows = re.findall(r"^\| ([A-Z][A-Z0-9_]+) \| (-?0x[0-9A-Fa-f]+|-?\d+) \|", SPEC, re.M)
    return {name: int(value, 0) for name, value in rows}


def _layouts() -> dict[int, tuple[str, list[tuple[str, int, str]]]]:
    """type -> (name, [(field, offset, type)]) from each `### NAME (0xNN), N-byte payload` section's table."""
    constants, layouts = _constants(), {}
    sections = re.split(r"^### ", SPEC, flags=re.M)[1:]
    for section in sections:
        heading = section.splitlines()[0]
        fixed = re.match(r"(\w+) \((0x[0-9A-F]+)\), (\d+)-byte payload", heading)
        if not fixed:
            continue
        table = section.split("| offset | field | type | meaning |\n", 1)[1].split("\n\n", 1)[0]
        fields = re.findall(r"^\| (\d+) \| (\w+) \| ([^|]+?) \|", table, re.M)
        layouts[int(fixed.group(2), 16)] = (fixed.group(1), [(f, int(o), t) for o, f, t in fields])
        assert constants[fixed.group(1)] == int(fixed.group(2), 16)
    return layouts


LAYOUTS = _layouts()
LENGTHS = {t: int(re.search(rf"\({t:#04x}\), (\d+)-byte", SPEC, re.I).group(1)) for t in LAYOUTS}
MAX_ENCODED = _constants()["MAX_ENCODED_BYTES"]


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE as the spec gives it: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def cobs_decode(data: bytes) -> bytes | None:
    """The spec's COBS: blocks of a code c and c - 1 bytes; a zero after every block but the last and the 255s."""
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data):
            return None
        out += data[i + 1 : i + code]
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def _value(kind: str, raw: bytes):
    if kind.startswith("char["):
        return raw.rstrip(b"\0").decode("ascii")
    if "i24" in kind:
        return [int.from_bytes(raw[k : k + 3], "little", signed=True) for k in range(0, len(raw), 3)]
    return int.from_bytes(raw, "little")


def decode(chunk: bytes) -> tuple[int, dict] | None:
    """One chunk between delimiters: (type, fields) of a good device frame, or None (dropped)."""
    if len(chunk) > MAX_ENCODED - 1:
        return None
    body = cobs_decode(chunk)
    if body is None or len(body) < 3 or crc16(body[:-2]) != int.from_bytes(body[-2:], "little"):
        return None
    kind, payload = body[0], body[1:-2]
    if kind not in LAYOUTS or LENGTHS[kind] != len(payload):
        return None
    sizes = [offset for _, offset, _ in LAYOUTS[kind][1][1:]] + [len(payload)]
    return kind, {f: _value(t, payload[o:end]) for (f, o, t), end in zip(LAYOUTS[kind][1], sizes, strict=True)}


def receive(wire: bytes, recover: bool) -> list[tuple[int, dict]]:
    """Every message of a byte stream: strict (the spec's table), or with the optional recovery."""
    device = sorted((LENGTHS[t] + 4 for t in LAYOUTS if t < 0x40), reverse=True)  # type + CRC + COBS byte
    out = []
    for chunk in wire.split(b"\0")[:-1]:
        if not chunk:
            continue  # an idle delimiter
        message = decode(chunk)
        if message is None and recover:
            tails = (decode(chunk[-e:]) for e in device if len(chunk) > e)
            message = next((m for m in tails if m is not None and m[0] < 0x40), None)
        if message is not None:
            out.append(message)
    return out


def _as_vector(kind: int, fields: dict) -> dict:
    """The spec's fields in the vectors' spelling (the firmware version as one list, the u64 in hex)."""
    if kind == _constants()["MSG_HELLO"]:
        version = [fields.pop(k) for k in ("firmware_major", "firmware_minor", "firmware_patch")]
        fields["firmware_version"] = version
    if kind == _constants()["MSG_PONG"]:
        fields["host_time"] = f"{fields['host_time']:016x}"
    return fields


@pytest.mark.parametrize("case", VECTORS["frames"], ids=lambda c: c["name"])
def test_every_frame_vector_decodes_to_its_fields(case):
    (kind, fields), *rest = receive(bytes.fromhex(case["wire"]), recover=False)
    assert not rest and kind == case["type"]
    assert _as_vector(kind, fields) == case["fields"]


@pytest.mark.parametrize("case", VECTORS["streams"], ids=lambda c: c["name"])
def test_every_stream_vector_gives_the_strict_and_the_recovering_result(case):
    frames = [(f["type"], f["fields"]) for f in VECTORS["frames"]]
    for recover, wanted in ((False, case["strict"]), (True, case["host"])):
        got = [(kind, _as_vector(kind, fields)) for kind, fields in receive(bytes.fromhex(case["wire"]), recover)]
        assert got == [frames[i] for i in wanted], (case["name"], recover)


def test_every_command_frame_is_a_good_frame_and_its_crc_checks():
    for case in VECTORS["commands"]:
        wire = bytes.fromhex(case["wire"])
        assert wire.endswith(b"\0") and b"\0" not in wire[:-1], case["name"]
        body = cobs_decode(wire[:-1])
        assert body is not None and crc16(body[:-2]) == int.from_bytes(body[-2:], "little"), case["name"]
        assert body[0] == case["type"] and body[1:-2].hex() == case["payload"], case["name"]


def test_the_recovery_lengths_the_spec_states_are_its_messages():
    stated = " ".join(SPEC.split())
    device = sorted(((LENGTHS[t] + 4, LAYOUTS[t][0]) for t in LAYOUTS if t < 0x40), reverse=True)  # longest first
    assert "COBS byte: " + ", ".join(f"{n} for {name}" for n, name in device) + ")" in stated


def test_the_crc_check_value_is_the_specs():
    assert crc16(b"123456789") == 0x29B1 and 'CRC("123456789") = 0x29B1' in SPEC
