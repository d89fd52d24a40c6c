"""The SHAPE line the daemon sends: valid JSON with every documented field, even for non-finite output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from shapesense.host.protocol import Sample
from shapesense.host.shape_message import ShapeContext, frame_status, shape_line


def _line(points: np.ndarray, strain: np.ndarray) -> dict:
    sample = Sample(7, 123456, (1, -2, 3, -4, 5, -6), 63, 0, 1)
    raw = shape_line(sample, points, strain, 4, ShapeContext(1765500000.25, 'pa"tch', "base-x"))
    assert raw.endswith(b"\n") and raw.count(b"\n") == 1
    return json.loads(raw)


def test_a_shape_line_carries_every_field_at_its_precision():
    rng = np.random.default_rng(0)
    points = rng.normal(0, 5, (20, 3)).astype(np.float32)
    strain = rng.normal(0, 1, 6).astype(np.float32)
    msg = _line(points, strain)
    assert msg["class"] == "SHAPE" and msg["seq"] == 7 and msg["mcu_time_us"] == 123456
    assert msg["host_time"] == 1765500000.25
    assert np.abs(np.array(msg["points"]) - points).max() <= 5.1e-5  # 0.1 µm
    assert np.abs(np.array(msg["strain"]) - strain).max() <= 5.1e-6
    assert msg["strain_raw"] == [1, -2, 3, -4, 5, -6]
    assert msg["patch_id"] == 'pa"tch' and msg["model_id"] == "base-x"  # strings are JSON-escaped
    assert msg["status"] == "saturated" and msg["flags"] == {"fresh": 63, "timeout": 0, "saturated": 1, "frozen": 4}
    assert msg["health"] == ["ok"] * 6 and msg["degraded"] is False and msg["inputs_used"] == list(range(6))


def test_non_finite_model_output_is_sent_as_null_points_and_status_invalid():
    points = np.zeros((20, 3), np.float32)
    points[4, 2] = np.nan
    msg = _line(points, np.zeros(6, np.float32))
    assert msg["points"] is None and msg["strain"] is None and msg["status"] == "invalid"


def test_the_frame_status_names_a_line_stuck_low_before_a_timeout():
    def status(fresh: int, timeout: int, saturated: int) -> str:
        return frame_status(Sample(0, 0, (0,) * 6, fresh, timeout, saturated))

    assert status(0x3F, 0, 0) == "ok" and status(0x3F, 0, 1) == "saturated" and status(0x3E, 0, 0) == "stale"
    assert status(0x3B, 1 << 2, 0) == "timeout"
    assert status(0x2F, 1 << 4, 1 << 4) == "stuck_low"  # firmware/PROTOCOL.md, "Status masks"
    assert status(0x2B, (1 << 4) | (1 << 2), 1 << 4) == "stuck_low"
    assert frame_status(Sample(0, 0, (0,) * 6, 0x3F, 0, 0), frozen=1 << 3) == "frozen"


def test_a_degraded_shape_says_so_and_names_the_inputs_used():
    health = '["ok","stuck","ok","ok","ok","ok"]'
    context = ShapeContext(1.0, "P", "m", health, "[0,2,3,4,5]")
    raw = shape_line(Sample(1, 2, (0,) * 6, 63, 0, 0), np.zeros((20, 3)), np.zeros(6), 0, context)
    msg = json.loads(raw)
    assert msg["degraded"] is True and msg["health"][1] == "stuck" and msg["inputs_used"] == [0, 2, 3, 4, 5]


def test_a_channel_that_stops_changing_while_the_others_move_is_frozen_after_half_a_second():
    from shapesense.host.frozen_channels import FrozenChannels

    rng = np.random.default_rng(0)
    watch = FrozenChannels()
    masks = []
    for k in range(120):  # 80 frames/s, 1.5 s; channel 3 latches at 0.25 s
        row = rng.integers(-1000, 1000, 6)
        if k >= 20:
            row[3] = 4242
        masks += watch.update(row[None], k / 80)
    assert all(m == 0 for m in masks[:60])  # 0.25 s + 0.5 s hold: not before frame 60
    assert all(m == 1 << 3 for m in masks[62:])
    still = FrozenChannels()  # a patch whose six readings all stand still is still, not frozen
    assert all(m == 0 for k in range(100) for m in still.update(np.full((1, 6), 7), k / 80))


def test_the_socket_docs_shape_table_lists_exactly_the_fields_a_shape_line_has():
    doc = (Path(__file__).parents[2] / "host" / "SOCKET_API.md").read_text()
    table = doc[doc.index("### SHAPE") : doc.index("### DEVICE")]
    documented = {line.split("`")[1] for line in table.splitlines() if line.startswith("| `")}
    line = shape_line(Sample(1, 2, (0,) * 6, 63, 0, 0), np.zeros((20, 3)), np.zeros(6), 0, ShapeContext(1.0, "P", "m"))
    assert documented == set(json.loads(line)) | {"drops"}  # `drops` is added per client, when non-zero


def test_the_status_precedence_in_the_doc_is_the_one_a_frame_gets():
    doc = (Path(__file__).parents[2] / "host" / "SOCKET_API.md").read_text()
    order = doc.split("When several apply, the first in this order: ", 1)[1].split(" |", 1)[0].split(", ")
    assert order[0] == "invalid"  # non-finite output: decided by shape_line, over every mask
    masks = {"stuck_low": (1, 1, 0), "timeout": (2, 0, 0), "saturated": (0, 4, 0), "frozen": (0, 0, 8)}  # channels 0..3
    for i, word in enumerate(order[1:-1]):
        for later in order[i + 2 :]:  # this word and every later one apply: this one is said
            timeout, saturated, frozen = (a | b for a, b in zip(masks[word], masks.get(later, (0, 0, 0)), strict=True))
            fresh = 0 if later == "stale" else 63
            assert frame_status(Sample(1, 2, (0,) * 6, fresh, timeout, saturated), frozen) == word, (word, later)
    assert frame_status(Sample(1, 2, (0,) * 6, 62, 0, 0)) == "stale"
