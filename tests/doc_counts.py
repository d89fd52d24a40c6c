"""The counts the docs state without a unit (tests/test_doc_counts.py): the numbers of points, gauges, patches,
samples, clients, versions and the like, each bound to the code that decides it.

A count is a phrase of a doc and a function giving, in order, every number in it that has no unit (the
numbers with units are tests/doc_claims_*.py's). DEFINITIONS are phrases whose numbers the doc itself
defines (a format's conventions, another work's figure): the code follows them, nothing to check here.
COUNTED lists the docs whose every unitless number is a count or a definition; a doc joins it once bound.
"""

from __future__ import annotations

import inspect
import json
import re

import pytest
from doc_claim import ROOT, Count, Definition, adc_clock_hz, asserted_constant, module
from doc_counts_apps import apps_counts, socket_api_counts

COUNTED = ["host/APP_GUIDE.md", "DEVELOPERS.md", "models/DATASET.md", "benchmarks/README.md", "README.md"]
COUNTED += ["view/README.md", "host/README.md", "firmware/README.md", "calibration/JIG.md", "host/SOCKET_API.md"]
COUNTED += ["firmware/PROTOCOL.md"]


def _default(function, name: str):
    return inspect.signature(function).parameters[name].default


def _jig() -> dict:
    return json.loads((ROOT / "calibration" / "jig" / "jig.json").read_text())


def counts() -> list[Count]:
    """Every count of the COUNTED docs."""
    grid, pc, dataset = module("host.point_grid"), module("host.protocol_constants"), module("models.dataset")
    device = module("sim.devices.virtual_device")
    adaptation, soak = module("benchmarks.adaptation"), module("benchmarks.daemon_soak")
    firmware, health, collect = (
        module("benchmarks.firmware"),
        module("benchmarks.gauge_health"),
        module("benchmarks.collect_soak"),
    )
    view_port = int(_default_http().rsplit(":", 1)[1])
    jig = _jig()
    return (
        [
            Count(
                "host/APP_GUIDE.md",
                "The patch streams 80 shapes a second",
                lambda: (_default(device.VirtualPatch, "rate_hz"),),
                "the HX711s' 80/s (the twin's VirtualPatch rate)",
            ),
            Count("DEVELOPERS.md", "3.11 or later", lambda: (_python_floor(),), "pyproject.toml requires-python"),
            Count(
                "DEVELOPERS.md",
                "pytest's exit status 5 (no tests collected)",
                lambda: (int(pytest.ExitCode.NO_TESTS_COLLECTED),),
                "pytest.ExitCode",
            ),
            Count(
                "DEVELOPERS.md",
                "The 10-minute soak is in `make bench`",
                lambda: (firmware.SOAK_S / 60,),
                "benchmarks/firmware.py SOAK_S",
            ),
            Count(
                "models/DATASET.md",
                "# ShapeSense dataset format, version 1",
                lambda: (dataset.VERSION,),
                "models/dataset.py VERSION",
            ),
            Count("models/DATASET.md", "| `strain_counts` | (N, 6) int32", lambda: (pc.CHANNELS,), "CHANNELS"),
            Count(
                "models/DATASET.md",
                "| `points_mm` | (N, 20, 3) float32",
                lambda: (grid.POINTS, 3),
                "host/point_grid.py POINTS; x, y, z",
            ),
            Count(
                "models/DATASET.md", "(column by column, 4 per column)", lambda: (grid.ROWS,), "host/point_grid.py ROWS"
            ),
            Count(
                "models/DATASET.md",
                "relative to point 11 (so row 10 is all zero)",
                lambda: (grid.ORIGIN + 1, grid.ORIGIN),
                "host/point_grid.py ORIGIN",
            ),
            Count(
                "benchmarks/README.md",
                "the 10-minute soak with HX711",
                lambda: (firmware.SOAK_S / 60,),
                "benchmarks/firmware.py SOAK_S",
            ),
            Count(
                "benchmarks/README.md",
                "with 100 watching clients",
                lambda: (soak.CLIENTS,),
                "benchmarks/daemon_soak.py CLIENTS",
            ),
            Count(
                "benchmarks/README.md",
                "false flags in a 10-minute healthy run",
                lambda: (health.FAULT_FREE_S / 60,),
                "benchmarks/gauge_health.py FAULT_FREE_S",
            ),
            Count(
                "benchmarks/README.md",
                "b, c, d and 20 random patches, 50/170/510 samples",
                lambda: (adaptation.RANDOM_ARRAYS, *adaptation.SAMPLES),
                "benchmarks/adaptation.py",
            ),
            Count(
                "benchmarks/README.md",
                "the adaptation time targets on 510 samples",
                lambda: (adaptation.SAMPLES[-1],),
                "benchmarks/adaptation.py SAMPLES",
            ),
            Count(
                "benchmarks/README.md",
                "a 2000-sample collection",
                lambda: (collect.SAMPLES,),
                "benchmarks/collect_soak.py SAMPLES",
            ),
            Count(
                "README.md",
                "relative to point 11, with no camera",
                lambda: (grid.ORIGIN + 1,),
                "host/point_grid.py ORIGIN",
            ),
            Count(
                "README.md",
                "the camera commissioning collects 1500 distinct ones by default, the printed jig 36 presses",
                lambda: (_commission_samples(), len(jig["formers"]) * jig["presses"]),
                "commission --samples; calibration/jig/jig.json",
            ),
            Count("README.md", "(http://127.0.0.1:8765/;", lambda: (view_port,), "shapesense view --http's default"),
            Count("README.md", "its 20 points numbered", lambda: (grid.POINTS,), "host/point_grid.py POINTS"),
            Count(
                "README.md",
                "three times each, about 4 minutes",
                lambda: (len(jig["formers"]) * jig["presses"] * (jig["hold_s"] + jig["move_s"]) / 60,),
                "calibration/jig/jig.json: formers × presses × (hold + move)",
            ),
        ]
        + apps_counts()
        + _firmware_counts()
        + _jig_counts()
        + socket_api_counts()
        + _protocol_counts()
    )


