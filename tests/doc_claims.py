"""What the docs state in numbers, and where in the code each number comes from (tests/test_doc_numbers.py).

A claim is a phrase of a doc (whitespace as in one line) and a function giving the numbers in it, in order,
from the product's constants or a formula over them. COVERED lists the docs whose every number with a unit
must be a claim here; a doc joins it once its figures are bound (or moved to a generated results file).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COVERED = [
    "host/SOCKET_API.md",
    "firmware/PROTOCOL.md",
    "host/README.md",
    "models/DATASET.md",
    "benchmarks/README.md",
    "view/README.md",
    "DEVELOPERS.md",
    "README.md",
]


@dataclass(frozen=True)
class Claim:
    doc: str
    phrase: str
    values: Callable[[], tuple[float, ...]]
    source: str


def firmware_constant(name: str) -> float:
    """A constant of the firmware's sources (`NAME = value;`) or its Makefile (`-DNAME=value`, `NAME := value`)."""
    texts = [p.read_text() for p in sorted((ROOT / "firmware" / "src").rglob("*")) if p.suffix in (".h", ".cpp")]
    texts.append((ROOT / "firmware" / "Makefile").read_text())
    for pattern in (rf"\b{name}\s*=\s*(\d+)\s*;", rf"-D{name}=(\d+)", rf"^{name}\s*:=\s*(\d+)"):
        for text in texts:
            found = re.search(pattern, text, re.MULTILINE)
            if found:
                return float(found.group(1))
    raise LookupError(f"no firmware constant {name}")


def _pc():
    from shapesense.host import protocol_constants

    return protocol_constants


def _wire_bytes(payload: int) -> int:
    """A frame's bytes on the wire: type, payload, CRC-16, one COBS overhead byte (under 254), delimiter."""
    return 1 + payload + 2 + 1 + 1


def _bit_time_s() -> float:
    return 10 / _pc().BAUD_RATE  # 8N1: ten bits a byte


EEPROM_WRITE_S = 26_368 / 8e6  # ATmega328P datasheet, Table "EEPROM programming time": 26 368 cycles of the 8 MHz RC


def _settings_bytes() -> int:
    """EEPROM bytes a stored setting writes: firmware/src/settings.h's Settings (patch id, backend u8, analog
    rate u16, oversampling u8; AVR packs it) and the magic byte after it."""
    return int(_pc().PATCH_ID_BYTES) + 1 + 2 + 1 + 1


def _socket():
    from shapesense.host import clock_sync, frozen_channels, point_grid, socket_session
    from shapesense.sim.physics import plate

    return clock_sync, frozen_channels, point_grid, socket_session, plate


SOCKET_API = "host/SOCKET_API.md"
PROTOCOL = "firmware/PROTOCOL.md"

