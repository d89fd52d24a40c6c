"""The wire's docs in numbers: firmware/PROTOCOL.md and firmware/README.md (tests/doc_claim.py)."""

from __future__ import annotations

from doc_claim import Claim, adc_clock_hz, asserted_constant, c_define, firmware_constant, module, pc, watchdog_s

PROTOCOL = "firmware/PROTOCOL.md"
EEPROM_WRITE_S = 26_368 / 8e6  # ATmega328P datasheet, Table "EEPROM programming time": 26 368 cycles of the 8 MHz RC


def _wire_bytes(payload: int) -> int:
    """A frame's bytes on the wire: type, payload, CRC-16, one COBS overhead byte (under 254), delimiter."""
    return 1 + payload + 2 + 1 + 1


def _bit_time_s() -> float:
    """One byte's time on the line, s: 8N1 is ten bits a byte."""
    return 10 / pc().BAUD_RATE


def _settings_bytes() -> int:
    """EEPROM bytes a stored setting writes: firmware/src/settings.h's Settings (patch id, backend u8, analog
    rate u16, oversampling u8; AVR packs it) and the magic byte after it."""
    return int(pc().PATCH_ID_BYTES) + 1 + 2 + 1 + 1


def claims() -> list[Claim]:
    """Every claim of the two docs."""
    serial = module("host.serial_link")
    return [
        Claim(
            PROTOCOL,
            "UART speed, bits/s (exact at 16 MHz",
            lambda: (firmware_constant("F_CPU") / 1e6,),
            "firmware/Makefile F_CPU",
        ),
        Claim(
            PROTOCOL,
            "COBS overhead 1 byte + delimiter",
            lambda: (pc().MAX_ENCODED_BYTES - 1 - (pc().MAX_FRAME_BYTES),),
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
                f"### {name} (0x{getattr(pc(), name):02X}), {length}-byte payload",
                lambda n=name: (getattr(pc(), f"{n}_PAYLOAD_BYTES"),),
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
            lambda: (pc().PATCH_ID_BYTES,),
            "PATCH_ID_BYTES",
        ),
        Claim(PROTOCOL, "in 0.01 Hz", lambda: (0.01,), "the field's unit: centihertz"),
        Claim(PROTOCOL, "wraps after 71.6 min", lambda: (2**32 / 60e6,), "an unsigned 32-bit µs count"),
        Claim(
            PROTOCOL,
            "| 6 | readings | 6 × i24",
            lambda: (pc().CHANNELS,),
            "CHANNELS",
        ),
        Claim(
            PROTOCOL,
            "(stuck high: 2 periods, 25 ms at 80/s, and 200 ms in the first second after boot",
            lambda: (
                pc().CHANNEL_TIMEOUT_PERIODS * 1000 / 80,
                pc().CHANNEL_TIMEOUT_PERIODS * firmware_constant("DEFAULT_HX711_PERIOD_US") / 1000,
            ),
            "CHANNEL_TIMEOUT_PERIODS sample periods",
        ),
        Claim(
            PROTOCOL,
            "a sample frame is 32 bytes",
            lambda: (_wire_bytes(pc().MSG_SAMPLE_PAYLOAD_BYTES),),
            "type, payload, CRC, COBS overhead, delimiter",
        ),
        Claim(
            PROTOCOL,
            "sends CMD_HELLO at once and every 0.25 s until a MSG_HELLO comes (the board's own at boot, or the"
            " answer), for up to 3 s",
            lambda: (serial.HELLO_RETRY_S, serial.HELLO_TIMEOUT_S),
            "host/serial_link.py",
        ),
        Claim(
            PROTOCOL,
            "MSG_PONG or MSG_ERROR) within 10 ms, in the order sent, also when commands arrive back to back: replies"
            " wait in a 128-byte queue and commands wait in the 256-byte receive buffer",
            lambda: (
                pc().REPLY_WITHIN_US / 1000,
                firmware_constant("REPLY_QUEUE_BYTES"),
                firmware_constant("SERIAL_RX_BUFFER_SIZE"),
            ),
            "REPLY_WITHIN_US; firmware/src/app.cpp; firmware/Makefile",
        ),
        Claim(
            PROTOCOL,
            "about 0.7 ms per queued MSG_PONG at 250000 baud",
            lambda: (_wire_bytes(pc().MSG_PONG_PAYLOAD_BYTES) * _bit_time_s() * 1000, pc().BAUD_RATE),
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
            lambda: (pc().REPLY_WITHIN_US / 1000,),
            "REPLY_WITHIN_US (tests/firmware/test_firmware_in_the_loop.py asserts it)",
        ),
        Claim(PROTOCOL, "not for its 3.3 ms per byte", lambda: (EEPROM_WRITE_S * 1000,), "the datasheet's write time"),
    ] + _firmware_readme()


