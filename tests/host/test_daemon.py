"""The daemon on the twin's virtual patch through a real pty, with real sockets: no mocks."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_helpers import DaemonThread, LineClient, shapes, train_tiny_model
from shapesense.host.daemon import DaemonConfig
from shapesense.host.inference import load_model
from shapesense.sim.devices.virtual_device import Faults, VirtualPatch

pytestmark = pytest.mark.slow  # trains models, renders or drives a browser: not in make test-fast


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("models")
    return {"base": train_tiny_model(root / "base", 0), "other": train_tiny_model(root / "other", 1)}


def config(tmp_path: Path, models, port: Path, registry: Path | None = None) -> DaemonConfig:
    return DaemonConfig(str(port), tmp_path / "run" / "s.sock", models["base"], registry, tmp_path / "state")


def test_client_gets_the_models_output_for_the_strains_the_twin_sent(tmp_path, models):
    with (
        VirtualPatch(tmp_path / "tty", patch_id="P1") as patch,
        DaemonThread(config(tmp_path, models, tmp_path / "tty")),
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        assert client.receive()["class"] == "VERSION"
        client.send({"class": "WATCH", "enable": True})
        received = shapes(client, 40)
        sent = {s.sequence: s for s in patch.sent}
    model = load_model(models["base"])
    assert len(received) == 40
    for shape in received:
        truth = sent[shape["seq"]]
        assert tuple(shape["strain_raw"]) == truth.counts
        expected = model.predict(model.normalise(np.array([truth.counts])))[0]
        assert np.abs(np.array(shape["points"]) - expected).max() < 1e-3
        assert shape["patch_id"] == "P1" and shape["model_id"] == model.model_id and shape["status"] == "ok"
        assert len(shape["points"]) == 20 and all(len(point) == 3 for point in shape["points"])
    assert [s["seq"] for s in received] == list(range(received[0]["seq"], received[0]["seq"] + 40))


def test_corrupted_line_never_publishes_a_bad_shape_and_keeps_every_intact_frame(tmp_path, models):
    faults = Faults(corrupt_rate=0.01, garbage_every_s=0.2, garbage_bytes=40)
    with (
        VirtualPatch(tmp_path / "tty", faults=faults, seed=3) as patch,
        DaemonThread(config(tmp_path, models, tmp_path / "tty")) as daemon,
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        received = shapes(client, 200)
        sent = {s.sequence: s for s in patch.sent}
        stats = daemon._stats()
    first, last = received[0]["seq"], received[-1]["seq"]
    for shape in received:
        assert tuple(shape["strain_raw"]) == sent[shape["seq"]].counts  # nothing corrupted got through
    intact = {seq for seq, s in sent.items() if first <= seq <= last and s.intact}
    for a, b in zip(received, received[1:], strict=False):  # every intact frame was published: it reached the
        missing = intact & set(range(a["seq"] + 1, b["seq"]))  # client, or was conflated for it (a slow reader)
        assert len(missing) <= b.get("drops", 0), (a["seq"], b["seq"], sorted(missing), b.get("drops"))
    assert len(intact) < last - first + 1  # and the faults did hit some frames
    assert stats["bad_frames"] > 0 and stats["line_drops"] > 0 and stats["drops"] == stats["line_drops"]


def test_unplug_and_replug_resumes(tmp_path, models):
    with (
        VirtualPatch(tmp_path / "tty", patch_id="P2") as patch,
        DaemonThread(config(tmp_path, models, tmp_path / "tty")),
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        shapes(client, 5)
        patch.unplug()
        client.until(lambda m: m["class"] == "DEVICE" and m["event"] == "disconnected", timeout=5)
        time.sleep(0.5)
        patch.plug()
        plugged = time.monotonic()
        shape = client.until(lambda m: m["class"] == "SHAPE", timeout=5)  # a hang guard, not a timing target
        assert shape["patch_id"] == "P2" and time.monotonic() > plugged
        client.sock.settimeout(5)


def test_a_client_that_stops_reading_never_stalls_the_others(tmp_path, models):
    with VirtualPatch(tmp_path / "tty", rate_hz=200), DaemonThread(config(tmp_path, models, tmp_path / "tty")):
        stuck = LineClient(tmp_path / "run" / "s.sock")
        stuck.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.send({"class": "WATCH", "enable": True})  # and never reads again
        reader = LineClient(tmp_path / "run" / "s.sock")
        reader.send({"class": "WATCH", "enable": True})
        shapes(reader, 5)
        got = shapes(reader, 500, timeout=6)
        assert len(got) == 500
        assert got[-1]["seq"] - got[0]["seq"] == 499  # none missed by the reading client
        reader.send({"class": "STATS"})
        stats = reader.until(lambda m: m["class"] == "STATS")
        assert stats["client_drops"] > 0 and stats["clients"] == 2


def test_malformed_and_oversize_input_get_errors_and_the_daemon_carries_on(tmp_path, models):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, models, tmp_path / "tty")):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.receive()
        for bad in (
            b"this is not json\n",
            b"[1, 2, 3]\n",
            b'{"class": "NOPE"}\n',
            b'{"class": "WATCH", "rate": -1}\n',
            b"\xff\xfe\n",
            b"x" * 70000 + b"\n",
        ):
            client.send_raw(bad)
            reply = client.until(lambda m: m["class"] in ("ERROR", "WATCH"))
            assert reply["class"] == "ERROR", bad[:40]
        deadline = time.monotonic() + 5
        while True:  # the daemon is still up and answering; wait for the patch to connect
            client.send({"class": "INFO"})
            info = client.until(lambda m: m["class"] == "INFO")
            if info["connected"] or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert info["connected"] and info["model"]["fallback"] is True, info


def test_models_are_picked_per_patch_reloaded_and_a_broken_file_keeps_the_old_one(tmp_path, models):
    registry = tmp_path / "registry"
    with (
        VirtualPatch(tmp_path / "tty", patch_id="P9"),
        DaemonThread(config(tmp_path, models, tmp_path / "tty", registry)),
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        base_id = shapes(client, 1)[0]["model_id"]
        target = registry / "P9"
        target.mkdir(parents=True)
        tmp = target / ".model.onnx.tmp"
        shutil.copy(models["other"] / "model.onnx", tmp)
        os.replace(tmp, target / "model.onnx")  # installed atomically, as the calibration tool does
        event = client.until(lambda m: m["class"] == "MODEL" and m["event"] == "loaded", timeout=5)
        other_id = event["model_id"]
        assert other_id != base_id
        seqs = [s["seq"] for s in shapes(client, 30)]
        assert seqs == list(range(seqs[0], seqs[0] + 30))  # the reload did not drop frames
        tmp.write_bytes(b"\x08\x01garbage that is not an onnx model")
        os.replace(tmp, target / "model.onnx")
        error = client.until(lambda m: m["class"] == "MODEL" and m["event"] == "error", timeout=5)
        assert other_id in error["message"]
        assert {s["model_id"] for s in shapes(client, 10)} == {other_id}


def test_tare_zeroes_the_rest_reading_and_is_stored(tmp_path, models):
    with VirtualPatch(tmp_path / "tty", patch_id="T1"), DaemonThread(config(tmp_path, models, tmp_path / "tty")):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        shapes(client, 2)
        client.send({"class": "TARE"})
        assert client.until(lambda m: m["class"] == "TARE")["status"] == "started"
        done = client.until(lambda m: m["class"] == "TARE" and m["status"] == "done", timeout=5)
        assert len(done["tare_counts"]) == 6
    stored = (tmp_path / "state" / "tare-T1.json").read_text()
    assert '"tare_counts"' in stored


def test_sigterm_stops_cleanly_and_removes_the_socket(tmp_path, models):
    sock = tmp_path / "d.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(sock))  # a stale socket file from a daemon that died
    stale.close()
    with VirtualPatch(tmp_path / "tty"):
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "shapesense",
                "run",
                "--port",
                str(tmp_path / "tty"),
                "--socket",
                str(sock),
                "--base-model",
                str(models["base"]),
                "--log-json",
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 15
        while True:
            try:
                probe = LineClient(sock, timeout=2)
                assert probe.receive()["class"] == "VERSION"
                probe.close()
                break
            except (ConnectionRefusedError, FileNotFoundError):
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(0.1)
        assert oct(sock.stat().st_mode & 0o777) == "0o660"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    assert not sock.exists()
    assert '"component": "shapesense.daemon"' in proc.stderr.read()


def test_tcp_beyond_loopback_needs_an_explicit_flag(tmp_path, models):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "shapesense",
            "run",
            "--port",
            "/nonexistent",
            "--socket",
            str(tmp_path / "s"),
            "--tcp",
            "0",
            "--tcp-host",
            "0.0.0.0",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and "--allow-remote" in run.stderr


def test_a_patch_with_another_protocol_version_is_a_clear_error(tmp_path, models):
    with (
        VirtualPatch(tmp_path / "tty", protocol_version=99),
        DaemonThread(config(tmp_path, models, tmp_path / "tty")) as daemon,
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        deadline = time.monotonic() + 8
        while daemon.channel.last_error is None and time.monotonic() < deadline:
            time.sleep(0.05)
        client.send({"class": "INFO"})
        info = client.until(lambda m: m["class"] == "INFO")
        assert "protocol v99" in info["error"] and "update the firmware" in info["error"]
        assert not info["connected"] and not daemon.channel.link.connected
        client.send({"class": "STATS"})
        assert client.until(lambda m: m["class"] == "STATS")["frames"] == 0


def test_an_adapted_model_runs_with_its_cards_tare_until_the_patch_is_tared(tmp_path, models):
    from shapesense.models.adapt import AdaptConfig, adapt_and_save
    from shapesense.models.evaluate import OnnxModel
    from shapesense.sim import dataset_gen
    from shapesense.sim.physics.sensor_array import builtin_array

    data = dataset_gen.generate(builtin_array("c"), 300, seed=3)
    rest = data.strain_counts[data.level == 0].mean(axis=0)  # commissioning's rest capture
    adapt_and_save(models["base"], data, tmp_path / "registry" / "P7", AdaptConfig(data_ratio=1.0), rest)
    adapted = OnnxModel(tmp_path / "registry" / "P7")
    assert np.allclose(adapted.model.card_tare, rest, atol=0.1)
    with (
        VirtualPatch(tmp_path / "tty", array=builtin_array("c"), patch_id="P7"),
        DaemonThread(config(tmp_path, models, tmp_path / "tty", tmp_path / "registry")),
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        client.send({"class": "WATCH", "enable": True})
        got = shapes(client, 5)
        raw = np.array([s["strain_raw"] for s in got], np.float64)
        points = np.array([s["points"] for s in got])
        assert np.abs(points - adapted.predict(raw)).max() < 1e-3  # tared with the card's rest reading
        assert np.abs(points - adapted.model.predict(adapted.model.normalise(raw))).max() > 0.01  # untared differs
        client.send({"class": "INFO"})
        assert client.until(lambda m: m["class"] == "INFO")["tare_source"] == "model card"
        client.send({"class": "TARE"})
        client.until(lambda m: m["class"] == "TARE" and m["status"] == "done", timeout=5)
        client.send({"class": "INFO"})
        assert client.until(lambda m: m["class"] == "INFO")["tare_source"] == "stored"


def test_a_patch_is_named_through_the_daemon_and_then_served_its_own_model(tmp_path, models, capsys):
    from shapesense.main import main

    registry = tmp_path / "registry"
    shutil.copytree(models["other"], registry / "NEWP")  # the model commissioning installed for NEWP
    with (
        VirtualPatch(tmp_path / "tty") as patch,  # a new board: no id in its EEPROM
        DaemonThread(config(tmp_path, models, tmp_path / "tty", registry)) as daemon,
    ):
        client = LineClient(tmp_path / "run" / "s.sock")
        deadline, info = time.monotonic() + 20, {"connected": False}
        while not info["connected"] and time.monotonic() < deadline:  # a hang guard: the patch connects
            client.send({"class": "INFO"})
            info = client.until(lambda m: m["class"] == "INFO")
            time.sleep(0.05)
        assert info["patch"]["patch_id"] == "" and info["model"]["fallback"] is True
        assert info["registry"] == str(registry.resolve())
        client.send({"class": "PATCH_ID", "set": "bad id!"})
        assert "patch id must be" in client.until(lambda m: m["class"] == "ERROR")["message"]
        assert patch.patch_id == ""  # nothing was sent for an id the host refuses
        socket_path = str(tmp_path / "run" / "s.sock")
        assert main(["patch-id", "--socket", socket_path]) == 0
        assert "no id" in capsys.readouterr().out
        assert main(["patch-id", "NEWP", "--socket", socket_path]) == 0
        assert "NEWP stored" in capsys.readouterr().out
        assert patch.patch_id == "NEWP"  # in the board's EEPROM
        deadline = time.monotonic() + 10
        wanted = load_model(models["other"]).model_id
        while daemon.channel.registry.model.model_id != wanted and time.monotonic() < deadline:
            time.sleep(0.05)
        client.send({"class": "WATCH", "enable": True})
        shape = shapes(client, 1)[0]
        assert shape["patch_id"] == "NEWP" and shape["model_id"] == load_model(models["other"]).model_id
        assert main(["patch-id", "--socket", socket_path]) == 0 and capsys.readouterr().out.strip() == "NEWP"
