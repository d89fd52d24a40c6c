"""The socket server (host/socket_server.py) alone, with its own command handler and plain socket clients:
VERSION first, strict JSON in, request ids, a failing handler, the client limit, shapes to watchers only."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from shapesense.host.socket_json import encode, parse_request
from shapesense.host.socket_server import STREAM_STOPPED_PERIODS, ShapeServer
from shapesense.host.socket_session import MAX_UNREAD_S


class ServerThread:
    """A ShapeServer on its own event loop in a thread; its handler answers PING (and fails on BOOM)."""

    def __init__(self, path: Path, **options):
        self.path, self.loop, self.ready = path, asyncio.new_event_loop(), threading.Event()
        self.server = ShapeServer(self._handle, {"class": "VERSION", "api": "test"}, **options)
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _handle(self, client, request: dict) -> dict | None:
        if request["class"] == "PING":
            return {"class": "PONG"}
        assert request["class"] != "WATCH"  # the server's own
        if request["class"] == "BOOM":
            raise RuntimeError("the handler broke")
        return None

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self.server.start(self.path))
        self.ready.set()
        self.loop.run_forever()

    def call(self, fn, *args) -> None:
        """Runs fn(*args) on the server's loop."""
        self.loop.call_soon_threadsafe(fn, *args)

    def __enter__(self) -> ServerThread:
        self.thread.start()
        assert self.ready.wait(5)
        return self

    def __exit__(self, *exc) -> None:
        asyncio.run_coroutine_threadsafe(self.server.close(), self.loop).result(5)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


class Plain:
    """A plain blocking client: bytes out, JSON lines in."""

    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(5)
        self.sock.connect(str(path))
        self.file = self.sock.makefile("rb")

    def ask(self, raw: bytes) -> dict:
        self.sock.sendall(raw)
        return self.line()

    def line(self) -> dict:
        return json.loads(self.file.readline())


def test_version_first_then_replies_with_their_ids_and_errors_that_keep_the_connection(tmp_path):
    with ServerThread(tmp_path / "s.sock"):
        client = Plain(tmp_path / "s.sock")
        assert client.line() == {"class": "VERSION", "api": "test"}
        assert client.ask(b'{"class": "PING", "id": 7}\n') == {"class": "PONG", "id": 7}
        assert client.ask(b'{"class": "PING", "id": "a"}\n')["id"] == "a"
        for bad, says, code in [
            (b"{not json\n", "malformed JSON", "malformed"),
            (b'{"class": "PING", "x": NaN}\n', "malformed JSON", "malformed"),  # strict JSON: no NaN
            (b"[1, 2]\n", 'with a "class"', "malformed"),
            (b'{"class": "PING", "id": true}\n', '"id" is a string', "malformed"),
            (b'{"class": "NOPE"}\n', "unknown command 'NOPE'", "unknown_class"),
            (b'{"class": "BOOM"}\n', "BOOM failed: the handler broke", "failed"),
            (b"\xff\xfe\n", "malformed JSON", "malformed"),
            (b'{"class": "POLL", "fields": 3}\n', "POLL takes", "bad_arguments"),
        ]:
            reply = client.ask(bad)
            assert reply["class"] == "ERROR" and says in reply["message"], (bad, reply)
            assert reply["code"] == code, (bad, reply)
        assert client.ask(b'{"class": "PING"}\n') == {"class": "PONG"}  # still connected
        assert client.ask(b'{"class": "VERSION", "id": 9}\n') == {"class": "VERSION", "api": "test", "id": 9}


def test_watch_is_answered_by_the_server_and_checked(tmp_path):
    with ServerThread(tmp_path / "s.sock"):
        client = Plain(tmp_path / "s.sock")
        client.line()
        reply = client.ask(b'{"class": "WATCH", "rate": 10, "fields": ["seq", "points"], "id": 3}\n')
        assert reply == {
            "class": "WATCH",
            "enable": True,
            "rate": 10,
            "fields": ["seq", "points"],
            "patches": None,
            "id": 3,
        }
        for bad in (
            b'{"class": "WATCH", "rate": 0}',
            b'{"class": "WATCH", "rate": true}',
            b'{"class": "WATCH", "fields": ["nope"]}',
            b'{"class": "WATCH", "enable": "yes"}',
            b'{"class": "WATCH", "rate": 1e9}',
        ):
            reply = client.ask(bad + b"\n")
            assert reply["class"] == "ERROR" and "WATCH takes" in reply["message"], bad


