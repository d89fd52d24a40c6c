"""The twin's virtual patch on a real pty, read with pyserial and the host codec."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import serial
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.sim.devices.virtual_device import Faults, VirtualPatch

VECTORS = json.loads((Path(__file__).resolve().parents[2] / "firmware" / "protocol_vectors.json").read_text())


def read_for(port: serial.Serial, decoder: p.FrameDecoder, seconds: float) -> list:
    out: list = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += decoder.feed(port.read(4096))
    return out


@pytest.fixture
def link(tmp_path):
    return tmp_path / "ttyPATCH"


def test_hello_and_samples_match_the_twin(link):
    with VirtualPatch(link, patch_id="SS-7", seed=3) as patch, serial.Serial(str(link), timeout=0.05) as port:
        decoder = p.FrameDecoder()
        port.write(p.encode_frame(p.hello_command()) + p.encode_frame(p.start_command()))
        got = read_for(port, decoder, 1.0)
        truth = {s.sequence: s.counts for s in patch.sent}
    hello = next(m for m in got if isinstance(m, p.Hello))
    assert (hello.protocol_version, hello.patch_id, hello.channels) == (pc.PROTOCOL_VERSION, "SS-7", 6)
    assert p.Ack(pc.CMD_START) in got
    samples = [m for m in got if isinstance(m, p.Sample)]
    assert 60 <= len(samples) <= 90  # about 80 per second
    assert all(truth[s.sequence] == s.readings for s in samples)
    assert decoder.stats.bad_frames == 0
    assert len({s.readings for s in samples}) > 50  # the shape keeps moving


def test_a_stalled_device_thread_still_samples_at_every_tick_of_the_boards_clock(link):
    # a starved thread (the twin shares the CPU with the host) must not skip the board's ticks: the frames it
    # missed go out late, back to back, each with its own tick's time (a real board never skips one); a
    # second-long stall too (a loaded test machine: at 0.25 s of catch-up it cost a jig press its hold)
    with VirtualPatch(link, seed=3) as patch, serial.Serial(str(link), timeout=0.05) as port:
        real_sample = patch._sample
        stalls = iter([0.15, 1.1])

        def stalling(t_s: float) -> bytes:
            if len(patch.sent) in (20, 45):
                time.sleep(next(stalls))
            return real_sample(t_s)

        patch._sample = stalling
        decoder = p.FrameDecoder()
        port.write(p.encode_frame(p.start_command()))
        samples = [m for m in read_for(port, decoder, 2.4) if isinstance(m, p.Sample)]
    assert len(samples) > 150
    ticks = [s.mcu_time_us for s in samples]
    steps = {b - a for a, b in zip(ticks, ticks[1:], strict=False)}
    assert steps <= {12_499, 12_500, 12_501}, sorted(steps)  # 80 frames/s on the board's clock, stall or not
    assert [s.sequence for s in samples] == list(range(samples[0].sequence, samples[0].sequence + len(samples)))


def test_commands_are_answered_as_the_firmware_answers_them(link):
    with VirtualPatch(link) as _, serial.Serial(str(link), timeout=0.05) as port:
        decoder = p.FrameDecoder()
        read_for(port, decoder, 0.1)
        for case in VECTORS["commands"]:
            port.write(bytes.fromhex(case["wire"]))
            replies = [m for m in read_for(port, decoder, 0.08) if not isinstance(m, p.Sample)]
            if case["error"]:
                assert replies == [p.ErrorReply(case["error"], case["type"])], case["name"]
            else:
                assert len(replies) == 1 and not isinstance(replies[0], p.ErrorReply), case["name"]


def test_corrupted_bytes_never_pass_as_samples(link):
    faults = Faults(corrupt_rate=0.01, garbage_every_s=0.2)
    with VirtualPatch(link, faults=faults, rate_hz=200) as patch, serial.Serial(str(link), timeout=0.05) as port:
        decoder = p.FrameDecoder()
        port.write(p.encode_frame(p.start_command()))
        got = read_for(port, decoder, 2.0)
        truth = {s.sequence: s.counts for s in patch.sent}
    samples = [m for m in got if isinstance(m, p.Sample)]
    assert decoder.stats.bad_frames > 10 and len(samples) > 200
    assert all(truth.get(s.sequence) == s.readings for s in samples)


def test_frozen_and_saturated_channels(link):
    faults = Faults(frozen_channel=1, saturated_channel=4)
    with VirtualPatch(link, faults=faults) as _, serial.Serial(str(link), timeout=0.05) as port:
        port.write(p.encode_frame(p.start_command()))
        samples = [m for m in read_for(port, p.FrameDecoder(), 0.6) if isinstance(m, p.Sample)]
    assert len({s.readings[1] for s in samples}) == 1
    assert all(s.readings[4] == 0x7FFFFF and s.saturated_mask == 1 << 4 for s in samples)
    assert len({s.readings[0] for s in samples}) > 10


def test_unplug_and_replug(link):
    with VirtualPatch(link) as patch:
        port = serial.Serial(str(link), timeout=0.05)
        port.write(p.encode_frame(p.start_command()))
        assert any(isinstance(m, p.Sample) for m in read_for(port, p.FrameDecoder(), 0.3))
        patch.unplug()
        assert not link.exists()
        with pytest.raises(serial.SerialException):
            for _ in range(50):
                port.read(100)
        port.close()
        patch.plug()
        assert link.exists()
        with serial.Serial(str(link), timeout=0.05) as again:
            got = read_for(again, p.FrameDecoder(), 0.2)  # boot HELLO was sent before the open: ask again
            again.write(p.encode_frame(p.hello_command()) + p.encode_frame(p.start_command()))
            got += read_for(again, p.FrameDecoder(), 0.4)
        assert any(isinstance(m, p.Hello) for m in got) and any(isinstance(m, p.Sample) for m in got)


def test_sim_device_prints_how_to_pair_a_rehearsal_video_with_its_clock(link):
    import re
    import signal
    import subprocess
    import sys

    before = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "shapesense", "sim", "device", "--link", str(link), "--seed", "4", "--rest-s", "0.6"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        lines = [proc.stdout.readline() for _ in range(4)]
        text = "".join(lines)
        t0 = float(re.search(r"--video-start (\d+\.\d+)", text).group(1))
        assert before < t0 < time.monotonic()  # the device's clock origin, on this host's monotonic clock
        assert "--motion-seed 6 --rest-s 0.6" in text and "DeformationSequence(6)" in text
        with serial.Serial(str(link), timeout=0.05) as port:  # and the device is really there
            port.write(p.encode_frame(p.hello_command()))
            assert any(isinstance(m, p.Hello) for m in read_for(port, p.FrameDecoder(), 0.5))
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
