"""`shapesense record` from a running daemon, and the recording played back by `sim device --replay`'s patch."""

from __future__ import annotations

import subprocess
import sys

import pytest
from daemon_helpers import DaemonThread, LineClient, shapes, shipped_base_copy
from shapesense.host.daemon import DaemonConfig
from shapesense.sim.devices.replay import Recording, RecordingError
from shapesense.sim.devices.virtual_device import VirtualPatch


def test_a_recorded_session_replays_frame_for_frame_under_its_patch_id(tmp_path):
    base = shipped_base_copy(tmp_path / "base")
    recorded = tmp_path / "session.ndjson"
    first = DaemonConfig(str(tmp_path / "tty"), tmp_path / "a.sock", base, None, tmp_path / "a")
    with VirtualPatch(tmp_path / "tty", patch_id="REC1", seed=5), DaemonThread(first):
        run = subprocess.run(
            [sys.executable, "-m", "shapesense", "record", str(recorded), "--socket", str(tmp_path / "a.sock")]
            + ["--seconds", "1.5"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert run.returncode == 0, run.stderr
    recording = Recording.load(recorded)
    assert len(recording.frames) >= 40 and recording.patch_id == "REC1"
    assert recording.rate_hz == pytest.approx(80, rel=0.05)
    played = [f.readings for f in recording.frames]
    second = DaemonConfig(str(tmp_path / "tty2"), tmp_path / "b.sock", base, None, tmp_path / "b")
    with (
        VirtualPatch(tmp_path / "tty2", rate_hz=recording.rate_hz, patch_id="REC1", source=recording.player()),
        DaemonThread(second),
    ):
        client = LineClient(tmp_path / "b.sock")
        client.send({"class": "WATCH"})
        served = shapes(client, 30)
        assert shapes(client, 1)[0]["patch_id"] == "REC1"
    # In order and none changed (round and round); a shape the daemon held back from a late reader is counted in
    # the next one's `drops`, so every frame is either served or counted.
    position = played.index(tuple(served[0]["strain_raw"]))
    for shape in served[1:]:
        position += 1 + shape.get("drops", 0)
        assert tuple(shape["strain_raw"]) == (played * 3)[position], shape["seq"]


def test_a_file_without_whole_shapes_is_refused_with_its_reason(tmp_path):
    compact = tmp_path / "compact.ndjson"
    compact.write_text('{"class":"SHAPE","seq":1,"points":[]}\n' * 3)
    with pytest.raises(RecordingError, match="record without `fields`"):
        Recording.load(compact)
    (tmp_path / "empty.ndjson").write_text('{"class":"VERSION"}\n')
    with pytest.raises(RecordingError, match="nothing to replay"):
        Recording.load(tmp_path / "empty.ndjson")
