"""The real firmware ELF in simavr, against emulated HX711 chips and ADC inputs (sim/firmware)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.sim.firmware.board import (
    FIRMWARE_DIR,
    Injection,
    SimulatedBoard,
    run_for,
    stack_headroom,
    start_run,
)

pytestmark = pytest.mark.firmware
BACK_TO_BACK_PINGS = 40  # PINGs sent at line rate in one write (firmware/PROTOCOL.md)
START = Injection.command(0.2, p.start_command())


def start_long_run():
    """30 simulated seconds at 80 samples/s, with a HELLO request at the end, in the background
    (tests/conftest.py starts it at collection). Longer runs: the soak of tests/firmware/test_firmware_hx711.py and
    `shapesense bench --only firmware` (10 simulated minutes)."""
    return start_run(31.0, injections=[START, Injection.command(30.5, p.hello_command())])


@pytest.fixture(scope="module")
def long_run(request):
    """The long run's stream."""
    from conftest import LONG_RUN_KEY

    return (request.config.stash.get(LONG_RUN_KEY, None) or start_long_run()).result(timeout_s=600)


def test_values_come_back_bit_exact(long_run):
    samples = long_run.samples()
    for chip in range(6):
        shifted_out = [v for _, c, v in long_run.readouts if c == chip]
        streamed = [s.readings[chip] for s in samples if s.fresh_mask & (1 << chip)]
        assert len(streamed) > 2000
        start = shifted_out.index(streamed[0])
        assert streamed == shifted_out[start : start + len(streamed)], f"chip {chip}"


def test_no_sequence_gaps_over_thirty_seconds(long_run):
    samples = long_run.samples()
    assert samples[-1].mcu_time_us - samples[0].mcu_time_us >= 30e6
    assert p.frames_lost(samples) == 0
    assert long_run.decoder.stats.bad_frames == 0
    assert all(s.fresh_mask == 0x3F and s.timeout_mask == 0 for s in samples)


def test_measured_rate_within_two_percent(long_run):
    samples = long_run.samples()
    span_s = (samples[-1].mcu_time_us - samples[0].mcu_time_us) / 1e6
    assert (len(samples) - 1) / span_s == pytest.approx(80.0, rel=0.02)
    hello = long_run.of_type(p.Hello)[-1]
    assert hello.sample_rate_hz == pytest.approx(80.0, rel=0.02)
    assert hello.streaming


def test_pd_sck_never_high_long_enough_to_power_down(long_run):
    assert 0 < long_run.stats["max_sck_high_us"] < 50
    assert long_run.stats["powerdowns"] == 0
    assert all(chip["overwritten"] == 0 and chip["skipped"] == 0 for chip in long_run.stats["chips"])


def test_ten_samples_per_second_strap():
    run = run_for(4.0, rate_hz=10, injections=[START, Injection.command(3.5, p.hello_command())])
    samples = run.samples()
    assert p.frames_lost(samples) == 0
    assert run.of_type(p.Hello)[-1].sample_rate_hz == pytest.approx(10.0, rel=0.02)
    assert all(s.timeout_mask == 0 for s in samples)


def test_hello_fields_and_patch_id_survive_reset_and_power_off(tmp_path):
    eeprom = tmp_path / "eeprom.bin"
    run = run_for(
        1.5,
        injections=[
            Injection.command(0.2, p.set_patch_id_command("SS-0042")),
            Injection.command(1.2, p.hello_command()),
        ],
        reset_at=[0.6],
        eeprom=eeprom,
    )
    hellos = run.of_type(p.Hello)
    assert len(hellos) == 3  # boot, boot after the reset, and the answer to CMD_HELLO
    assert hellos[0].patch_id == ""
    assert hellos[1].patch_id == "SS-0042" and hellos[2].patch_id == "SS-0042"
    assert p.Ack(pc.CMD_SET_PATCH_ID) in run.messages
    first = hellos[2]
    assert (first.protocol_version, first.channels, first.backend) == (
        pc.PROTOCOL_VERSION,
        6,
        pc.BACKEND_HX711,
    )
    build_id = (FIRMWARE_DIR / "src" / "build_id.h").read_text().split("#define BUILD_ID ")[1].split("UL")[0]
    assert first.firmware_version == (0, 1, 0) and first.build_id == int(build_id, 16) != 0
    # Power off: a new simulation with the same EEPROM image.
    again = run_for(0.3, eeprom=eeprom)
    assert again.of_type(p.Hello)[0].patch_id == "SS-0042"


