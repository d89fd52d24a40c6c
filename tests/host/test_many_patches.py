"""Several patches, one daemon (`shapesense run --port A --port B …`): each patch has its own channel (link,
model from the registry by its id, tare, health), apps see each shape tagged with its patch, can watch one
patch or all, poll or tare a named one, and one patch's unplug leaves the others' shapes flowing."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon_helpers import DaemonThread, LineClient, shapes, train_tiny_model
from shapesense.host.daemon import DaemonConfig
from shapesense.host.inference import load_model
from shapesense.sim.devices.virtual_device import VirtualPatch

pytestmark = pytest.mark.slow  # trains models: not in make test-fast
IDS = ("SLEEVE", "BACK", "GLOVE")


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("models")
    return {"base": train_tiny_model(root / "base", 0), "other": train_tiny_model(root / "other", 1)}


def _served(tmp_path: Path, models) -> tuple[DaemonConfig, Path]:
    """Three patch ports; the registry has a model for SLEEVE only (the others fall back to the base)."""
    registry = tmp_path / "registry"
    shutil.copytree(models["other"], registry / "SLEEVE")
    ports = [str(tmp_path / f"tty{i}") for i in range(len(IDS))]
    cfg = DaemonConfig(ports[0], tmp_path / "run" / "s.sock", models["base"], registry, tmp_path / "state")
    cfg.more_ports = tuple(ports[1:])
    return cfg, registry


def _client(tmp_path: Path) -> LineClient:
    client = LineClient(tmp_path / "run" / "s.sock")
    assert client.receive()["class"] == "VERSION"
    return client


def _info_when_served(client: LineClient, own_model: str, timeout_s: float = 15.0) -> dict:
    """INFO once every patch is connected and SLEEVE's own model serves it (a patch's model is chosen just
    after its HELLO: a MODEL event says when)."""
    deadline = time.monotonic() + timeout_s
    while True:
        client.send({"class": "INFO"})
        info = client.until(lambda m: m["class"] == "INFO")
        connected = all(p["connected"] for p in info["patches"])
        if (connected and info["patches"][0]["model"]["model_id"] == own_model) or time.monotonic() > deadline:
            return info
        time.sleep(0.2)


def test_one_daemon_serves_three_patches_each_with_its_own_model_and_keeps_the_rest_when_one_is_unplugged(
    tmp_path, models
):
    cfg, _ = _served(tmp_path, models)
    own, base = load_model(models["other"]).model_id, load_model(models["base"]).model_id
    ports = zip(cfg.ports(), IDS, strict=True)
    devices = [VirtualPatch(Path(port), seed=i, patch_id=pid) for i, (port, pid) in enumerate(ports)]
    for device in devices:
        device.__enter__()
    try:
        with DaemonThread(cfg):
            every, glove = _client(tmp_path), _client(tmp_path)
            info = _info_when_served(every, own)
            assert [p["patch"]["patch_id"] for p in info["patches"]] == list(IDS)
            assert [p["model"]["model_id"] for p in info["patches"]] == [own, base, base]
            assert [p["model"]["fallback"] for p in info["patches"]] == [False, True, True]

            every.send({"class": "WATCH"})
            glove.send({"class": "WATCH", "patches": ["GLOVE"]})
            assert glove.until(lambda m: m["class"] == "WATCH")["patches"] == ["GLOVE"]
            seen = shapes(every, 120)
            assert {s["patch_id"] for s in seen} == set(IDS)  # every patch's shapes, each tagged
            assert {s["model_id"] for s in seen if s["patch_id"] == "SLEEVE"} == {own}
            assert {s["model_id"] for s in seen if s["patch_id"] != "SLEEVE"} == {base}
            assert {s["patch_id"] for s in shapes(glove, 40)} == {"GLOVE"}
            watch = [sys.executable, "-m", "shapesense", "watch", "--socket", str(cfg.socket_path), "--patch", "BACK"]
            printed = subprocess.run([*watch, "--count", "5", "--json"], capture_output=True, text=True, timeout=30)
            lines = [json.loads(line) for line in printed.stdout.splitlines()[1:]]
            assert {m["patch_id"] for m in lines if m["class"] == "SHAPE"} == {"BACK"}, printed.stderr

            every.send({"class": "POLL", "patch": "BACK", "id": 1})
            assert every.until(lambda m: m.get("id") == 1)["shape"]["patch_id"] == "BACK"
            every.send({"class": "TARE", "id": 2})  # which of three?
            assert every.until(lambda m: m.get("id") == 2)["code"] == "which_patch"
            every.send({"class": "TARE", "patch": "NOPE", "id": 3})
            assert every.until(lambda m: m.get("id") == 3)["code"] == "no_such_patch"
            every.send({"class": "TARE", "patch": "BACK", "id": 4})
            assert every.until(lambda m: m.get("id") == 4)["status"] == "started"
            done = every.until(lambda m: m["class"] == "TARE" and m.get("status") == "done", timeout=10)
            assert done["patch_id"] == "BACK"

            devices[1].__exit__(None, None, None)  # BACK unplugged
            every.until(lambda m: m["class"] == "DEVICE" and m["event"] == "disconnected", timeout=10)
            shapes(every, 10)  # a shape of BACK may still wait behind the event (a client's one pending per patch)
            after = shapes(every, 120)
            assert {s["patch_id"] for s in after} == {"SLEEVE", "GLOVE"}  # the others never stopped
            every.send({"class": "STATS", "id": 5})
            stats = every.until(lambda m: m.get("id") == 5)
            assert [p["frames"] > 0 for p in stats["patches"]] == [True, True, True]
            every.send({"class": "INFO", "id": 6})
            assert [p["connected"] for p in every.until(lambda m: m.get("id") == 6)["patches"]] == [True, False, True]
            every.send({"class": "TARE", "id": 7})
            assert every.until(lambda m: m.get("id") == 7)["code"] == "which_patch"  # two are still plugged in
            every.close()
            glove.close()
    finally:
        for i, device in enumerate(devices):
            if i != 1:
                device.__exit__(None, None, None)


def test_the_twins_garment_and_the_daemon_from_the_command_line(tmp_path, models):
    """`shapesense sim device --patches 2`, then `shapesense run` with the ports it prints: both patches' shapes."""
    link, sock = tmp_path / "garment", tmp_path / "run" / "s.sock"
    shapesense = [sys.executable, "-m", "shapesense"]
    device = subprocess.Popen(
        [*shapesense, "sim", "device", "--link", str(link), "--patches", "2", "--patch-id", "ARM"],
        stdout=subprocess.PIPE,
        text=True,
    )
    daemon = None
    try:
        lines = [device.stdout.readline() for _ in range(3)]
        assert lines[2].startswith("serve them: shapesense run --port"), lines
        ports = lines[2].split("shapesense run ", 1)[1].split()
        daemon = subprocess.Popen(
            [*shapesense, "run", *ports, "--socket", str(sock), "--base-model", str(models["base"])]
            + ["--state-dir", str(tmp_path / "state")],
            stderr=subprocess.DEVNULL,
        )
        watch = [*shapesense, "watch", "--socket", str(sock), "--count", "60", "--json"]
        deadline = time.monotonic() + 20
        while not sock.exists():
            assert time.monotonic() < deadline and daemon.poll() is None, "the daemon did not open its socket"
            time.sleep(0.1)
        printed = subprocess.run(watch, capture_output=True, text=True, timeout=60)
        seen = {json.loads(line).get("patch_id") for line in printed.stdout.splitlines()[1:]}
        assert {"ARM-1", "ARM-2"} <= seen, printed.stdout[-500:]
    finally:
        for process in (daemon, device):
            if process is not None:
                process.terminate()
                process.wait(timeout=10)


