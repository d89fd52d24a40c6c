"""host/APP_GUIDE.md's line-by-line session, sent to a real daemon: every reply has the fields the guide shows."""

from __future__ import annotations

import json
from pathlib import Path

from daemon_helpers import DaemonThread, LineClient, shipped_base_copy
from shapesense.host.daemon import DaemonConfig
from shapesense.sim.devices.virtual_device import VirtualPatch

GUIDE = (Path(__file__).parents[2] / "host" / "APP_GUIDE.md").read_text()


def _transcript() -> list[tuple[str, dict]]:
    block = GUIDE.split("## A session, line by line", 1)[1].split("```text\n", 1)[1].split("```", 1)[0]
    return [(line[0], json.loads(line[2:])) for line in block.splitlines() if line.strip()]


def test_the_guides_session_is_what_the_daemon_says(tmp_path):
    steps = _transcript()
    assert [d for d, _ in steps].count("→") == 4 and steps[0][1]["class"] == "VERSION"
    base = shipped_base_copy(tmp_path / "base")
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)
    with VirtualPatch(tmp_path / "tty", patch_id="P42"), DaemonThread(cfg):
        client = LineClient(tmp_path / "s.sock")
        for direction, shown in steps:
            if direction == "→":
                client.send(shown)
                continue
            got = client.until(lambda m, c=shown["class"]: m["class"] == c, timeout=10)
            assert set(got) - {"drops"} == set(shown), (shown["class"], sorted(got), sorted(shown))  # drops: optional
            if "id" in shown:
                assert got["id"] == shown["id"]
            if shown["class"] == "VERSION":
                assert got["api"] == shown["api"]
            if shown["class"] == "ERROR":
                assert got["code"] == shown["code"] and got["message"] == shown["message"]