def test_a_patch_id_that_could_name_a_path_is_refused_and_an_old_one_in_eeprom_reads_as_unset(tmp_path):
    eeprom = tmp_path / "eeprom.bin"
    # What an older firmware (any printable character) could have stored: magic 0x5A, then Settings.
    settings = b"/../../esc".ljust(pc.PATCH_ID_BYTES, b"\0") + bytes([pc.BACKEND_HX711]) + (80).to_bytes(2, "little")
    eeprom.write_bytes((b"\x5a" + settings + b"\0").ljust(1024, b"\xff"))
    run = run_for(0.6, injections=[Injection(0.2, p.raw_frame(pc.CMD_SET_PATCH_ID, b".."))], eeprom=eeprom)
    assert run.of_type(p.Hello)[0].patch_id == ""
    assert run.of_type(p.ErrorReply) == [p.ErrorReply(pc.ERR_BAD_VALUE, pc.CMD_SET_PATCH_ID)]


def test_malformed_commands_get_errors_while_streaming_continues():
    body = bytes([pc.CMD_PING]) + (7).to_bytes(8, "little")
    bad_crc = p.cobs_encode(body + (p.crc16_ccitt_false(body) ^ 0x8000).to_bytes(2, "little")) + b"\0"
    injections = [
        START,
        Injection(1.0, p.raw_frame(0x7E, b"")),
        Injection(1.1, b"\x00\x00"),  # idle delimiters: no answer (PROTOCOL.md, Framing)
        Injection(1.2, bytes(bad_crc)),
        Injection(1.3, b"\x03\x41\x42\x00"),  # 2 decoded bytes: less than type + CRC
        Injection(1.4, p.raw_frame(pc.CMD_SET_BACKEND, b"\x09")),
        Injection(1.5, b"\x07\x41\x00"),  # a COBS block that runs past the end
        Injection(1.6, p.raw_frame(pc.CMD_START, b"\x01\x02")),
        Injection(1.8, b"\x13\x37" * 50 + b"\x00"),
        Injection.command(2.0, p.ping_command(0x1122334455667788)),
    ]
    run = run_for(2.5, injections=injections)
    errors = run.of_type(p.ErrorReply)
    assert errors == [  # the order of the spec's table of what lies between two delimiters
        p.ErrorReply(pc.ERR_UNKNOWN_COMMAND, 0x7E),
        p.ErrorReply(pc.ERR_BAD_CRC, 0xFF),
        p.ErrorReply(pc.ERR_BAD_FRAME, 0xFF),
        p.ErrorReply(pc.ERR_BAD_VALUE, pc.CMD_SET_BACKEND),
        p.ErrorReply(pc.ERR_BAD_FRAME, 0xFF),
        p.ErrorReply(pc.ERR_BAD_LENGTH, pc.CMD_START),
        p.ErrorReply(pc.ERR_BAD_FRAME, 0xFF),
    ]
    (pong,) = run.of_type(p.Pong)
    assert pong.host_time == 0x1122334455667788 and 1.9e6 < pong.mcu_time_us < 2.1e6
    assert stack_headroom(run)["headroom_bytes"] >= 100  # between the deepest stack and the static data
    samples = run.samples()
    assert p.frames_lost(samples) == 0
    assert samples[-1].mcu_time_us > 2.4e6


def test_the_sequence_goes_on_across_stop_and_start():
    stop, restart = Injection.command(0.8, p.stop_command()), Injection.command(1.3, p.start_command())
    samples = run_for(1.8, injections=[START, stop, restart]).samples()
    gap = max(range(1, len(samples)), key=lambda i: samples[i].mcu_time_us - samples[i - 1].mcu_time_us)
    assert samples[gap].mcu_time_us - samples[gap - 1].mcu_time_us > 0.4e6  # the stopped half second
    assert samples[gap].sequence == samples[gap - 1].sequence + 1 and p.frames_lost(samples) == 0


def test_pings_back_to_back_at_line_rate_are_all_answered_in_order():
    # 40 PINGs (520 bytes) at line rate: the harness feeds one byte per simavr character time (11 bits, 44 us);
    # the replies (17 bytes each) outrun the input, so the reply queue and the 256-byte receive buffer never
    # overflow, and the USART's two-character buffer never loses a byte
    pings = [Injection.command(1.0, p.ping_command(1000 + i)).data for i in range(BACK_TO_BACK_PINGS)]
    run = run_for(1.4, injections=[START, Injection(1.0, b"".join(pings))])
    pongs = run.of_type(p.Pong)
    assert [pong.host_time for pong in pongs] == [1000 + i for i in range(BACK_TO_BACK_PINGS)]
    assert not run.of_type(p.ErrorReply)
    assert run.decoder.stats.bad_frames == 0
    # each answer is computed within REPLY_WITHIN_US (simulated) of its PING's last byte arriving
    arrived_us = 1.0e6 + 44 * np.cumsum([len(f) for f in pings])
    latency_us = np.array([pong.mcu_time_us for pong in pongs]) - arrived_us
    assert latency_us.max() < pc.REPLY_WITHIN_US and run.stats["uart_overruns"] == 0
    assert run.samples()[-1].mcu_time_us > 1.3e6  # streaming went on


