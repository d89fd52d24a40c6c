"""The JavaScript client (view/static/shapesense-client.js) run by Node's own test runner against a real daemon."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from daemon_helpers import DaemonThread, shipped_base_copy
from shapesense.host.daemon import DaemonConfig
from shapesense.sim.devices.virtual_device import VirtualPatch

ROOT = Path(__file__).resolve().parents[2]


def test_the_javascript_client_against_a_real_daemon_over_tcp(tmp_path):
    node = shutil.which("node")
    assert node, "node is needed for the JavaScript client's tests (tools/setup.sh installs it)"
    base = shipped_base_copy(tmp_path / "base")
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path, tcp_port=0)
    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg) as daemon:
        env = {**os.environ, "SHAPESENSE_TCP": f"127.0.0.1:{daemon.server.tcp_port()}"}
        run = subprocess.run(
            [node, "--test", str(ROOT / "tests" / "js")], capture_output=True, text=True, timeout=120, env=env
        )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "# fail 0" in run.stdout and "# pass 4" in run.stdout, run.stdout[-2000:]
