"""The daemon against hostile and careless clients and devices (issue: daemon hardening): strict JSON, no
silent loss, fairness, access control, limits, a bad patch id, exact WATCH rates, failing loudly."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_helpers import DaemonThread, LineClient, shipped_base_copy
from daemon_helpers import shapes as _shapes
from shapesense.host.daemon import Daemon, DaemonConfig
from shapesense.host.socket_server import API_VERSION
from shapesense.sim.devices.virtual_device import VirtualPatch

CLOCK_MAPPING_S = 0.005  # the daemon's CLOCK mapping puts frames this near their true times (calibration/README.md)

pytestmark = pytest.mark.slow  # real-time daemon runs: not in make test-fast


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return shipped_base_copy(tmp_path_factory.mktemp("models") / "base")  # any model will do: no training


def config(tmp_path: Path, base: Path, **options) -> DaemonConfig:
    return DaemonConfig(str(tmp_path / "tty"), tmp_path / "run" / "s.sock", base, None, tmp_path / "state", **options)


def _watching(tmp_path: Path) -> LineClient:
    client = _client(tmp_path)
    client.send({"class": "WATCH", "enable": True})
    return client


def _client(tmp_path: Path) -> LineClient:
    client = LineClient(tmp_path / "run" / "s.sock")
    assert client.receive()["class"] == "VERSION"
    return client


def test_strict_json_in_gets_errors_not_a_dropped_connection(tmp_path, base):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base)):
        client = LineClient(tmp_path / "run" / "s.sock")
        version = client.receive()
        assert version["api"] == API_VERSION and {
            "id",
            "tare-clear",
            "control-rights",
            "gauge-health",
            "degraded-inference",
        } <= set(version["capabilities"])
        for bad in (
            b'{"class":"WATCH","rate":NaN}\n',
            b'{"class":"WATCH","rate":Infinity}\n',
            b'{"class":"WATCH","rate":1e999}\n',
            b'{"class":"WATCH","rate":' + b"9" * 5000 + b"}\n",
            b"[" * 30000 + b"]" * 30000 + b"\n",
            b'{"class":"WATCH","rate":5000}\n',  # beyond 1000 per second
            b'{"class":"INFO","id":{"x":1}}\n',
        ):
            client.send_raw(bad)
            reply = client.until(lambda m: m["class"] in ("ERROR", "WATCH", "INFO"))
            assert reply["class"] == "ERROR", bad[:40]
        client.send({"class": "INFO", "id": "req-7"})
        assert client.until(lambda m: m["class"] == "INFO")["id"] == "req-7"  # the id is echoed


def test_pipelined_requests_are_all_answered_in_order_with_their_ids(tmp_path, base):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        client.send_raw(b"".join(b'{"class":"STATS","id":%d}\n' % i for i in range(300)))
        ids = [client.until(lambda m: m["class"] == "STATS")["id"] for _ in range(300)]
        assert ids == list(range(300))  # back-pressure, never a discarded reply


def test_one_clients_flood_does_not_hold_up_anothers_shapes(tmp_path, base):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base)):
        watcher = _client(tmp_path)
        watcher.send({"class": "WATCH", "enable": True})
        _shapes(watcher, 5)
        flood = _client(tmp_path)
        flood.send_raw(b'{"class":"STATS"}\n' * 5000)  # and reads its replies only later (2.5 s of budget)
        got = _shapes(watcher, 120, timeout=5)
        seqs = [m["seq"] for m in got]
        assert len(got) == 120 and seqs == list(range(seqs[0], seqs[0] + 120))  # no shape conflated away
        late = _client(tmp_path)  # a new client is greeted at once, in the middle of the flood
        late.send({"class": "VERSION"})
        flood.sock.settimeout(20)
        replies = sum(1 for _ in range(5000) if flood.until(lambda m: m["class"] == "STATS"))
        assert replies == 5000


def test_requests_beyond_a_clients_budget_wait_and_are_all_answered(tmp_path, base):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base, request_rate=100)):
        client, other = _client(tmp_path), _client(tmp_path)
        started = time.monotonic()
        client.send_raw(b"".join(b'{"class":"STATS","id":%d}\n' % i for i in range(300)))
        other.send({"class": "INFO", "id": "other"})  # its own budget: not behind the 300
        assert other.until(lambda m: m["class"] == "INFO")["id"] == "other"
        other_answered = time.monotonic() - started
        replies = [client.until(lambda m: m["class"] == "STATS") for _ in range(300)]
        spread = time.monotonic() - started
        assert [r["id"] for r in replies] == list(range(300))
        assert spread > 2.5  # 300 requests at 100 per second after a burst of 10: about 2.9 s
        assert other_answered < spread / 2
        assert replies[-1]["client_request_waits"] >= 100  # most waited (fewer when a loaded daemon is slow itself)


def test_watch_rates_are_exact_on_average(tmp_path, base):
    from concurrent.futures import ThreadPoolExecutor

    def measure(rate: int) -> float:
        client = _client(tmp_path)
        client.send({"class": "WATCH", "enable": True, "rate": rate})
        first = _shapes(client, 1)[0]
        got = _shapes(client, rate * 3, timeout=10)  # 3 s worth, read as it comes
        assert not any(m.get("drops") for m in got)
        return 80 * len(got) / (got[-1]["seq"] - first["seq"])  # shapes per frame the patch sent, × 80/s

    with VirtualPatch(tmp_path / "tty", rate_hz=80), DaemonThread(config(tmp_path, base)):
        rates = (10, 25, 40, 60)
        with ThreadPoolExecutor(len(rates)) as pool:
            measured = list(pool.map(measure, rates))
    for rate, got in zip(rates, measured, strict=True):
        assert got == pytest.approx(rate, rel=0.06), rate


def test_tcp_is_read_only_unless_told_and_tare_can_be_undone_and_is_announced(tmp_path, base):
    with (
        VirtualPatch(tmp_path / "tty", patch_id="T9"),
        DaemonThread(config(tmp_path, base, tcp_port=0)) as daemon,
    ):
        tcp = socket.create_connection(("127.0.0.1", daemon.server.tcp_port()), timeout=5)
        tcp.sendall(b'{"class":"TARE"}\n{"class":"INFO"}\n')
        lines = b""
        while lines.count(b"\n") < 3:
            lines += tcp.recv(65536)
        tare_reply = json.loads(lines.split(b"\n")[1])
        assert tare_reply["class"] == "ERROR" and "--tcp-control" in tare_reply["message"]
        assert tare_reply["code"] == "not_allowed"
        tcp.close()
        owner, other = _client(tmp_path), _client(tmp_path)
        other.send({"class": "WATCH", "enable": True})
        _shapes(other, 2)
        owner.send({"class": "TARE", "id": "t1"})
        assert owner.until(lambda m: m["class"] == "TARE") == {
            "class": "TARE",
            "status": "started",
            "frames": 40,
            "id": "t1",
        }
        announced = other.until(lambda m: m["class"] == "TARE")
        assert announced["status"] == "done" and "id" not in announced  # every watcher is told
        stored = tmp_path / "state" / "tare-T9.json"
        assert stat.S_IMODE(stored.stat().st_mode) == 0o640
        done = owner.until(lambda m: m["class"] == "TARE")  # the asker, not watching: the reply to its request
        assert done["status"] == "done" and done["id"] == "t1"
        owner.send({"class": "TARE", "clear": False})  # not a way to start a tare
        refused = owner.until(lambda m: m["class"] in ("TARE", "ERROR"))
        assert refused["class"] == "ERROR" and refused["code"] == "bad_arguments"
        owner.send({"class": "TARE", "clear": True})
        assert owner.until(lambda m: m["class"] == "TARE")["status"] == "cleared"
        assert other.until(lambda m: m["class"] == "TARE")["status"] == "cleared"
        assert not stored.exists()
        owner.send({"class": "INFO"})
        assert owner.until(lambda m: m["class"] == "INFO")["tare_source"] is None


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to connect as another user")
def test_a_unix_client_of_another_user_may_read_but_not_tare(tmp_path, base):
    import tempfile

    public = Path(tempfile.mkdtemp(prefix="shapesense-peer-"))  # pytest's own folders are 0700
    os.chmod(public, 0o755)
    cfg = config(tmp_path, base)
    cfg.socket_path = public / "s.sock"
    with VirtualPatch(tmp_path / "tty"), DaemonThread(cfg):
        path = cfg.socket_path
        os.chmod(path, 0o666)  # let uid 65534 connect at all; the peer check is what is tested
        script = (
            "import os, socket, sys; os.setgroups([]); os.setgid(65534); os.setuid(65534);"
            "s = socket.socket(socket.AF_UNIX); s.connect(sys.argv[1]);"
            's.sendall(b\'{"class":"INFO"}\\n{"class":"TARE"}\\n\'); data = b\'\';\n'
            "while data.count(b'\\n') < 3: data += s.recv(65536)\n"
            "print(data.decode())"
        )
        out = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True, timeout=10)
        replies = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
        assert [r["class"] for r in replies[:3]] == ["VERSION", "INFO", "ERROR"], out.stderr
        assert "TARE" in replies[2]["message"]


def test_a_patch_id_that_is_a_path_names_no_file(tmp_path, base):
    with (
        VirtualPatch(tmp_path / "tty", patch_id="/../../../esc"),
        DaemonThread(config(tmp_path, base, tcp_port=None)),
    ):
        client = _client(tmp_path)
        client.send({"class": "WATCH", "enable": True})
        _shapes(client, 2)  # served, with the base model
        client.send({"class": "INFO"})
        assert "patch id" in client.until(lambda m: m["class"] == "INFO")["error"]  # also a DEVICE error event
        client.send({"class": "TARE"})
        client.until(lambda m: m["class"] == "TARE" and m["status"] == "done", timeout=5)
    written = [p for p in tmp_path.rglob("*") if p.is_file() and "esc" in p.name]
    assert written == []


def test_clients_beyond_the_limit_and_idle_clients_are_told_and_closed(tmp_path, base):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base, max_clients=3, idle_timeout_s=0.5)):
        watching = _client(tmp_path)
        watching.send({"class": "WATCH", "enable": True})
        idle = [_client(tmp_path), _client(tmp_path)]
        over = LineClient(tmp_path / "run" / "s.sock")
        assert over.receive()["class"] == "VERSION"
        refused = over.receive()
        assert refused["class"] == "ERROR" and "too many clients" in refused["message"]
        for client in idle:
            assert "idle" in client.until(lambda m: m["class"] == "ERROR", timeout=3)["message"]
            with pytest.raises(ConnectionError):
                client.until(lambda m: False, timeout=3)
        assert len(_shapes(watching, 10)) == 10  # a watcher is never idle
        again = _client(tmp_path)  # room again once the idle ones are gone
        again.send({"class": "INFO"})
        assert again.until(lambda m: m["class"] == "INFO")["class"] == "INFO"


def test_flooders_that_disconnect_or_never_read_leave_no_session_behind(tmp_path, base):
    def flood() -> socket.socket:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(tmp_path / "run" / "s.sock"))
        s.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            s.send(b'{"class":"STATS"}\n' * 20000)  # and never reads a reply
        return s

    def clients(probe: LineClient) -> int:
        probe.send({"class": "STATS"})
        return probe.until(lambda m: m["class"] == "STATS")["clients"]

    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base, idle_timeout_s=1.5)):
        probe = _client(tmp_path)
        probe.send({"class": "WATCH", "enable": True})
        gone = [flood() for _ in range(5)]
        time.sleep(1.0)  # long enough for their sessions to stop reading (back-pressure)
        assert clients(probe) == 6
        for s in gone:
            s.close()  # with replies queued behind back-pressure: the sessions must still end
        time.sleep(0.5)
        assert clients(probe) == 1
        stuck = flood()  # connected, never reading: closed after the idle timeout
        time.sleep(0.5)
        assert clients(probe) == 2
        time.sleep(2.0)
        assert clients(probe) == 1
        stuck.close()


def test_under_a_low_descriptor_limit_clients_are_refused_and_the_patch_still_reconnects(tmp_path, base):
    def low_limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (96, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))

    sock = tmp_path / "run" / "s.sock"
    with VirtualPatch(tmp_path / "tty", patch_id="FD") as patch:
        command = [sys.executable, "-m", "shapesense", "run", "--port", str(tmp_path / "tty"), "--socket", str(sock)]
        command += ["--base-model", str(base), "--state-dir", str(tmp_path / "state")]
        daemon = subprocess.Popen(command, preexec_fn=low_limit, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 20
            while not sock.exists():
                assert time.monotonic() < deadline and daemon.poll() is None, "the daemon did not start"
                time.sleep(0.05)
            clients, refused = [], 0
            for _ in range(110):
                client = LineClient(sock)
                assert client.receive()["class"] == "VERSION"  # first on every connection, a refused one too
                with contextlib.suppress(OSError):  # a refused one is closed already
                    client.send({"class": "PING"})
                if client.receive()["code"] == "too_many_clients":  # else "unknown_class": a session
                    refused += 1
                    client.close()
                else:
                    clients.append(client)
            assert len(clients) == 96 - 32 and refused == 110 - len(clients)  # 32 descriptors kept back
            watcher = clients[0]
            watcher.send({"class": "WATCH", "enable": True})
            _shapes(watcher, 3)
            patch.unplug()
            watcher.until(lambda m: m["class"] == "DEVICE" and m["event"] == "disconnected", timeout=5)
            patch.plug()
            assert len(_shapes(watcher, 5, timeout=10)) == 5  # the patch got its descriptor back
            assert daemon.poll() is None
        finally:
            daemon.terminate()
            assert daemon.wait(timeout=10) == 0


def test_a_failing_link_stops_the_daemon_with_a_failure_status(tmp_path, base):
    import asyncio

    daemon = Daemon(config(tmp_path, base))

    def broken(*args, **kwargs) -> None:
        raise RuntimeError("injected fault in the link thread")

    daemon.channel.link.run = broken
    asyncio.run(asyncio.wait_for(daemon.serve(), 20))
    assert daemon.exit_code == 1 and not (tmp_path / "run" / "s.sock").exists()


def test_a_frozen_gauge_is_reported_in_status_and_flags(tmp_path, base):
    from shapesense.sim.devices.virtual_device import Faults

    with VirtualPatch(tmp_path / "tty", faults=Faults(frozen_channel=2)), DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        client.send({"class": "WATCH", "enable": True})
        late = _shapes(client, 100)[50:]  # after the first half second (and a batch)
        assert all(m["flags"]["frozen"] == 1 << 2 and m["status"] == "frozen" for m in late)


def test_a_client_that_stops_reading_resumes_with_recent_shapes_and_a_drop_count(tmp_path, base):
    with VirtualPatch(tmp_path / "tty"), DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        client.send({"class": "WATCH", "enable": True})
        before = _shapes(client, 3)[-1]["seq"]
        time.sleep(4.0)  # stops reading
        backlog = _shapes(client, 60)
        newest = backlog[-1]["seq"]
        stale = [m for m in backlog if newest - m["seq"] > 80]  # more than a second of frames behind
        assert len(stale) <= 45  # not the 320 shapes of the whole stall
        assert any(m.get("drops", 0) > 0 for m in backlog)
        missed = (newest - before) % 65536 - len(backlog)  # frames of the stall this client was not sent
        assert sum(m.get("drops", 0) for m in backlog) > 0.5 * missed > 0


def test_watch_fields_give_a_compact_shape_and_device_events_count_connections(tmp_path, base):
    with VirtualPatch(tmp_path / "tty") as patch, DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        _shapes(_watching(tmp_path), 1)  # the patch is streaming
        client.send({"class": "WATCH", "enable": True, "fields": ["seq", "points"]})
        assert client.receive()["fields"] == ["seq", "points"]
        state = client.receive()  # right after the reply: where the device stands (as gpsd's DEVICES)
        assert state["class"] == "DEVICE" and state["event"] == "state" and state["connected"] is True
        assert state["port"] == str(tmp_path / "tty") and state["health"] == ["ok"] * 6
        shape = _shapes(client, 1)[0]
        assert set(shape) <= {"class", "seq", "points", "drops"} and len(shape["points"]) == 20
        client.send({"class": "WATCH", "fields": ["seq", "nope"]})
        assert client.until(lambda m: m["class"] in ("ERROR", "WATCH"))["class"] == "ERROR"
        patch.unplug()
        client.until(lambda m: m["class"] == "DEVICE" and m["event"] == "disconnected", timeout=5)
        patch.plug()
        event = client.until(lambda m: m["class"] == "DEVICE" and m["event"] == "connected", timeout=5)
        assert event["connection"] == 2 and event["reset_cause"] in (0x01, 0x02, 0x04, 0x08, 0)


def test_clock_maps_the_firmwares_time_to_the_host_clock_per_connection(tmp_path, base):
    from shapesense.host.clock_sync import ClockMapping

    with VirtualPatch(tmp_path / "tty") as patch, DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        client.send({"class": "WATCH", "enable": True, "fields": ["seq", "mcu_time_us"]})
        _shapes(client, 5)
        time.sleep(1.0)  # a few round trips
        client.send({"class": "CLOCK", "id": 1})
        reply = client.until(lambda m: m["class"] == "CLOCK")
        assert reply["connection"] == 1 and reply["round_trips"] >= 3 and reply["clock"] == "monotonic"
        fields = ("mcu_ref_us", "host_ref_s", "rate", "uncertainty_s", "round_trips")
        mapping = ClockMapping(*(reply[f] for f in fields))
        got = _shapes(client, 20)
        mapped = mapping.to_host([m["mcu_time_us"] for m in got])
        truth = patch._t0 + np.array([m["mcu_time_us"] for m in got]) * 1e-6  # the twin's MCU clock
        assert np.abs(mapped - truth).max() < CLOCK_MAPPING_S
        patch.unplug()
        time.sleep(0.5)
        patch.plug()
        client.until(lambda m: m["class"] == "DEVICE" and m["event"] == "connected", timeout=10)
        client.send({"class": "CLOCK"})
        first = client.until(lambda m: m["class"] in ("CLOCK", "ERROR"))
        assert first["class"] == "ERROR" or first["connection"] == 2  # never the old connection's mapping


def test_failing_gauges_show_in_health_degraded_shapes_device_events_and_info(tmp_path, base):
    from shapesense.sim.devices.virtual_device import Faults
    from shapesense.sim.physics.gauge_faults import GaugeFault

    faults = Faults(gauges=[GaugeFault("open", 0, 2.0), GaugeFault("stuck", 1, 2.0), GaugeFault("noise", 4, 2.0, 5e4)])
    with VirtualPatch(tmp_path / "tty", faults=faults, seed=3), DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        client.send({"class": "WATCH", "enable": True})
        early = _shapes(client, 40)  # healthy until the failures start at 2 s on the patch's clock (its MCU time)
        healthy = [m for m in early[5:] if m["mcu_time_us"] < 2_000_000]
        assert all(m["health"] == ["ok"] * 6 and m["degraded"] is False for m in healthy)
        wanted = ["open", "stuck", "ok", "ok", "noisy", "ok"]
        events = []
        late = client.until(lambda m: events.append(m) or (m["class"] == "SHAPE" and m["health"] == wanted), 8.0)
        assert late["degraded"] is True and late["inputs_used"] == [2, 3, 5]  # the failing three left out
        health_events = [m for m in events if m["class"] == "DEVICE" and m["event"] == "health"]
        assert health_events and health_events[-1]["health"] == wanted  # and one per change on the way
        assert all(m["port"] == str(tmp_path / "tty") for m in health_events)
        assert {c for m in health_events for c in m["changed"]} == {"0", "1", "4"}
        client.send({"class": "INFO"})
        assert client.until(lambda m: m["class"] == "INFO")["health"] == wanted


@pytest.mark.parametrize(
    ("faults", "rest_s", "wanted", "within_s"),
    [
        # in motion: a short, a loose contact and a glue letting go (the slowest to see: it must fade first)
        (
            ["saturated:2@2", "intermittent:3@2=4", "bond_loss:5@2=0.5"],
            0.0,
            "ok ok saturated intermittent ok stuck",
            12,
        ),
        # a bridge heating with the patch at rest, after the wearer tared it (drift is judged against the tare)
        (["drift:4@3=40000"], 12.0, "ok ok ok ok drifting ok", 8),
    ],
)
def test_every_other_gauge_failure_through_the_virtual_device(tmp_path, base, faults, rest_s, wanted, within_s):
    from shapesense.sim.devices.virtual_device import Faults
    from shapesense.sim.physics.gauge_faults import GaugeFault

    gauges = [GaugeFault.parse(text) for text in faults]
    wanted = wanted.split()
    failing = {f.channel for f in gauges}
    patch = VirtualPatch(tmp_path / "tty", faults=Faults(gauges=gauges), seed=4, rest_s=rest_s, patch_id="P9")
    with patch, DaemonThread(config(tmp_path, base)):
        client = _client(tmp_path)
        client.send({"class": "WATCH", "enable": True})
        early = _shapes(client, 40)  # healthy until the first failure starts (on the patch's clock: its MCU time)
        first_us = min(f.start_s for f in gauges) * 1e6
        assert all(m["health"] == ["ok"] * 6 for m in early[5:] if m["mcu_time_us"] < first_us)
        if rest_s:
            client.send({"class": "TARE"})
            client.until(lambda m: m["class"] == "TARE" and m["status"] == "done", 5)
        events = []
        late = client.until(lambda m: events.append(m) or (m["class"] == "SHAPE" and m["health"] == wanted), within_s)
    assert late["degraded"] is True and late["inputs_used"] == [c for c in range(6) if c not in failing]
    health_events = [m for m in events if m["class"] == "DEVICE" and m["event"] == "health"]
    assert health_events and health_events[-1]["health"] == wanted
    assert {int(c) for m in health_events for c in m["changed"]} == failing  # no healthy gauge was flagged
