"""The client library (sync and asyncio, reconnect), `shapesense watch`, and the field-install files."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from daemon_helpers import DaemonThread, shipped_base_copy
from shapesense.host.client import AsyncShapeClient, ShapeClient
from shapesense.host.daemon import DaemonConfig
from shapesense.sim.devices.virtual_device import VirtualPatch

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return shipped_base_copy(tmp_path_factory.mktemp("models") / "base")  # any model will do: no training


def test_sync_client_watches_and_reconnects_after_a_daemon_restart(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)
    with VirtualPatch(tmp_path / "tty", patch_id="C1"):
        with DaemonThread(cfg):
            client = ShapeClient(tmp_path / "s.sock", reconnect=True, timeout=5)
            assert client.connect()["class"] == "VERSION"
            info = client.request({"class": "INFO"})
            assert info["class"] == "INFO"
            stream = client.watch()
            first = next(m for m in stream if m["class"] == "SHAPE")
            assert first["patch_id"] == "C1"
        second = DaemonThread(cfg)
        restarted = threading.Timer(0.5, second.__enter__)
        restarted.start()
        try:
            again = next(m for m in stream if m["class"] == "SHAPE")  # reconnected to the new daemon
            assert again["seq"] != first["seq"]
        finally:
            client.close()
            restarted.join()
            second.__exit__()


def test_async_client_receives_shapes(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)

    async def watch_three() -> list[dict]:
        client = AsyncShapeClient(tmp_path / "s.sock")
        got = []
        async for message in client.watch(rate=20):
            if message["class"] == "SHAPE":
                got.append(message)
                if len(got) == 6:
                    break
        await client.close()
        return got

    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg):
        got = asyncio.run(asyncio.wait_for(watch_three(), 10))
    assert len(got) == 6
    frames = got[-1]["seq"] - got[0]["seq"]
    assert frames >= 5 * 4 * 0.8  # the 20/s rate limit spaced them on the patch's clock (it sends 80/s: every 4th)


def test_watch_command_prints_shapes_and_json(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)
    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg):
        text = subprocess.run(
            [sys.executable, "-m", "shapesense", "watch", "--socket", str(tmp_path / "s.sock"), "--count", "3"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        raw = subprocess.run(
            [
                sys.executable,
                "-m",
                "shapesense",
                "watch",
                "--socket",
                str(tmp_path / "s.sock"),
                "--count",
                "2",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert text.returncode == 0 and text.stdout.count("seq ") == 3
    objects = [json.loads(line) for line in raw.stdout.splitlines()]
    assert objects[0]["class"] == "VERSION" and sum(o["class"] == "SHAPE" for o in objects) == 2
    assert all(len(o["points"]) == 20 for o in objects if o["class"] == "SHAPE")
    missing = subprocess.run(
        [sys.executable, "-m", "shapesense", "watch", "--socket", str(tmp_path / "none.sock"), "--no-reconnect"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 2 and "cannot read from the daemon" in missing.stderr


def test_example_app_runs_against_the_daemon(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)
    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg):
        run = subprocess.run(
            [
                sys.executable,
                str(ROOT / "host" / "examples" / "bend_meter.py"),
                str(tmp_path / "s.sock"),
                "--count",
                "5",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert run.returncode == 0, run.stderr
    assert run.stdout.count("bend") == 5


def test_the_guides_asyncio_and_javascript_examples_run_against_the_daemon(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path, tcp_port=0)
    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg) as daemon:
        examples = ROOT / "host" / "examples"
        asyncio_app = subprocess.run(
            [sys.executable, str(examples / "latest_asyncio.py"), str(tmp_path / "s.sock"), "--count", "5"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        tcp = f"127.0.0.1:{daemon.server.tcp_port()}"
        node_app = subprocess.run(
            ["node", str(examples / "watch.mjs"), tcp, "3"], capture_output=True, text=True, timeout=60
        )
    assert asyncio_app.returncode == 0, asyncio_app.stderr
    seqs = [int(line.split()[1].rstrip(":")) for line in asyncio_app.stdout.splitlines() if line.startswith("seq")]
    assert len(seqs) == 5 and all(b - a >= 4 for a, b in zip(seqs, seqs[1:], strict=False))  # the newest, 0.1 s on
    assert "event: DEVICE state" in asyncio_app.stdout
    assert node_app.returncode == 0, node_app.stderr
    assert node_app.stdout.startswith("daemon ") and node_app.stdout.count("largest |z|") == 3


def test_field_install_files_name_the_daemon_and_the_patch():
    unit = (ROOT / "host" / "packaging" / "shapesense.service").read_text()
    rule = (ROOT / "host" / "packaging" / "99-shapesense.rules").read_text()
    assert "ExecStart=" in unit and "shapesense run" in unit and "--socket /run/shapesense/shapesense.sock" in unit
    assert 'SYMLINK+="shapesense"' in rule and 'ENV{ID_MM_DEVICE_IGNORE}="1"' in rule and 'MODE="0660"' in rule


def test_host_never_imports_torch_opencv_or_the_other_parts():
    code = (
        "import sys, shapesense.host.daemon, shapesense.host.client, shapesense.host.run_cli, "
        "shapesense.host.watch_cli; bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'cv2') "
        "or m.startswith(('shapesense.models', 'shapesense.calibration'))]; print(bad)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stdout.strip() == "[]", run.stdout + run.stderr


def test_no_daemon_is_a_clear_error_and_a_client_may_wait_for_one(tmp_path, base):
    from shapesense.host.client import DaemonUnavailableError

    with pytest.raises(DaemonUnavailableError, match="no ShapeSense daemon at .*is `shapesense run` running"):
        ShapeClient(tmp_path / "s.sock", reconnect=False).connect()
    with pytest.raises(DaemonUnavailableError):
        asyncio.run(AsyncShapeClient(tmp_path / "s.sock", reconnect=False).connect())
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)
    with VirtualPatch(tmp_path / "tty"):
        daemon = DaemonThread(cfg)
        starting = threading.Timer(0.5, daemon.__enter__)  # the app starts first, the daemon a moment later
        starting.start()
        try:
            client = ShapeClient(tmp_path / "s.sock", wait_s=30)
            assert client.connect()["class"] == "VERSION"
            client.close()
        finally:
            starting.join()
            daemon.__exit__()


def test_the_sync_client_reads_the_newest_shape_at_its_own_pace_and_polls(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)
    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg):
        with ShapeClient(tmp_path / "s.sock") as client:
            assert client.version["class"] == "VERSION"
            assert client.start(fields=["seq", "host_time"])["class"] == "WATCH"
            first = client.latest(wait_s=5)
            assert set(first) - {"drops"} == {"class", "seq", "host_time"}  # drops: when some were conflated
            polled = client.poll(fields=["seq"])
            assert polled["seq"] >= first["seq"]
            threading.Event().wait(1.0)  # the app is busy for a second: 80 shapes go by
            newest = client.latest()
            assert newest["seq"] >= polled["seq"] + 40  # not the backlog: what came last
            assert client.request({"class": "INFO"})["class"] == "INFO"
            assert all(m["class"] != "SHAPE" for m in client.events())


def test_the_async_client_keeps_the_newest_shape_and_answers_requests_meanwhile(tmp_path, base):
    cfg = DaemonConfig(str(tmp_path / "tty"), tmp_path / "s.sock", base, None, tmp_path)

    async def session() -> tuple:
        async with AsyncShapeClient(tmp_path / "s.sock") as client:
            assert client.version["class"] == "VERSION"
            assert (await client.start(rate=40))["class"] == "WATCH"
            while client.latest() is None:
                await asyncio.sleep(0.05)
            info = await client.request({"class": "INFO"})
            polled = await client.poll()
            await asyncio.sleep(0.5)
            return info, polled, client.latest()

    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg):
        info, polled, newest = asyncio.run(asyncio.wait_for(session(), 30))
    assert info["class"] == "INFO" and info["connected"] is True
    assert len(polled["points"]) == 20 and newest["seq"] > polled["seq"]


def test_an_async_request_whose_connection_ends_raises_instead_of_waiting_for_ever(tmp_path):
    async def daemon_that_hangs_up(reader, writer):  # answers WATCH, then goes away on the next request
        writer.write(b'{"class":"VERSION","api":"1.7"}\n')
        watch = json.loads(await reader.readline())
        writer.write((json.dumps({"class": "WATCH", "enable": True, "id": watch["id"]}) + "\n").encode())
        await reader.readline()
        writer.close()

    async def session() -> None:
        server = await asyncio.start_unix_server(daemon_that_hangs_up, str(tmp_path / "s.sock"))
        client = AsyncShapeClient(tmp_path / "s.sock", reconnect=False)
        await client.connect()
        assert (await client.start())["class"] == "WATCH"
        with pytest.raises(ConnectionError):
            await asyncio.wait_for(client.request({"class": "INFO"}), 5)  # a hang would time out instead
        await client.close()
        server.close()

    asyncio.run(session())