def _firmware_counts() -> list[Count]:
    """The counts of firmware/README.md."""
    pc, bench = module("host.protocol_constants"), module("benchmarks.firmware")
    hx711 = (ROOT / "firmware/src/hx711_bank.cpp").read_text()
    data_bits = int(hx711.split("uint8_t bits[", 1)[1].split("]", 1)[0])  # then one more pulse selects A, 128

    return [
        Count("firmware/README.md", "the 25-pulse protocol", lambda: (data_bits + 1,), "hx711_bank.cpp: 24 bits + 1"),
        Count(
            "firmware/README.md", "each of them then gets exactly 25 pulses", lambda: (data_bits + 1,), "hx711_bank.cpp"
        ),
        Count("firmware/README.md", "`CHANNEL_TIMEOUT_PERIODS` (2)", lambda: (pc.CHANNEL_TIMEOUT_PERIODS,), "protocol"),
        Count("firmware/README.md", "3205 conversions per channel", lambda: (adc_clock_hz() / 13 / 6,), "ADC clock"),
        Count(
            "firmware/README.md",
            "Rate 1–1000 frames/s",
            lambda: (pc.ANALOG_RATE_MIN_HZ, pc.ANALOG_RATE_MAX_HZ),
            "protocol",
        ),
        Count("firmware/README.md", "(Optiboot) 115200, `nano-old`", lambda: (_make_var("uno"),), "firmware/Makefile"),
        Count(
            "firmware/README.md", "(a Nano with the old ATmegaBOOT) 57600", lambda: (_make_var("nano-old"),), "Makefile"
        ),
        Count(
            "firmware/README.md",
            "runs the 10-simulated-minute soak",
            lambda: (bench.SOAK_S / 60,),
            "benchmarks/firmware.py",
        ),
    ]