def test_commands_right_behind_a_stored_setting_are_answered_within_ten_ms():
    frames = Injection.command(1.0, p.set_patch_id_command("SS-0777")).data
    frames += b"".join(Injection.command(1.0, p.ping_command(50 + i)).data for i in range(6))
    run = run_for(1.5, injections=[START, Injection(1.0, frames)])
    replies = [m for m in run.messages if isinstance(m, (p.Ack, p.Pong, p.ErrorReply))]
    assert replies[1] == p.Ack(pc.CMD_SET_PATCH_ID)  # after START's
    pongs = run.of_type(p.Pong)
    assert [pong.host_time for pong in pongs] == [50 + i for i in range(6)]
    # the last PING arrives ~ (17 + 6 · 14) bytes · 44 us after 1.0 s; its answer is computed at once
    assert all(pong.mcu_time_us < 1.0e6 + pc.REPLY_WITHIN_US for pong in pongs)
    assert not run.of_type(p.ErrorReply)


def test_a_silent_chip_is_reported_timed_out_not_a_hang():
    run = run_for(3.0, injections=[START], dead={3: 1.0})
    samples = run.samples()
    after = [s for s in samples if s.mcu_time_us > 1.2e6]
    assert after and all(s.timeout_mask == 1 << 3 and s.fresh_mask == 0x3F & ~(1 << 3) for s in after)
    assert p.frames_lost(samples) == 0
    span_s = (after[-1].mcu_time_us - after[0].mcu_time_us) / 1e6
    assert (len(after) - 1) / span_s == pytest.approx(80.0, rel=0.02)
    assert len(run.of_type(p.Hello)) == 1  # no watchdog reset


def test_all_chips_silent_still_streams_timeouts():
    run = run_for(2.0, injections=[START], dead={c: 0.5 for c in range(6)})
    late = [s for s in run.samples() if s.mcu_time_us > 1.0e6]
    assert len(late) >= 5 and all(s.timeout_mask == 0x3F and s.fresh_mask == 0 for s in late)
    assert len(run.of_type(p.Hello)) == 1


def test_analog_backend_rate_and_values():
    mv = [0, 1000, 2500, 2600, 4000, 5000]
    injections = [
        Injection.command(0.1, p.set_backend_command(pc.BACKEND_ANALOG)),
        Injection.command(0.15, p.set_analog_rate_command(500, 4)),
        START,
    ]
    run = run_for(2.2, injections=injections, adc_mv=mv)
    samples = [s for s in run.samples() if s.mcu_time_us > 0.3e6]
    span_s = (samples[-1].mcu_time_us - samples[0].mcu_time_us) / 1e6
    assert (len(samples) - 1) / span_s == pytest.approx(500.0, rel=0.02)
    assert p.frames_lost(samples) == 0
    expected = [int(v * 1024 / 5000) * 64 - 32768 for v in mv]
    expected = [min(e, 1023 * 64 - 32768) for e in expected]
    last = samples[-1]
    assert list(last.readings) == pytest.approx(expected, abs=64)
    assert last.saturated_mask == 0b100001 and last.fresh_mask == 0x3F


@pytest.mark.parametrize(("rate_hz", "oversampling"), [(1, 0), (5, 0), (40, 0), (1000, 1), (1000, 64), (100, 64)])
def test_analog_backend_values_are_right_at_every_rate_and_oversampling(rate_hz, oversampling):
    mv = [0, 1000, 2500, 2600, 4000, 5000]
    injections = [
        Injection.command(0.05, p.set_backend_command(pc.BACKEND_ANALOG)),
        Injection.command(0.1, p.set_analog_rate_command(rate_hz, oversampling)),
        START,
    ]
    seconds = 0.3 + max(3.2 / rate_hz, 0.3)
    run = run_for(seconds, injections=injections, adc_mv=mv)
    samples = [s for s in run.samples() if s.mcu_time_us > 0.25e6]
    assert len(samples) >= 2
    expected = [min(int(v * 1024 / 5000), 1023) * 64 - 32768 for v in mv]  # (mean raw − 512) × 64
    for sample in samples[1:]:  # the first frame after START may cover a partial period
        assert list(sample.readings) == pytest.approx(expected, abs=64), f"{rate_hz} Hz, oversampling {oversampling}"
        assert sample.fresh_mask == 0x3F