def _firmware_readme() -> list[Claim]:
    doc = "firmware/README.md"
    soak = module("benchmarks.firmware")
    period_ms = {80: 1000 / 80, 10: 1000 / 10}
    return [
        Claim(doc, "(ATmega328P: Arduino Uno / Nano, 16 MHz)", lambda: (firmware_constant("F_CPU") / 1e6,), "F_CPU"),
        Claim(doc, "streams framed readings at 250000 baud", lambda: (pc().BAUD_RATE,), "BAUD_RATE"),
        Claim(doc, "USB serial, 250000 baud 8N1", lambda: (pc().BAUD_RATE,), "BAUD_RATE"),
        Claim(
            doc,
            "(±5 % between chips is normal)",
            lambda: (100 * max(abs(v) for v in soak.SOAK_CLOCK_SPREAD),),
            "benchmarks/firmware.py's soak spreads its chips as far",
        ),
        Claim(
            doc,
            "far under the 60 µs that powers the chip down)",
            lambda: (c_define("sim/firmware/hx711_model.c", "POWERDOWN_US"),),
            "the HX711 model (datasheet: PD_SCK high over 60 µs)",
        ),
        Claim(
            doc,
            "(25 ms at 80/s; at 10/s, 200 ms: a conversion takes 100 ms;",
            lambda: (
                pc().CHANNEL_TIMEOUT_PERIODS * period_ms[80],
                pc().CHANNEL_TIMEOUT_PERIODS * period_ms[10],
                period_ms[10],
            ),
            "CHANNEL_TIMEOUT_PERIODS periods at the HX711's 80 and 10 samples/s",
        ),
        Claim(doc, "(250 kHz ADC clock", lambda: (adc_clock_hz() / 1000,), "analog_bank.cpp's prescaler"),
        Claim(
            doc,
            "replies have priority and wait in a 128-byte queue, so back-to-back commands are all answered (the UART"
            " receive buffer is 256 bytes",
            lambda: (firmware_constant("REPLY_QUEUE_BYTES"), firmware_constant("SERIAL_RX_BUFFER_SIZE")),
            "app.cpp, the Makefile",
        ),
        Claim(doc, "Watchdog 250 ms", lambda: (watchdog_s() * 1000,), "app.cpp's wdt_enable"),
        Claim(
            doc,
            "so the sketch starts 1.3–1.45 s after the reset",
            lambda: asserted_constant("tests/firmware/test_firmware_in_the_loop.py", "OPTIBOOT_START_S"),
            "the bounds test_reset_cause_is_power_on_then_reset_pin_also_behind_debians_optiboot asserts",
        ),
        Claim(
            doc,
            "the firmware wants a 256-byte receive buffer",
            lambda: (firmware_constant("SERIAL_RX_BUFFER_SIZE"),),
            "the Makefile",
        ),
        Claim(
            doc,
            "power-down after 60 µs high",
            lambda: (c_define("sim/firmware/hx711_model.c", "POWERDOWN_US"),),
            "the HX711 model",
        ),
    ]