def test_shapes_and_events_go_to_watchers_only(tmp_path):
    with ServerThread(tmp_path / "s.sock") as server:
        watcher, other = Plain(tmp_path / "s.sock"), Plain(tmp_path / "s.sock")
        watcher.line(), other.line()
        assert watcher.ask(b'{"class": "WATCH", "enable": true}\n')["enable"] is True
        server.call(server.server.publish_event, {"class": "DEVICE", "event": "test"})
        server.call(server.server.publish_shape, encode({"class": "SHAPE", "seq": 1}), 0)
        assert watcher.line() == {"class": "DEVICE", "event": "test"}
        assert watcher.line()["seq"] == 1
        assert other.ask(b'{"class": "PING"}\n') == {"class": "PONG"}  # nothing was queued for it before


def _bursts(server: ServerThread, client: Plain, frames: int, first_us: int, burst: int = 8) -> list[int]:
    """`frames` SHAPEs 12 500 µs apart on the patch's clock (80/s), published `burst` at one host instant
    (100 ms of frames: a stalled host or adapter), each burst read before the next; the seqs received."""
    seqs: list[int] = []

    def publish(start: int) -> None:
        for i in range(start, min(start + burst, frames)):
            t_us = (first_us + i * 12_500) % 2**32
            server.server.publish_shape(encode({"class": "SHAPE", "seq": i}), t_us)
        server.server.publish_event({"class": "DEVICE", "event": "burst sent"})

    for start in range(0, frames, burst):
        server.call(publish, start)
        while (message := client.line())["class"] != "DEVICE":
            assert "drops" not in message
            seqs.append(message["seq"])
    return seqs


def test_a_watch_rate_counts_the_patchs_frames_even_when_they_arrive_in_bursts(tmp_path):
    # A USB adapter, a busy host or a device catching up hands the daemon frames in bursts; the rate is of the
    # patch's frames (its clock), so 60/s of an 80/s stream is 3 of every 4 frames however they arrive
    # (a bucket on arrival times passed 1 of each burst). Across the 32-bit clock's wrap too.
    with ServerThread(tmp_path / "s.sock") as server:
        client = Plain(tmp_path / "s.sock")
        client.line()
        assert client.ask(b'{"class": "WATCH", "rate": 60}\n')["rate"] == 60
        seqs = _bursts(server, client, 160, first_us=2**32 - 1_000_000)  # 2 s; the clock wraps after 0.08 s
        assert len(seqs) == pytest.approx(120, abs=2)
        assert set(np.diff(seqs).tolist()) <= {1, 2}  # evenly spread: never two frames skipped in a row
        assert client.ask(b'{"class": "WATCH", "rate": 10}\n')["rate"] == 10
        assert len(_bursts(server, client, 160, first_us=0)) == pytest.approx(20, abs=2)  # a restarted patch


def test_clients_beyond_the_limit_are_told_and_closed(tmp_path):
    with ServerThread(tmp_path / "s.sock", max_clients=2):
        first, second = Plain(tmp_path / "s.sock"), Plain(tmp_path / "s.sock")
        assert first.line()["class"] == "VERSION" and second.line()["class"] == "VERSION"
        third = Plain(tmp_path / "s.sock")
        assert third.line()["class"] == "VERSION"  # first on every connection, this one too
        reply = third.line()
        assert reply["class"] == "ERROR" and "too many clients (2)" in reply["message"]
        assert reply["code"] == "too_many_clients"
        assert third.file.readline() == b""  # closed
        assert first.ask(b'{"class": "PING"}\n') == {"class": "PONG"}


def test_the_socket_file_is_group_only_and_removed_on_close(tmp_path):
    path = tmp_path / "run" / "s.sock"
    with ServerThread(path):
        assert path.stat().st_mode & 0o777 == 0o660
    assert not path.exists()