@pytest.mark.slow
def test_pyserial_talks_to_the_simulated_board_on_a_pty(tmp_path):
    link = tmp_path / "ttyPATCH"
    with SimulatedBoard(link) as board:
        board.set_values([1000, -2000, 3000, -4000, 5000, -6000])
        with serial.Serial(str(link), baudrate=pc.BAUD_RATE, timeout=0.2) as port:
            decoder = p.FrameDecoder()
            port.write(p.encode_frame(p.hello_command()) + p.encode_frame(p.start_command()))
            got: list = []
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and len([m for m in got if isinstance(m, p.Sample)]) < 20:
                got += decoder.feed(port.read(256))
        hello = next(m for m in got if isinstance(m, p.Hello))
        assert hello.protocol_version == pc.PROTOCOL_VERSION
        samples = [m for m in got if isinstance(m, p.Sample)]
        assert samples[-1].readings == (1000, -2000, 3000, -4000, 5000, -6000)
    assert not link.exists()


def test_firmware_patch_streams_the_twins_counts(tmp_path):
    from shapesense.sim.firmware.patch import FirmwarePatch

    link = tmp_path / "ttyFW"
    with FirmwarePatch(link, seed=3) as patch, serial.Serial(str(link), pc.BAUD_RATE, timeout=0.05) as port:
        decoder = p.FrameDecoder()
        port.write(p.encode_frame(p.start_command()))
        samples = []
        deadline = time.monotonic() + 20
        while len(samples) < 40 and time.monotonic() < deadline:
            samples += [m for m in decoder.feed(port.read(256)) if isinstance(m, p.Sample)]
        fed = [{value.counts[c] for value in patch.fed} for c in range(6)]
    assert len(samples) >= 40
    full = [s for s in samples if s.fresh_mask == 0x3F]
    assert len(full) >= 30
    # every reading is a value the twin fed that channel, bit-exact (a frame may mix two feeds: the six
    # chips convert at slightly different moments)
    matched = sum(s.readings[c] in fed[c] for s in full for c in range(6))
    assert matched >= 0.95 * 6 * len(full)
    assert len({tuple(s.readings) for s in full}) > 10  # the shape moves


def test_a_hung_firmware_is_reset_by_its_watchdog_and_says_so():
    restart = Injection.command(1.5, p.start_command())
    run = run_for(2.0, injections=[START, restart], hang_at=[0.8])
    assert [h.reset_cause for h in run.of_type(p.Hello)] == [0x01, 0x08]  # power-on, then MCUSR's WDRF
    samples = run.samples()
    boot = next(i for i in range(1, len(samples)) if samples[i].mcu_time_us < samples[i - 1].mcu_time_us)
    assert samples[boot - 1].mcu_time_us > 0.78e6  # streamed until the hang
    # the new boot streams only after the new START, its sequence from 0; the watchdog (250 ms, interrupt
    # then reset: firmware/README.md) reset it one to two periods after the hang
    assert samples[boot].sequence == 0 and p.frames_lost(samples[boot:]) == 0
    reset_s = 1.5 - samples[boot].mcu_time_us / 1e6  # the START at 1.5 s simulated, on the new boot's clock
    assert 0.8 + 0.25 <= reset_s <= 0.8 + 0.55, reset_s


OPTIBOOT_START_S = (1.3, 1.45)  # Optiboot 4.4's three LED flashes and its wait for avrdude (firmware/README.md)


@pytest.mark.parametrize("bootloader", [False, True], ids=["bare", "optiboot"])
def test_reset_cause_is_power_on_then_reset_pin_also_behind_debians_optiboot(bootloader):
    from shapesense.sim.firmware.board import OPTIBOOT_HEX

    if bootloader and not OPTIBOOT_HEX.exists():
        pytest.skip("Debian's arduino-core-avr (optiboot_atmega328.hex) is not installed")
    start = Injection.command(2.0, p.start_command())
    run = run_for(2.3, reset_at=[0.5], injections=[start], bootloader=OPTIBOOT_HEX if bootloader else None)
    hellos = run.of_type(p.Hello)
    assert [h.reset_cause for h in hellos] == [0x01, 0x02]  # MCUSR's PORF, then EXTRF
    # the sketch starts (micros() from 0) when the bootloader lets it: Optiboot 4.4 flashes the LED three
    # times and waits 1 s for avrdude after a reset; the first frame after START tells when that was
    app_start_s = 2.0 - run.samples()[0].mcu_time_us / 1e6
    delay_s = app_start_s - 0.5
    low, high = OPTIBOOT_START_S if bootloader else (-0.02, 0.02)
    assert low < delay_s < high, delay_s
    assert not run.wrong_values() and run.samples()[0].fresh_mask == 0x3F  # the chips read right after it