def test_a_patch_plugged_in_later_is_served_after_a_port_add_and_gone_after_a_remove(tmp_path, models):
    cfg, _ = _served(tmp_path, models)
    first, later = cfg.ports()[0], str(tmp_path / "later")
    cfg.more_ports = ()
    with VirtualPatch(Path(first), seed=0, patch_id="SLEEVE"), DaemonThread(cfg):
        client = _client(tmp_path)
        client.send({"class": "WATCH"})
        assert {s["patch_id"] for s in shapes(client, 20)} == {"SLEEVE"}
        with VirtualPatch(Path(later), seed=1, patch_id="GLOVE"):  # plugged in: udev runs `shapesense port add`
            added = subprocess.run(
                [sys.executable, "-m", "shapesense", "port", "add", later, "--socket", str(cfg.socket_path)],
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert added.returncode == 0 and added.stdout.startswith(f"added {later}"), added.stdout + added.stderr
            deadline = time.monotonic() + 10
            while "GLOVE" not in {s["patch_id"] for s in shapes(client, 20)}:
                assert time.monotonic() < deadline, "the added patch's shapes never came"
            client.send({"class": "PORT", "add": later, "id": 1})
            assert client.until(lambda m: m.get("id") == 1)["status"] == "served"  # already: nothing changes
            client.send({"class": "PORT", "remove": later, "id": 2})
            heard = []  # the watchers' DEVICE `removed` event, and the reply
            while not any(m.get("id") == 2 for m in heard):
                heard.append(client.until(lambda m: m.get("id") == 2 or m.get("event") == "removed"))
            assert heard[-1]["status"] == "removed" and heard[-1]["ports"] == [first]
            assert {"class": "DEVICE", "event": "removed", "port": later} in heard
        shapes(client, 80)  # what was on its way to this client before the removal (socket buffers, one pending)
        assert {s["patch_id"] for s in shapes(client, 40)} == {"SLEEVE"}
        client.send({"class": "POLL", "id": 5})  # the newest of any patch: never the removed one's last
        assert client.until(lambda m: m.get("id") == 5)["shape"]["patch_id"] == "SLEEVE"
        client.send({"class": "POLL", "patch": "GLOVE", "id": 6})
        assert client.until(lambda m: m.get("id") == 6)["shape"] is None
        client.send({"class": "PORT", "remove": first, "id": 3})
        assert client.until(lambda m: m.get("id") == 3)["code"] == "bad_arguments"  # the first port stays
        client.send({"class": "INFO", "id": 4})
        assert [p["port"] for p in client.until(lambda m: m.get("id") == 4)["patches"]] == [first]
        client.close()