def test_requests_parse_strictly():
    assert parse_request(b'{"class": "X", "n": 12}') == {"class": "X", "n": 12}
    deep = b"[" * 30000 + b"]" * 30000  # nested deeper than the parser recurses, within the 64 KiB line limit
    for bad in (b'{"a": Infinity}', b'{"a": 1' + b"0" * 30 + b"}", deep):
        with pytest.raises(ValueError):
            parse_request(bad)


def test_the_socket_file_appears_only_once_it_accepts_connections(tmp_path, monkeypatch):
    # a client that waits for the file and connects at once must never be refused (it was: bind, then listen)
    path = tmp_path / "s.sock"
    seen_at_bind = []
    real_bind = socket.socket.bind

    def bind_and_probe(self, address):
        real_bind(self, address)
        if self.family == socket.AF_UNIX:
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(str(path))
                seen_at_bind.append("accepted")
            except FileNotFoundError:
                seen_at_bind.append("absent")
            except ConnectionRefusedError:
                seen_at_bind.append("refused")
            finally:
                probe.close()

    monkeypatch.setattr(socket.socket, "bind", bind_and_probe)
    with ServerThread(path):
        assert seen_at_bind == ["absent"]  # right after the bind the final path does not exist yet
        assert oct(path.stat().st_mode & 0o777) == oct(0o660)
        client = Plain(path)
        assert client.line()["class"] == "VERSION"
    assert not path.exists() and not list(tmp_path.glob(".*sock~"))


def test_the_tcp_port_accepts_once_the_socket_file_appears(tmp_path, monkeypatch):
    # apps and tests wait for the socket file and connect at once, over TCP too (a loaded run was refused:
    # the file appeared before the TCP listener started); here TCP's start is slowed to widen that window
    path = tmp_path / "s.sock"
    real_start_server = asyncio.start_server

    async def slow_start_server(*args, **kwargs):
        await asyncio.sleep(0.3)
        return await real_start_server(*args, **kwargs)

    monkeypatch.setattr(asyncio, "start_server", slow_start_server)
    server = ShapeServer(lambda client, request: None, {"class": "VERSION", "api": "test"})
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    started = asyncio.run_coroutine_threadsafe(server.start(path, tcp_port=0), loop)
    try:
        while not path.exists():
            assert not started.done() or started.exception() is None
            time.sleep(0.001)
        port = server.tcp_port()  # read the moment the file exists
        assert port is not None
        with socket.create_connection(("127.0.0.1", port), timeout=5) as tcp:
            assert json.loads(tcp.makefile("rb").readline())["class"] == "VERSION"
        started.result(5)
    finally:
        asyncio.run_coroutine_threadsafe(server.close(), loop).result(5)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)


def _publish_at_80_hz(server: ServerThread, count: int, first: int = 0) -> None:
    """`count` SHAPEs (seq first..first+count-1) published 12.5 ms apart, as the daemon's link thread does."""
    for i in range(first, first + count):
        server.call(server.server.publish_shape, encode({"class": "SHAPE", "seq": i, "degraded": False}), i * 12_500)
        time.sleep(0.0125)


def _read_until_seq(client: Plain, seq: int) -> list[dict]:
    """Every line up to and including the SHAPE numbered `seq`."""
    lines = []
    while not lines or lines[-1].get("seq") != seq:
        lines.append(client.line())
    return lines


def test_a_reader_that_pauses_gets_the_newest_shape_next_not_a_backlog(tmp_path):
    # an app that reads slowly must read recent shapes: two seconds of 80 Hz went by unread (small lines: the
    # kernel buffer held all 160, and a queue of 16 waited behind them, all old, before the newest); now only
    # what was sent while it was keeping up (MAX_UNREAD_S) waits, then the newest, saying how many were
    # conflated away
    with ServerThread(tmp_path / "s.sock") as server:
        client = Plain(tmp_path / "s.sock")
        client.line()
        assert client.ask(b'{"class": "WATCH"}\n')["class"] == "WATCH"
        _publish_at_80_hz(server, 160)  # two seconds, not read
        lines = _read_until_seq(client, 159)  # the last shape of a stream that stopped still goes out
        assert len(lines) <= 80 * MAX_UNREAD_S + 20, [m["seq"] for m in lines]
        assert lines[-1]["drops"] == 160 - len(lines) and sum(m.get("drops", 0) for m in lines) == 160 - len(lines)
        publisher = threading.Thread(target=_publish_at_80_hz, args=(server, 40, 160))
        publisher.start()  # and read as they come: keeping up again, every shape
        assert [m["seq"] for m in _read_until_seq(client, 199)] == list(range(160, 200))
        publisher.join()


