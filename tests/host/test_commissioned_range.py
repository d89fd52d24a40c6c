"""SHAPE `in_range`: whether a frame's strain lies within what its model was commissioned on (the card's range)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from daemon_helpers import DaemonThread, LineClient, shipped_base_copy
from daemon_helpers import shapes as _shapes
from shapesense.host import model_card as mc
from shapesense.host.daemon import DaemonConfig
from shapesense.host.inference import LoadedModel, ModelError, load_model
from shapesense.host.messages import SHAPE_FIELDS
from shapesense.host.protocol import Sample
from shapesense.host.shape_message import ShapeContext, shape_line
from shapesense.models import model_files
from shapesense.sim.devices.virtual_device import VirtualPatch


def test_the_range_is_the_fitted_inputs_extremes_widened_by_a_tenth_of_their_span():
    x = np.array([[0.0, -1, 2, 0, 0, 5], [1.0, 1, 4, 0, 0, 5]])
    doc = mc.commissioned_range(x)
    assert doc[mc.RANGE_LOW] == [-0.1, -1.2, 1.8, 0.0, 0.0, 5.0]
    assert doc[mc.RANGE_HIGH] == [1.1, 1.2, 4.2, 0.0, 0.0, 5.0]


def _model(low, high, excluded=()) -> LoadedModel:
    zeros = np.zeros(6)
    return LoadedModel(None, {}, Path("m"), (0, 0), zeros, zeros + 1, zeros, None, None, excluded, low, high)


def test_a_frame_is_in_range_when_every_used_channel_is_and_unknown_without_a_range():
    model = _model(np.full(6, -1.0), np.full(6, 1.0), excluded=(5,))
    x = np.zeros((4, 6))
    x[1, 2] = 1.5  # a used channel beyond its range
    x[2, 5] = 9.0  # an excluded channel: filled, never judged
    x[3, 0] = -1.01
    assert model.in_range(x).tolist() == [True, False, True, False]
    assert model.in_range(x, used=(True, True, False, True, True, True)).tolist() == [True, True, True, False]
    assert _model(None, None).in_range(x) is None


def test_the_shape_line_carries_in_range_and_every_field_a_watcher_may_name():
    sample, context = Sample(1, 2, (0,) * 6, 63, 0, 0), ShapeContext(1.0, "P", "m")
    lines = [shape_line(sample, np.zeros((20, 3)), np.zeros(6), 0, context, v) for v in (True, False, None)]
    assert [json.loads(raw)["in_range"] for raw in lines] == [True, False, None]
    assert set(json.loads(lines[0])) - {"class"} == set(SHAPE_FIELDS)  # WATCH `fields` offers every field


def test_a_card_with_a_malformed_range_is_refused(tmp_path):
    model_dir = shipped_base_copy(tmp_path / "m")
    model_files.update_card(model_dir, {mc.COMMISSIONED_RANGE: {mc.RANGE_LOW: [1] * 6, mc.RANGE_HIGH: [0] * 6}})
    with pytest.raises(ModelError, match="commissioned_range"):
        load_model(model_dir)


@pytest.mark.slow
def test_the_daemon_marks_each_shape_by_its_models_commissioned_range(tmp_path):
    model_dir = shipped_base_copy(tmp_path / "m")
    half = {mc.RANGE_LOW: [-0.05] * 6, mc.RANGE_HIGH: [0.05] * 6}  # a narrow range: a moving patch leaves it
    model_files.update_card(model_dir, {mc.COMMISSIONED_RANGE: half})
    config = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", model_dir, tmp_path / "reg", tmp_path)
    with VirtualPatch(tmp_path / "tty", seed=3), DaemonThread(config):
        client = LineClient(tmp_path / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        shapes = _shapes(client, 240)
    assert len(shapes) == 240
    inside = [all(-0.05 <= v <= 0.05 for v in s["strain"]) for s in shapes]
    assert [s["in_range"] for s in shapes] == inside  # each frame judged on its own strain
    assert not all(inside)  # the patch's motion leaves the range