CLAIMS = [
    Claim(
        SOCKET_API,
        "within the last 0.5 s (`MAX_UNREAD_S`",
        lambda: (_socket()[3].MAX_UNREAD_S,),
        "host/socket_session.py",
    ),
    Claim(
        SOCKET_API,
        "as long as it reads at least every 0.5 s (`MAX_UNREAD_S`)",
        lambda: (_socket()[3].MAX_UNREAD_S,),
        "host/socket_session.py",
    ),
    Claim(
        SOCKET_API,
        "column by column along the 65 mm side, 4 points per column (point k, 1-based, is column (k − 1) // 4,"
        " row (k − 1) % 4), 12 mm apart. x runs along the 65 mm side (the direction the column index grows),"
        " y along the 53 mm side",
        lambda: (
            _socket()[4].PLATE_LENGTH_MM,
            _socket()[2].SPACING_MM,
            _socket()[4].PLATE_LENGTH_MM,
            _socket()[4].PLATE_WIDTH_MM,
        ),
        "sim/physics/plate.py's plate, host/point_grid.py's spacing",
    ),
    Claim(SOCKET_API, "The daemon pings the patch every 0.2 s", lambda: (_socket()[0].PING_PERIOD_S,), "clock_sync.py"),
    Claim(
        SOCKET_API,
        "| `points` | 20 × [x, y, z]",
        lambda: (_socket()[2].COLUMNS * _socket()[2].ROWS,),
        "host/point_grid.py",
    ),
    Claim(
        SOCKET_API,
        "channels whose reading has not changed for 0.5 s",
        lambda: (_socket()[1].HOLD_S,),
        "host/frozen_channels.py",
    ),
    Claim(SOCKET_API, "valid within ±35.8 min of the reference", lambda: (2**31 / 60e6,), "a signed 32-bit µs count"),
    Claim(
        PROTOCOL,
        "UART speed, bits/s (exact at 16 MHz",
        lambda: (firmware_constant("F_CPU") / 1e6,),
        "firmware/Makefile F_CPU",
    ),
    Claim(
        PROTOCOL,
        "COBS overhead 1 byte + delimiter",
        lambda: (_pc().MAX_ENCODED_BYTES - 1 - (_pc().MAX_FRAME_BYTES),),
        "MAX_ENCODED_BYTES = MAX_FRAME_BYTES + overhead + delimiter",
    ),
    Claim(
        PROTOCOL,
        "more than `MAX_ENCODED_BYTES` − 1 bytes",
        lambda: (1,),
        "the delimiter is the one byte past a frame's encoded bytes",
    ),
    *(
        Claim(
            PROTOCOL,
            f"### {name} (0x{getattr(_pc(), name):02X}), {length}-byte payload",
            lambda n=name: (getattr(_pc(), f"{n}_PAYLOAD_BYTES"),),
            "generated payload lengths",
        )
        for name, length in (
            ("MSG_HELLO", 30),
            ("MSG_SAMPLE", 27),
            ("MSG_ACK", 1),
            ("MSG_ERROR", 2),
            ("MSG_PONG", 12),
            ("CMD_SET_ANALOG_RATE", 3),
            ("CMD_PING", 8),
            ("CMD_SET_BACKEND", 1),
        )
    ),
    Claim(
        PROTOCOL,
        "### CMD_SET_PATCH_ID (0x41), 1 to 16-byte payload",
        lambda: (_pc().PATCH_ID_BYTES,),
        "PATCH_ID_BYTES",
    ),
    Claim(PROTOCOL, "in 0.01 Hz", lambda: (0.01,), "the field's unit: centihertz"),
    Claim(PROTOCOL, "wraps after 71.6 min", lambda: (2**32 / 60e6,), "an unsigned 32-bit µs count"),
    Claim(
        PROTOCOL,
        "| 6 | readings | 6 × i24",
        lambda: (_pc().CHANNELS,),
        "CHANNELS",
    ),
    Claim(
        PROTOCOL,
        "(stuck high: 2 periods, 25 ms at 80/s",
        lambda: (_pc().CHANNEL_TIMEOUT_PERIODS * 1000 / 80,),
        "CHANNEL_TIMEOUT_PERIODS sample periods",
    ),
    Claim(
        PROTOCOL,
        "a sample frame is 32 bytes",
        lambda: (_wire_bytes(_pc().MSG_SAMPLE_PAYLOAD_BYTES),),
        "type, payload, CRC, COBS overhead, delimiter",
    ),
    Claim(
        PROTOCOL,
        "sends CMD_HELLO at once and every 0.25 s until a MSG_HELLO comes (the board's own at boot, or the"
        " answer), for up to 3 s",
        lambda: (_serial().HELLO_RETRY_S, _serial().HELLO_TIMEOUT_S),
        "host/serial_link.py",
    ),
    Claim(
        PROTOCOL,
        "MSG_PONG or MSG_ERROR) within 10 ms, in the order sent, also when commands arrive back to back: replies"
        " wait in a 128-byte queue and commands wait in the 256-byte receive buffer",
        lambda: (
            _pc().REPLY_WITHIN_US / 1000,
            firmware_constant("REPLY_QUEUE_BYTES"),
            firmware_constant("SERIAL_RX_BUFFER_SIZE"),
        ),
        "REPLY_WITHIN_US; firmware/src/app.cpp; firmware/Makefile",
    ),
    Claim(
        PROTOCOL,
        "about 0.7 ms per queued MSG_PONG at 250000 baud",
        lambda: (_wire_bytes(_pc().MSG_PONG_PAYLOAD_BYTES) * _bit_time_s() * 1000, _pc().BAUD_RATE),
        "a PONG's bytes on the wire at BAUD_RATE",
    ),
    Claim(
        PROTOCOL,
        "one byte per 3.3 ms (the ATmega328P datasheet's EEPROM programming time; about 69 ms for the 21 bytes)",
        lambda: (EEPROM_WRITE_S * 1000, EEPROM_WRITE_S * 1000 * _settings_bytes(), _settings_bytes()),
        "the datasheet's write time, firmware/src/settings.h",
    ),
    Claim(
        PROTOCOL,
        "each computed within 10 ms of its last byte",
        lambda: (_pc().REPLY_WITHIN_US / 1000,),
        "REPLY_WITHIN_US (tests/firmware/test_firmware_in_the_loop.py asserts it)",
    ),
    Claim(PROTOCOL, "not for its 3.3 ms per byte", lambda: (EEPROM_WRITE_S * 1000,), "the datasheet's write time"),
]


