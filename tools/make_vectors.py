#!/usr/bin/env python3
"""Writes firmware/protocol_vectors.json, the test vectors that the C++ and the Python tests both read.

The frames are built with the Python codec; the C++ tests then check that the firmware's codec
produces the same bytes, and both check the standard CRC check value, so the two implementations
verify each other. Regenerate only when PROTOCOL.md changes.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc

OUT = Path(__file__).resolve().parents[1] / "firmware" / "protocol_vectors.json"


def frame_entry(name: str, message, fields: dict) -> dict:
    msg_type, payload = p.encode_payload(message)
    return {
        "name": name,
        "type": msg_type,
        "payload": payload.hex(),
        "wire": p.encode_frame(message).hex(),
        "fields": fields,
    }


def main() -> None:
    samples = [
        ("sample zeros", p.Sample(0, 0, (0,) * 6, 0x3F, 0, 0)),
        ("sample extremes", p.Sample(65535, 4294967295, (8388607, -8388608, -1, 1, 0, 256), 0x3F, 0, 0x03)),
        ("sample timeout", p.Sample(1234, 5_000_000, (100, -200, 300, -400, 500, 0), 0x1F, 0x20, 0)),
        (
            "sample zero bytes",
            p.Sample(256, 65536, (65536, -65536, 0x010000, 0x000100, 0x7F0000, -256), 0x15, 0x2A, 0),
        ),
    ]
    frames = [
        frame_entry(
            name,
            s,
            {
                "sequence": s.sequence,
                "mcu_time_us": s.mcu_time_us,
                "readings": list(s.readings),
                "fresh_mask": s.fresh_mask,
                "timeout_mask": s.timeout_mask,
                "saturated_mask": s.saturated_mask,
            },
        )
        for name, s in samples
    ]
    hello = p.Hello(pc.PROTOCOL_VERSION, (1, 2, 3), 0xDEADBEEF, pc.BACKEND_HX711, 6, 80.12, True, 1, "SS-0042")
    frames.append(
        frame_entry(
            "hello",
            hello,
            {
                "protocol_version": 1,
                "firmware_version": [1, 2, 3],
                "build_id": 0xDEADBEEF,
                "backend": 0,
                "channels": 6,
                "sample_rate_centihz": 8012,
                "streaming": 1,
                "reset_cause": 1,
                "patch_id": "SS-0042",
            },
        )
    )
    frames.append(frame_entry("ack start", p.Ack(pc.CMD_START), {"command": pc.CMD_START}))
    frames.append(
        frame_entry(
            "error unknown",
            p.ErrorReply(pc.ERR_UNKNOWN_COMMAND, 0x7E),
            {"code": pc.ERR_UNKNOWN_COMMAND, "command": 0x7E},
        )
    )
    frames.append(
        frame_entry(
            "pong",
            p.Pong(0x0102030405060708, 123456789),
            {"host_time": "0102030405060708", "mcu_time_us": 123456789},
        )
    )

    commands = []
    for name, msg_type, payload, error in [
        ("hello", pc.CMD_HELLO, b"", 0),
        ("start", pc.CMD_START, b"", 0),
        ("stop", pc.CMD_STOP, b"", 0),
        ("set patch id", pc.CMD_SET_PATCH_ID, b"SS-0042", 0),
        ("set patch id 16", pc.CMD_SET_PATCH_ID, b"ABCDEFGHIJKLMNOP", 0),
        ("set patch id too long", pc.CMD_SET_PATCH_ID, b"ABCDEFGHIJKLMNOPQ", pc.ERR_BAD_LENGTH),
        ("set patch id space", pc.CMD_SET_PATCH_ID, b"SS 42", pc.ERR_BAD_VALUE),
        ("set patch id path", pc.CMD_SET_PATCH_ID, b"/../../esc", pc.ERR_BAD_VALUE),
        ("set patch id dots", pc.CMD_SET_PATCH_ID, b"..", pc.ERR_BAD_VALUE),
        ("set patch id dotted", pc.CMD_SET_PATCH_ID, b"a.b_c-D.9", 0),
        ("set analog rate", pc.CMD_SET_ANALOG_RATE, struct.pack("<HB", 500, 4), 0),
        ("set analog rate zero", pc.CMD_SET_ANALOG_RATE, struct.pack("<HB", 0, 4), pc.ERR_BAD_VALUE),
        ("set analog rate too fast", pc.CMD_SET_ANALOG_RATE, struct.pack("<HB", 1001, 0), pc.ERR_BAD_VALUE),
        ("set analog oversampling", pc.CMD_SET_ANALOG_RATE, struct.pack("<HB", 100, 65), pc.ERR_BAD_VALUE),
        ("ping", pc.CMD_PING, struct.pack("<Q", 0x1122334455667788), 0),
        ("ping short", pc.CMD_PING, b"\x01\x02", pc.ERR_BAD_LENGTH),
        ("set backend analog", pc.CMD_SET_BACKEND, b"\x01", 0),
        ("set backend bad", pc.CMD_SET_BACKEND, b"\x07", pc.ERR_BAD_VALUE),
        ("start with payload", pc.CMD_START, b"\x01", pc.ERR_BAD_LENGTH),
        ("unknown", 0x7E, b"", pc.ERR_UNKNOWN_COMMAND),
        ("device type sent to device", pc.MSG_SAMPLE, b"", pc.ERR_UNKNOWN_COMMAND),
    ]:
        commands.append(
            {
                "name": name,
                "type": msg_type,
                "payload": payload.hex(),
                "wire": p.raw_frame(msg_type, payload).hex(),
                "error": error,
            }
        )

    good = [bytes.fromhex(f["wire"]) for f in frames]
    body = bytes([pc.MSG_SAMPLE]) + p.encode_payload(samples[2][1])[1]
    bad_crc = p.cobs_encode(body + struct.pack("<H", p.crc16_ccitt_false(body) ^ 0x0001)) + b"\0"
    streams = [
        {
            "name": "two frames",
            "wire": (good[0] + good[1]).hex(),
            "strict": [0, 1],
            "host": [0, 1],
            "errors": {},
        },
        {
            "name": "bad crc then good",
            "wire": (bytes(bad_crc) + good[2]).hex(),
            "strict": [2],
            "host": [2],
            "errors": {"crc_errors": 1},
        },
        {
            "name": "truncated then good",
            "wire": (good[0][:12] + good[1]).hex(),
            "strict": [],
            "host": [1],
            "errors": {"framing_or_crc": 1},
        },
        {
            "name": "garbage between frames",
            "wire": (good[0] + b"\x13\x37\xff\x00" + good[3]).hex(),
            "strict": [0, 3],
            "host": [0, 3],
            "errors": {"framing_or_crc": 1},
        },
        {
            "name": "garbage glued to a frame",
            "wire": (b"\x55\xaa\x01\x02" + good[4]).hex(),
            "strict": [],
            "host": [4],
            "errors": {"framing_or_crc": 1},
        },
        {"name": "zero bytes only", "wire": "000000", "strict": [], "host": [], "errors": {}},
        {
            "name": "overlong run",
            "wire": (b"\x11" * 200 + b"\x00" + good[5]).hex(),
            "strict": [5],
            "host": [5],
            "errors": {"overflow": 1},
        },
    ]

    doc = {
        "comment": "Shared by firmware/test (C++) and tests/ (Python). Generated by tools/make_vectors.py.",
        "protocol_version": pc.PROTOCOL_VERSION,
        "crc": [
            {"data": b"123456789".hex(), "crc": 0x29B1},
            {"data": "", "crc": 0xFFFF},
            {"data": "00", "crc": 0xE1F0},
        ],
        "cobs": [
            {"decoded": d.hex(), "encoded": p.cobs_encode(d).hex()}
            for d in [
                b"",
                b"\x00",
                b"\x00\x00",
                b"\x11\x22\x00\x33",
                b"\x11\x00\x00\x00",
                bytes(range(1, 60)),
            ]
        ],
        "frames": frames,
        "commands": commands,
        "streams": streams,
    }
    OUT.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
