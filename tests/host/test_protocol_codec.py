"""The host's protocol codec against the shared vectors, and property tests of its robustness."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc

ROOT = Path(__file__).resolve().parents[2]
VECTORS = json.loads((ROOT / "firmware" / "protocol_vectors.json").read_text())


def test_generated_constants_match_the_spec():
    result = subprocess.run([sys.executable, ROOT / "tools" / "gen_protocol.py", "--check"], capture_output=True)
    assert result.returncode == 0, result.stdout


def _generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("gen_protocol", ROOT / "tools" / "gen_protocol.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_wire_layouts_come_from_the_specs_field_tables_and_a_gap_in_one_is_refused():
    gen = _generator()
    spec = (ROOT / "firmware" / "PROTOCOL.md").read_text()
    layouts = dict(gen.parse_layouts(spec))
    assert [field for field, _, _ in layouts["MSG_SAMPLE"]][2:4] == ["readings", "fresh_mask"]
    assert pc.MSG_SAMPLE_FRESH_MASK_OFFSET == 24 and pc.PAYLOAD_LAYOUTS[pc.MSG_HELLO] == "<BBBBIBBHBB16s"
    with pytest.raises(ValueError, match="MSG_SAMPLE fresh_mask at offset 23, the fields before end at 24"):
        gen.parse_layouts(spec.replace("| 24 | fresh_mask |", "| 23 | fresh_mask |"))
    with pytest.raises(ValueError, match="MSG_PONG's fields take 12 bytes, its heading says 13"):
        gen.parse_layouts(spec.replace("### MSG_PONG (0x05), 12-byte payload", "### MSG_PONG (0x05), 13-byte payload"))


@pytest.mark.parametrize("case", VECTORS["crc"], ids=lambda c: c["data"] or "empty")
def test_crc_vectors(case):
    assert p.crc16_ccitt_false(bytes.fromhex(case["data"])) == case["crc"]


@pytest.mark.parametrize("case", VECTORS["cobs"], ids=lambda c: c["decoded"][:16] or "empty")
def test_cobs_vectors(case):
    assert p.cobs_encode(bytes.fromhex(case["decoded"])).hex() == case["encoded"]
    assert p.cobs_decode(bytes.fromhex(case["encoded"])).hex() == case["decoded"]


@pytest.mark.parametrize("case", VECTORS["frames"], ids=lambda c: c["name"])
def test_frame_vectors_decode_to_their_fields(case):
    wire = bytes.fromhex(case["wire"])
    (message,) = p.FrameDecoder().feed(wire)
    assert message.TYPE == case["type"]
    assert p.encode_payload(message)[1].hex() == case["payload"]
    assert p.encode_frame(message) == wire
    fields = case["fields"]
    if isinstance(message, p.Sample):
        assert list(message.readings) == fields["readings"]
        assert (message.sequence, message.mcu_time_us) == (fields["sequence"], fields["mcu_time_us"])
        assert message.timeout_mask == fields["timeout_mask"]
    if isinstance(message, p.Hello):
        assert message.patch_id == fields["patch_id"]
        assert round(message.sample_rate_hz * 100) == fields["sample_rate_centihz"]
    assert len(wire) <= pc.MAX_ENCODED_BYTES


@pytest.mark.parametrize("case", VECTORS["commands"], ids=lambda c: c["name"])
def test_command_vectors_validate_like_the_firmware(case):
    (frame,) = p.FrameDecoder().feed(bytes.fromhex(case["wire"]))
    command = frame if isinstance(frame, p.Command) else p.Command(case["type"], bytes.fromhex(case["payload"]))
    assert p.command_error(command) == case["error"]


@pytest.mark.parametrize("case", VECTORS["streams"], ids=lambda c: c["name"])
def test_stream_vectors_resynchronise(case):
    decoder = p.FrameDecoder()
    out = decoder.feed(bytes.fromhex(case["wire"]))
    good = [m for m in out if not isinstance(m, p.FrameError)]
    expected = [bytes.fromhex(VECTORS["frames"][i]["wire"]) for i in case["host"]]
    assert [p.encode_frame(m) for m in good] == expected
    assert decoder.stats.bad_frames == sum(case["errors"].values())


def test_byte_at_a_time_equals_all_at_once():
    wire = b"".join(bytes.fromhex(f["wire"]) for f in VECTORS["frames"])
    one_by_one = p.FrameDecoder()
    split = [m for i in range(len(wire)) for m in one_by_one.feed(wire[i : i + 1])]
    assert split == p.FrameDecoder().feed(wire)
    assert len(split) == len(VECTORS["frames"])


samples = st.builds(
    p.Sample,
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFFFFFF),
    st.tuples(*[st.integers(-(1 << 23), (1 << 23) - 1)] * 6),
    st.integers(0, 0x3F),
    st.integers(0, 0x3F),
    st.integers(0, 0x3F),
)


@given(st.lists(samples, max_size=8))
def test_round_trip_of_any_samples(messages):
    wire = b"".join(p.encode_frame(m) for m in messages)
    assert p.FrameDecoder().feed(wire) == messages


@given(st.binary(max_size=400), st.integers(1, 64))
@settings(max_examples=300)
def test_arbitrary_bytes_never_raise(data, chunk):
    decoder = p.FrameDecoder()
    for i in range(0, len(data), chunk):
        for item in decoder.feed(data[i : i + chunk]):
            assert isinstance(item, p.Hello | p.Sample | p.Ack | p.ErrorReply | p.Pong | p.Command | p.FrameError)


@given(st.binary(max_size=100), samples)
def test_a_good_frame_after_garbage_and_a_delimiter_always_decodes(garbage, sample):
    out = p.FrameDecoder().feed(garbage + b"\0" + p.encode_frame(sample))
    assert out[-1] == sample


def test_patch_id_command_rejects_bad_ids():
    with pytest.raises(ValueError):
        p.set_patch_id_command("has space")
    with pytest.raises(ValueError):
        p.set_patch_id_command("x" * 17)
    assert p.set_patch_id_command("SS-0042").payload == b"SS-0042"


def test_frames_lost_counts_gaps_across_the_wrap():
    seqs = [65533, 65534, 0, 1, 4]
    assert p.frames_lost([p.Sample(s, 0, (0,) * 6) for s in seqs]) == 1 + 2


def test_every_message_type_has_vectors_and_every_fixed_length_comes_from_the_spec():
    types = {
        name: value
        for name, value in vars(pc).items()
        if name.startswith(("MSG_", "CMD_")) and not name.endswith(("_BYTES", "_OFFSET"))
    }
    covered = {case["type"] for case in VECTORS["frames"]} | {case["type"] for case in VECTORS["commands"]}
    assert {name for name, value in types.items() if value not in covered} == set()  # tools/make_vectors.py
    # every type but the bounded SET_PATCH_ID has its length from its PROTOCOL.md heading
    assert set(pc.FIXED_PAYLOAD_BYTES) == set(types.values()) - {pc.CMD_SET_PATCH_ID}
    spec = (ROOT / "firmware" / "PROTOCOL.md").read_text()
    assert f"### MSG_SAMPLE (0x02), {pc.MSG_SAMPLE_PAYLOAD_BYTES}-byte payload" in spec
    for case in VECTORS["frames"]:
        assert len(bytes.fromhex(case["payload"])) == pc.FIXED_PAYLOAD_BYTES[case["type"]], case["name"]