def _jig_counts() -> list[Count]:
    """The counts of calibration/JIG.md: the jig from its file, the checks and the benchmark from their code."""
    jig, session, bench = _jig(), module("calibration.jig.session"), module("benchmarks.jig_commissioning")
    pc, report = module("host.protocol_constants"), module("benchmarks.commissioning_report")
    test = "tests/calibration/test_jig_commissioning.py"
    ids = {f["name"]: f["id"] for f in jig["formers"]}
    formers, presses, turn = len(jig["formers"]), jig["presses"], jig["tolerance"]["rotation_deg"]
    turns = tuple(rotation for _, rotation in bench.TOLERANCES)
    j = "calibration/JIG.md"
    return [
        Count(j, "a 6 × 6 + offset map", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(j, "| 1 | flat (the tare) |", lambda: (ids["flat"],), "jig.json"),
        Count(j, "| 2, 3 | long trough / ridge", lambda: (ids["long trough R80"], ids["long ridge R80"]), "jig.json"),
        Count(
            j, "| 4, 5 | short trough / ridge", lambda: (ids["short trough R80"], ids["short ridge R80"]), "jig.json"
        ),
        Count(
            j, "| 6, 7 | diagonal trough", lambda: (ids["diagonal trough R90"], ids["diagonal ridge R90"]), "jig.json"
        ),
        Count(j, "| 8–11 | edge formers", lambda: (ids["edge +long R80"], ids["edge -short R80"]), "jig.json"),
        Count(j, "| 12 | long ridge, R 140 mm |", lambda: (ids["long ridge R140"],), "jig.json"),
        Count(j, "placement within 1 mm and about 2°", lambda: (turn,), "jig.json tolerance"),
        Count(j, "the HX711's ±8.4 M range", lambda: (2**23 / 1e6,), "24-bit two's complement"),
        Count(j, "array a, 3 presses per former", lambda: (presses,), "jig.json presses"),
        Count(j, "3 rounds (`--presses`)", lambda: (presses,), "jig.json presses"),
        Count(j, "place the patch on former 3 (long ridge R80)", lambda: (ids["long ridge R80"],), "jig.json"),
        Count(j, "below 0.75: **wrong former**", lambda: (session.PATTERN_COSINE,), "jig/session.py PATTERN_COSINE"),
        Count(j, "with 6 bent formers accepted", lambda: (session.MAP_CHECK_FORMERS,), "jig/session.py"),
        Count(j, "A full session: 12 formers × 3 presses", lambda: (formers, presses), "jig.json"),
        Count(j, "(rotation uniform in ±2°", lambda: (turn,), "jig.json tolerance"),
        Count(j, "b, c, d and 3 random arrays", lambda: (bench.QUICK_RANDOM,), "benchmarks/jig_commissioning.py"),
        Count(j, "at 1, 2 and 5 presses per former", lambda: bench.PRESSES, "benchmarks/jig_commissioning.py"),
        Count(j, "0.5 mm / 1°, 1 mm / 2° and 2 mm / 5° placement", lambda: turns, "benchmarks/jig_commissioning.py"),
        Count(
            j,
            "(510 labelled samples) and the paper's method (170), on 1000 held-out",
            lambda: (*bench.REFERENCE_SAMPLES, bench.HELD_OUT),
            "benchmarks/jig_commissioning.py",
        ),
        Count(j, "Targets: with 12 formers × 3 presses at 1 mm / 2°", lambda: (formers, presses, turn), "jig.json"),
        Count(j, "camera-commissioned model ≤ 1.2", lambda: (bench.MEDIAN_RATIO_MAX,), "jig_commissioning.py"),
        Count(j, "with 170 camera-labelled samples", lambda: (bench.REFERENCE_SAMPLES[1],), "jig_commissioning.py"),
        Count(j, "of guidance) under 5 minutes", lambda: (report.JIG_LIMIT_S / 60,), "commissioning_report.py"),
        Count(j, "within 2 mm / 5° costs little (the 1×/2×/5×", lambda: (turns[-1], *bench.PRESSES[1:]), "bench"),
        Count(j, "against the formers' 12 shapes", lambda: (formers,), "jig.json"),
        Count(j, "a random patch of severity 1.2", lambda: asserted_constant(test, "SEVERITY"), test),
        Count(j, "on 600 twin samples of every family", lambda: asserted_constant(test, "TRUTH_SAMPLES"), test),
    ]


def _protocol_counts() -> list[Count]:
    """PROTOCOL.md's derived figures (its tables are definitions the generator reads: test_doc_counts.py)."""
    pc, w = module("host.protocol_constants"), "firmware/PROTOCOL.md"
    crc, cobs = 2, 1  # CRC-16 bytes; COBS overhead per frame of up to 254 bytes
    framed = [
        1 + getattr(pc, f"MSG_{m}_PAYLOAD_BYTES") + crc + cobs for m in ("HELLO", "SAMPLE", "PONG", "ERROR", "ACK")
    ]
    test = "tests/firmware/test_firmware_in_the_loop.py"
    return [
        Count(w, "250000 bits/s is not one of", lambda: (pc.BAUD_RATE,), "BAUD_RATE"),
        Count(w, "(type + payload + CRC + 1 COBS byte: 34 for MSG_HELLO, 31", lambda: (cobs, *framed[:2]), "lengths"),
        Count(w, "16 for MSG_PONG, 6 for MSG_ERROR, 5 for MSG_ACK)", lambda: tuple(framed[2:]), "the payload lengths"),
        Count(w, "(1 in 65536 per try)", lambda: (1, 2 ** (8 * crc)), "CRC-16"),
        Count(w, "(stuck high: 2 periods", lambda: (pc.CHANNEL_TIMEOUT_PERIODS,), "CHANNEL_TIMEOUT_PERIODS"),
        Count(
            w,
            "1 type + 27 payload + 2 CRC = 30, + 1 COBS overhead + 1 delimiter",
            lambda: (1, pc.MSG_SAMPLE_PAYLOAD_BYTES, crc, 1 + pc.MSG_SAMPLE_PAYLOAD_BYTES + crc, cobs, 1),
            "MSG_SAMPLE",
        ),
        Count(
            w,
            "1 to 16-byte payload 1 to 16 characters",
            lambda: (1, 1, pc.PATCH_ID_BYTES),
            "PATCH_ID_BYTES",
        ),
        Count(w, "40 PINGs back to back", lambda: asserted_constant(test, "BACK_TO_BACK_PINGS"), test),
    ]


def _make_var(board: str) -> float:
    """The flash baud firmware/Makefile gives a board."""
    text = (ROOT / "firmware" / "Makefile").read_text()
    return float(re.search(rf"^FLASH_BAUD_{re.escape(board)}\s*:=\s*(\d+)", text, re.MULTILINE).group(1))


DEFINITIONS = [
    Definition("firmware/PROTOCOL.md", "UART, 8 data bits, no parity, 1 stop bit (8N1)", "the serial format"),
    Definition("firmware/PROTOCOL.md", "`payload`: 0 to `MAX_PAYLOAD_BYTES` bytes", "the payload's range"),
    Definition("firmware/PROTOCOL.md", 'Check value: CRC("123456789") = 0x29B1', "CRC-16/CCITT-FALSE's check value"),
    Definition("firmware/PROTOCOL.md", "Networking 7(2), 1999)", "the citation"),
    Definition(
        "firmware/PROTOCOL.md", "each block is a code byte c (1–255) and c − 1 data bytes; a block with c < 255", "COBS"
    ),
    Definition("firmware/PROTOCOL.md", "c = 255 stands for 254 data bytes and no zero. A code byte of 0", "COBS"),
    Definition("firmware/PROTOCOL.md", "a COBS error, or 1–2 decoded bytes", "the decoder's rules"),
    Definition("firmware/PROTOCOL.md", "(bits 6 and 7 are 0)", "the masks' unused bits"),
    Definition("firmware/PROTOCOL.md", "(0 before the first)", "the firmware's start value"),
    Definition("firmware/PROTOCOL.md", "the chip's 24-bit two's-complement output (channel A, gain 128)", "the HX711"),
    Definition(
        "firmware/PROTOCOL.md",
        "of the 10-bit ADC, minus mid-scale 512, in units of 1/64 LSB (so ±32768)",
        "the ATmega's ADC",
    ),
    Definition("firmware/PROTOCOL.md", "a raw conversion of 0 or 1023", "the ATmega's ADC"),
    Definition("firmware/PROTOCOL.md", "follows steps 1, 2 and 5", "the checklist's numbering"),
    Definition("firmware/PROTOCOL.md", "and steps 1 to 4 on a copy", "the checklist's numbering"),
    Definition(
        "firmware/PROTOCOL.md", "refused as unknown after step 2, answered after step 4", "the checklist's numbering"
    ),
    Definition("host/SOCKET_API.md", "(JSON Schema 2020-12, for apps", "the standard's name"),
    Definition("host/SOCKET_API.md", "reads near [0, 0, 0]", "the origin"),
    Definition("host/SOCKET_API.md", "Flat, every z is 0", "the frame's definition"),
    Definition("host/SOCKET_API.md", "(HX711: signed 24-bit)", "the HX711's output"),
    Definition("host/SOCKET_API.md", "most apps draw at 10–60 frames a second", "what apps do"),
    Definition("host/SOCKET_API.md", "so at 80 frames/s a rate of 60 gets 3 of every 4 frames", "a worked example"),
    Definition("host/SOCKET_API.md", "beyond API 1.0: `id`", "the version history"),
    Definition("host/SOCKET_API.md", "1.1 added request ids", "the version history"),
    Definition("host/SOCKET_API.md", "; 1.2 added the per-client", "the version history"),
    Definition("host/SOCKET_API.md", "; 1.3 added gauge health", "the version history"),
    Definition("host/SOCKET_API.md", "; 1.4 added degraded inference", "the version history"),
    Definition("host/SOCKET_API.md", "; 1.5 added PATCH_ID", "the version history"),
    Definition("host/SOCKET_API.md", "; 1.6 added SHAPE", "the version history"),
    Definition(
        "host/SOCKET_API.md",
        "; 1.7 added POLL (`poll`), fresh shapes for slow readers instead of a 16-shape",
        "history",
    ),
    Definition("host/SOCKET_API.md", "; 1.8 added a fresh POLL", "the version history"),
    Definition("host/SOCKET_API.md", "; 1.9 added several patches", "the version history"),
    Definition("host/SOCKET_API.md", "the frame's 16-bit sequence number", "the wire format (PROTOCOL.md)"),
    Definition("host/SOCKET_API.md", "it starts again from 0", "the firmware's sequence"),
    Definition("host/SOCKET_API.md", "µs (32-bit, wraps)", "the wire format (PROTOCOL.md)"),
    Definition(
        "host/SOCKET_API.md", "unwrapping the 32-bit counter; b is within a fraction of a percent of 1", "the clock fit"
    ),
    Definition("host/SOCKET_API.md", "on `connected`: 1 for the first connection", "the counter's start"),
    Definition("host/SOCKET_API.md", "under its name of API 1.6 and before", "the version history"),
    Definition("host/SOCKET_API.md", "as a signed 32-bit difference", "the wire format (PROTOCOL.md)"),
    Definition(
        "firmware/README.md", "Six HX711 boards (channel A, gain 128)", "the HX711's datasheet: channel A's gains"
    ),
    Definition("firmware/README.md", "GND = 10 samples/s, VCC = 80 samples/s (default)", "the HX711's RATE pin"),
    Definition("firmware/README.md", "mid-scale at AVcc/2 | | HX711 VCC / GND | 5 V / GND", "the board's supply"),
    Definition("firmware/README.md", "25 pulses (channel A, gain 128)", "the HX711's datasheet"),
    Definition("firmware/README.md", "(`skipped`: must be 0)", "a requirement: none"),
    Definition("firmware/README.md", "The rate (10 or 80/s, set by", "the HX711's RATE pin"),
    Definition("firmware/README.md", "MCUSR reads 0 (Optiboot clears it): Optiboot 4.6", "Optiboot's behaviour"),
    Definition("firmware/README.md", "the Uno's Optiboot 4.4", "Debian's Optiboot version"),
    Definition("firmware/README.md", "reset pin behind Optiboot 4.4", "Debian's Optiboot version"),
    Definition("firmware/README.md", "(opening the port, DTR) Optiboot 4.4", "Debian's Optiboot version"),
    Definition("firmware/README.md", "(the core's default is 64;", "the Arduino core's buffer"),
    Definition("models/DATASET.md", "bending level 1..5, 0 flat, -1 unknown", "the format's level codes"),
    Definition("README.md", "about 500 stereo-camera-labelled ones in the paper", "the paper's figure"),
]


def _default_http() -> str:
    import argparse

    parser = argparse.ArgumentParser()
    module("view.view_cli").configure(parser)
    return parser.parse_args([]).http


def _commission_samples() -> int:
    import argparse

    parser = argparse.ArgumentParser()
    module("calibration.commission_cli").configure(parser)
    return next(a.default for a in parser._actions if a.dest == "samples")


def _python_floor() -> float:
    text = (ROOT / "pyproject.toml").read_text()
    return float(text.split('requires-python = ">=', 1)[1].split('"', 1)[0])