def test_poll_answers_the_newest_shape_whole_or_with_its_fields(tmp_path):
    with ServerThread(tmp_path / "s.sock") as server:
        client = Plain(tmp_path / "s.sock")
        client.line()
        assert client.ask(b'{"class": "POLL", "id": 1}\n') == {"class": "POLL", "shape": None, "id": 1}
        for i in range(3):
            server.call(server.server.publish_shape, encode({"class": "SHAPE", "seq": i, "points": [[0, 0, i]]}), 0)
        assert client.ask(b'{"class": "PING"}\n') == {"class": "PONG"}  # the publishing ran before this
        shape = client.ask(b'{"class": "POLL"}\n')["shape"]
        assert shape == {"class": "SHAPE", "seq": 2, "points": [[0, 0, 2]]}
        assert client.ask(b'{"class": "POLL", "fields": ["seq"]}\n')["shape"] == {"class": "SHAPE", "seq": 2}
        reply = client.ask(b'{"class": "POLL", "fields": ["nope"]}\n')
        assert reply["class"] == "ERROR" and "POLL takes" in reply["message"]


def test_a_poll_gets_the_next_shape_when_the_newest_is_older_than_half_a_frame_period(tmp_path):
    period_us = 400_000  # a slow stream, so that this machine's scheduling cannot blur the halves of a period
    with ServerThread(tmp_path / "s.sock") as server:
        client = Plain(tmp_path / "s.sock")
        client.line()

        def publish(seq: int) -> None:
            server.call(server.server.publish_shape, encode({"class": "SHAPE", "seq": seq}), seq * period_us)

        for seq in range(4):
            publish(seq)
        assert client.ask(b'{"class": "PING"}\n') == {"class": "PONG"}  # published
        assert server.server.frame_period_s == pytest.approx(period_us / 1e6)
        time.sleep(0.6 * period_us / 1e6)  # the newest is now more than half a period old
        threading.Timer(0.1, publish, (4,)).start()  # the next frame comes within the period
        assert client.ask(b'{"class": "POLL"}\n')["shape"]["seq"] == 4  # not the stale 3: the reply waited
        time.sleep(0.6 * period_us / 1e6)
        start = time.monotonic()
        assert client.ask(b'{"class": "POLL"}\n')["shape"]["seq"] == 4  # no next frame: the newest, a period on
        assert time.monotonic() - start < 5 * period_us / 1e6  # (it does not wait for ever)
        time.sleep(STREAM_STOPPED_PERIODS * period_us / 1e6)  # the stream has stopped (an unplug)
        assert client.ask(b'{"class": "POLL", "fields": ["seq"]}\n')["shape"] == {"class": "SHAPE", "seq": 4}


def test_the_totals_count_the_clients_that_left(tmp_path):
    with ServerThread(tmp_path / "s.sock") as server:
        gone = Plain(tmp_path / "s.sock")
        gone.line()
        gone.ask(b'{"class": "WATCH"}\n')
        _publish_at_80_hz(server, 120)  # not read for 1.5 s: conflated after MAX_UNREAD_S
        gone.file.close()
        gone.sock.close()  # (the file held the descriptor open)
        stay = Plain(tmp_path / "s.sock")
        stay.line()
        assert stay.ask(b'{"class": "PING"}\n') == {"class": "PONG"}
        deadline = time.monotonic() + 5
        while server.server.clients and len(server.server.clients) > 1 and time.monotonic() < deadline:
            time.sleep(0.01)  # the gone client's session ends
        assert len(server.server.clients) == 1 and server.server.client_totals()["drops"] > 0