def js_constant(name: str, file: str = "view/static/view.js") -> float:
    """A constant of the live view's JavaScript (`const NAME = value` or `NAME = value` in a const list)."""
    found = re.search(rf"\b{name}\s*=\s*(-?\d+(?:\.\d+)?)", (ROOT / file).read_text())
    if not found:
        raise LookupError(f"no constant {name} in {file}")
    return float(found.group(1))


def _module(name: str):
    import importlib

    return importlib.import_module(f"shapesense.{name}")


def _host_readme() -> list[Claim]:
    doc = "host/README.md"
    health, bench = _module("host.gauge_health"), _module("benchmarks.gauge_health")
    daemon, soak, fresh = (
        _module("benchmarks.daemon"),
        _module("benchmarks.daemon_soak"),
        _module("benchmarks.freshness"),
    )
    return [
        Claim(
            doc,
            "three 10 s runs per case (1 and 50 clients at 80 Hz)",
            lambda: (daemon.RUN_S, daemon.RATE_HZ),
            "benchmarks/daemon.py",
        ),
        Claim(doc, "(the 250000-baud line carries", lambda: (_pc().BAUD_RATE,), "BAUD_RATE"),
        Claim(
            doc,
            "| 600 s at 80 Hz, 100 watching clients, line faults (flipped bits, garbage bursts), the patch unplugged"
            " for a second every minute, a client flooding 20 000 requests every 30 s",
            lambda: (soak.SOAK_S, soak.RATE_HZ, soak.FLOOD_EVERY_S),
            "benchmarks/daemon_soak.py",
        ),
        Claim(doc, "a real daemon at 80 Hz on the Unix socket", lambda: (fresh.RATE_HZ,), "benchmarks/freshness.py"),
        Claim(
            doc,
            "(each HX711 on its own clock, 80/s ± 2 %)",
            lambda: (100 * bench.CLOCK_SPREAD,),
            "benchmarks/gauge_health.py CLOCK_SPREAD",
        ),
        Claim(
            doc,
            "started at 8 s of motion on array c, seconds to the first frame that names it per channel; false flags"
            " in 600 s of fault-free motion",
            lambda: (bench.FAULT_AT_S, bench.FAULT_FREE_S),
            "benchmarks/gauge_health.py",
        ),
        Claim(doc, "no frame lost at 80 Hz to any client", lambda: (fresh.RATE_HZ,), "the streams' rate"),
        Claim(
            doc,
            "at most 45 ms old at p99 (POLL: 15 ms,",
            lambda: (fresh.TARGET_P99_MS["newest waiting"], fresh.TARGET_P99_MS["POLL"]),
            "benchmarks/freshness.py TARGET_P99_MS",
        ),
        Claim(
            doc,
            "a gauge failure named within 1 s, and no false flag in a healthy run. A lost bond is named later, by"
            " its 3 s rule",
            lambda: (bench.TARGET_NAMED_S, health.LOST_WINDOW_S),
            "benchmarks/gauge_health.py TARGET_NAMED_S, host/gauge_health.py LOST_WINDOW_S",
        ),
        Claim(
            doc,
            "(more than 4× the channel's largest step of the last 5 s and 200 000 counts: a bend reaches the limit"
            " in steps, a short jumps there), `saturated` after 0.1 s, and any other spell at the limit after 3 s",
            lambda: (
                health.JUMP_STEPS,
                health.LONG_WINDOW_S,
                health.JUMP_FLOOR_COUNTS,
                health.SATURATED_JUMP_S,
                health.SATURATED_HOLD_S,
            ),
            "host/gauge_health.py",
        ),
        Claim(
            doc,
            "the commissioned noise plus 5 % of the median frame-to-frame step",
            lambda: (100 * health.NOISY_STEP_FRACTION,),
            "host/gauge_health.py NOISY_STEP_FRACTION",
        ),
        Claim(
            doc,
            "a gauge that moved 200 σ within the last 30 s stays within noise for 3 s",
            lambda: (health.LOST_MEMORY_S, health.LOST_WINDOW_S),
            "host/gauge_health.py",
        ),
    ]


def _view_readme() -> list[Claim]:
    doc = "view/README.md"
    server, bench = _module("view.server"), _module("benchmarks.view")
    return [
        Claim(
            doc,
            "(−3 mm blue … +3 mm red",
            lambda: (-js_constant("Z_RANGE_MM"), js_constant("Z_RANGE_MM")),
            "view.js Z_RANGE_MM",
        ),
        Claim(
            doc,
            "a 10 mm floor grid",
            lambda: (js_constant("GRID_SIZE_MM") / js_constant("GRID_DIVISIONS"),),
            "view.js's floor grid",
        ),
        Claim(doc, "the server reconnects every 0.5 s", lambda: (server.RECONNECT_S,), "view/server.py RECONNECT_S"),
        Claim(
            doc,
            "(every 0.25–2 s)",
            lambda: (js_constant("RETRY_FIRST_MS") / 1000, js_constant("RETRY_MAX_MS") / 1000),
            "view.js's reconnect back-off",
        ),
        Claim(doc, "10 s windows)", lambda: (bench.WINDOW_S,), "benchmarks/view.py WINDOW_S"),
        Claim(
            doc,
            "the view server under 5 % of a core",
            lambda: (bench.TARGET_VIEW_CPU_PERCENT,),
            "benchmarks/view.py",
        ),
        Claim(
            doc, "(held flat for 9 s, then moving)", lambda: (_view_test_rest_s(),), "tests/view/test_view.py REST_S"
        ),
    ]


def _view_test_rest_s() -> float:
    found = re.search(r"^REST_S = (\d+(?:\.\d+)?)", (ROOT / "tests/view/test_view.py").read_text(), re.MULTILINE)
    return float(found.group(1))


def _others() -> list[Claim]:
    plate = _module("sim.physics.plate")
    soak = _module("benchmarks.daemon_soak")
    return [
        Claim(
            "models/DATASET.md",
            "x along the patch's 65 mm side, y along its 53 mm side",
            lambda: (plate.PLATE_LENGTH_MM, plate.PLATE_WIDTH_MM),
            "sim/physics/plate.py",
        ),
        Claim(
            "benchmarks/README.md",
            "| 600 s at 80 Hz with 100 watching clients",
            lambda: (soak.SOAK_S, soak.RATE_HZ),
            "benchmarks/daemon_soak.py",
        ),
    ]


def _serial():
    from shapesense.host import serial_link

    return serial_link


CLAIMS += _host_readme() + _view_readme() + _others()
