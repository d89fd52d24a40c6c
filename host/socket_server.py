"""The local socket API (host/SOCKET_API.md): newline-delimited JSON to any number of apps.

Unix domain socket (mode 0660) and optional TCP on 127.0.0.1. Each connection is a session
(host/socket_session.py: fresh shapes by conflation, replies never dropped, a request budget); a slow
client never slows the pipeline or the other clients. The request loop yields after every line, so one
client's burst cannot hold up the others, and each client has a budget of requests per second (a token
bucket: beyond it the next line is read later, never discarded). Nothing a client sends can do more
than earn an ERROR reply: JSON in is strict (no NaN or Infinity, bounded integers and depth) and so is
JSON out.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import pwd
import socket
import stat
import struct
import time
from collections.abc import Callable
from pathlib import Path

from shapesense.host.messages import SHAPE_FIELDS
from shapesense.host.socket_json import encode, error, parse_request
from shapesense.host.socket_session import REQUEST_RATE, Client, compact_shape, fields_valid

log = logging.getLogger("shapesense.socket")
API_VERSION = "1.9"
MAX_LINE = 64 * 1024
SOCKET_MODE = 0o660  # the Unix socket: the daemon's user and group (SOCKET_API.md, "Who may do what")
MAX_CLIENTS = 256
IDLE_TIMEOUT_S = 300.0  # a client that neither watches nor asks is closed after this long
MAX_ID_CHARS = 64
SEND_BUFFER_BYTES = 16 * 1024  # Linux doubles it: about 27 whole SHAPE lines in the kernel at most
POLL_FRESH_PERIODS = 0.5  # a POLL whose newest shape is older than this (frame periods) gets the next one
STREAM_STOPPED_PERIODS = 3.0  # no shape for this long: the stream has stopped, a POLL gets the newest at once


class ShapeServer:
    """Accepts clients, answers WATCH itself and the other commands through `handle_command`, fans out shapes
    and events to the watching clients."""

    def __init__(
        self,
        handle_command: Callable[[Client, dict], dict | None],
        version: dict,
        max_clients: int = MAX_CLIENTS,
        idle_timeout_s: float = IDLE_TIMEOUT_S,
        tcp_control: bool = False,
        request_rate: float = REQUEST_RATE,
        on_watch: Callable[[], list[dict]] | None = None,
    ):
        """on_watch: the events a client hears right after its WATCH reply (the daemon's device state)."""
        self.handle_command = handle_command
        self.on_watch = on_watch
        self.request_rate = request_rate
        self.version = version
        self.max_clients, self.idle_timeout_s, self.tcp_control = max_clients, idle_timeout_s, tcp_control
        self.clients: set[Client] = set()
        self.servers: list[asyncio.base_events.Server] = []
        self.socket_path: Path | None = None
        self._count = 0
        self.streams: dict[object, ShapeStream] = {}  # per patch (the daemon's source of its shapes)
        self._newest: ShapeStream | None = None  # the stream that published last
        self.departed = {"drops": 0, "event_drops": 0, "request_waits": 0}  # of clients gone

    def client_totals(self) -> dict[str, int]:
        """Shapes conflated away, events not queued and requests that waited, over every client since start."""
        totals = dict(self.departed)
        for c in self.clients:
            totals["drops"] += c.dropped
            totals["event_drops"] += c.events_dropped
            totals["request_waits"] += c.budget.waits
        return totals

    async def start(self, socket_path: Path | None, tcp_port: int | None = None, tcp_host: str = "127.0.0.1") -> None:
        """Listens optionally on TCP, then on the Unix socket (stale files removed): its file appears last, once
        every listener accepts, so an app (or a test) that waits for the file finds the TCP port open too."""
        if tcp_port is not None:
            self.servers.append(await asyncio.start_server(self._serve, tcp_host, tcp_port, limit=MAX_LINE))
        if socket_path is not None:
            socket_path = Path(socket_path)
            _clear_stale_socket(socket_path)
            socket_path.parent.mkdir(parents=True, exist_ok=True)
            sock = _listening_unix_socket(socket_path)
            server = await asyncio.start_unix_server(self._serve, sock=sock, limit=MAX_LINE)
            self.socket_path = socket_path
            self.servers.append(server)

    def tcp_port(self) -> int | None:
        """The bound TCP port (useful with port 0)."""
        for server in self.servers:
            for sock in server.sockets:
                if sock.family in (socket.AF_INET, socket.AF_INET6):
                    return sock.getsockname()[1]
        return None

    async def close(self) -> None:
        """Stops listening, disconnects clients and removes the socket file."""
        for server in self.servers:
            server.close()
        for client in list(self.clients):
            client.reader.feed_eof()  # ends its session normally rather than by cancellation
        for _ in range(50):
            if not self.clients:
                break
            await asyncio.sleep(0.01)
        for server in self.servers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 1.0)
        if self.socket_path is not None:
            self.socket_path.unlink(missing_ok=True)

    @property
    def latest(self) -> bytes | None:
        """The newest SHAPE line published, of any patch."""
        return None if self._newest is None else self._newest.latest

    @property
    def frame_period_s(self) -> float | None:
        """The frame period of the stream that published last, smoothed."""
        return None if self._newest is None else self._newest.frame_period_s

    def publish_shape(self, line: bytes, frame_time_us: int, source: object = None, patch_id: str = "") -> None:
        """Fans one encoded SHAPE line of one patch (`source`, its id `patch_id`), of the frame taken at
        `frame_time_us` on the patch's clock, out to every client watching it (event-loop thread)."""
        stream = self.streams.get(source)
        if stream is None:
            stream = self.streams[source] = ShapeStream()
        stream.publish(line, frame_time_us, patch_id)
        self._newest = stream
        for client in self.clients:
            client.offer_shape(line, frame_time_us, source, patch_id)

    def publish_event(self, obj: dict, skip: set | frozenset = frozenset()) -> None:
        """Sends an event object to every watching client (but those in `skip`)."""
        line = encode(obj)
        for client in self.clients:
            if client.watching and client not in skip:
                client.offer_event(line)

    def forget(self, source: object) -> None:
        """Drops a patch that is no longer served: its newest shape for POLL and every client's pending one."""
        stream = self.streams.pop(source, None)
        if stream is not None and stream is self._newest:
            self._newest = max(self.streams.values(), key=lambda st: st.published_at, default=None)
        for client in self.clients:
            client.slots.pop(source, None)

    def _polled(self, patch: object) -> ShapeStream | None:
        """The stream a POLL asks for: the named patch's, else the one that published last."""
        if not isinstance(patch, str):
            return self._newest
        return next((st for st in self.streams.values() if st.patch_id == patch), None)

    async def fresh_for_poll(self, patch: object = None) -> None:
        """Waits until the polled stream's newest shape is at most POLL_FRESH_PERIODS frame periods old: when
        it is older, the next one is due within the rest of the period, so a POLL is answered with that (at
        most a period later); at once before the first shape and when the stream has stopped
        (STREAM_STOPPED_PERIODS without a shape)."""
        stream = self._polled(patch)
        if stream is not None:
            await stream.fresh()

    def poll(self, request: dict) -> dict:
        """A POLL request: the newest shape (of the patch named by `patch`, else of any; all its fields, or
        those of `fields`), null before the first."""
        fields, patch = request.get("fields"), request.get("patch")
        if not fields_valid(fields) or not (patch is None or isinstance(patch, str)):
            return error(
                "bad_arguments",
                f'POLL takes an optional "fields" list from {", ".join(SHAPE_FIELDS)} and an optional "patch" id',
            )
        stream = self._polled(patch)
        if stream is None or stream.latest is None:
            return {"class": "POLL", "shape": None}
        line = stream.latest if fields is None else compact_shape(stream.latest, tuple(fields))
        return {"class": "POLL", "shape": json.loads(line)}

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One client's session: VERSION, then commands until it goes away."""
        self._count += 1
        if len(self.clients) >= self.max_clients:
            log.warning("refused client %d: %d clients already connected", self._count, len(self.clients))
            with contextlib.suppress(Exception):
                refused = error("too_many_clients", f"too many clients ({self.max_clients}); try again later")
                writer.write(encode(self.version) + encode(refused))  # VERSION first, on every connection
                await asyncio.wait_for(writer.drain(), 1.0)
            writer.close()
            return
        client = Client(reader, writer, self._count, may_control(writer, self.tcp_control), self.request_rate)
        sock = writer.get_extra_info("socket")
        if sock is not None:  # a small kernel buffer: a client that stopped reading resumes with recent shapes
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        writer.transport.set_write_buffer_limits(high=SEND_BUFFER_BYTES)  # drain() waits: queue, not buffer
        self.clients.add(client)
        sender = asyncio.create_task(client.sender())
        client.offer(encode(self.version))
        try:
            while True:
                try:
                    await client.wait_for_room(self.idle_timeout_s)
                except TimeoutError:
                    log.warning("client %d read no reply for %g s; closing", client.number, self.idle_timeout_s)
                    break
                try:
                    timeout = None if client.watching else self.idle_timeout_s
                    line = await asyncio.wait_for(reader.readuntil(b"\n"), timeout)
                except TimeoutError:
                    client.offer(encode(error("idle", f"idle for {self.idle_timeout_s:g} s without WATCH; closing")))
                    await asyncio.sleep(0.05)
                    break
                except asyncio.LimitOverrunError:
                    client.offer(encode(error("too_long", "line longer than 64 KiB; discarded")))
                    await _discard_line(reader)
                    continue
                except asyncio.IncompleteReadError:
                    break
                if line.strip():
                    await asyncio.sleep(client.budget.wait())  # beyond its budget, a client's next line waits
                    if b'"POLL"' in line:  # (a hint: the request is parsed below) its shape is to be fresh
                        await self.fresh_for_poll(_patch_named(line))
                    reply = self._dispatch(client, line)
                    client.offer(encode(reply))
                    if reply["class"] == "WATCH" and reply["enable"] and self.on_watch is not None:
                        for event in self.on_watch():
                            client.offer(encode(event))
                await asyncio.sleep(0)  # one line per turn: a burst from one client never holds up the rest
        except (ConnectionError, OSError):
            pass
        except Exception:  # a bug in one session ends that session, never the daemon
            log.exception("client %d session failed", client.number)
        finally:
            self.clients.discard(client)
            self.departed["drops"] += client.dropped
            self.departed["event_drops"] += client.events_dropped
            self.departed["request_waits"] += client.budget.waits
            sender.cancel()
            with contextlib.suppress(BaseException):
                await sender
            writer.close()

    def _dispatch(self, client: Client, line: bytes) -> dict:
        """Parses one line and runs its command; any problem becomes an ERROR object."""
        try:
            request = parse_request(line)
        except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError and RequestError are ValueErrors
            return error("malformed", f"malformed JSON: {str(exc)[:200]}")
        if not isinstance(request, dict) or not isinstance(request.get("class"), str):
            return error("malformed", 'every request is a JSON object with a "class"')
        request_id = request.get("id")
        if request_id is not None and not (
            (isinstance(request_id, str) and len(request_id) <= MAX_ID_CHARS)
            or (isinstance(request_id, int) and not isinstance(request_id, bool))
        ):
            return error("malformed", f'"id" is a string of at most {MAX_ID_CHARS} characters or an integer')
        try:
            if request["class"] == "WATCH":
                reply = client.watch(request)
            elif request["class"] == "POLL":
                reply = self.poll(request)
            elif request["class"] == "VERSION":  # what the connection began with, again
                reply = dict(self.version)
            else:
                reply = self.handle_command(client, request)
        except Exception as exc:  # a bug in one command must not take the daemon down
            log.exception("command %s failed", request.get("class"))
            reply = error("failed", f"{request['class'][:40]} failed: {exc}")
        if reply is None:
            reply = error("unknown_class", f"unknown command {request['class'][:40]!r}")
        return reply if request_id is None else {**reply, "id": request_id}


class ShapeStream:
    """One patch's newest shape and its frame period (POLL, and POLL's freshness)."""

    def __init__(self):
        self.latest: bytes | None = None  # the newest SHAPE line published
        self.patch_id = ""
        self.published_at = 0.0  # monotonic time it was published
        self.frame_us: int | None = None  # its frame's time on the patch's clock
        self.frame_period_s: float | None = None  # the stream's frame period, smoothed
        self.next_shape: asyncio.Future | None = None  # set when the next shape is published (waiting POLLs)

    def publish(self, line: bytes, frame_time_us: int, patch_id: str) -> None:
        """A new shape of this patch, of the frame taken at `frame_time_us` on its clock."""
        self.latest, self.published_at, self.patch_id = line, time.monotonic(), patch_id
        if self.frame_us is not None:
            step_s = ((frame_time_us - self.frame_us) % 2**32) / 1e6  # the patch's µs clock wraps at 32 bits
            if 0 < step_s < 1.0:
                self.frame_period_s = (
                    step_s if self.frame_period_s is None else 0.9 * self.frame_period_s + 0.1 * step_s
                )
        self.frame_us = frame_time_us
        if self.next_shape is not None:
            self.next_shape.set_result(None)
            self.next_shape = None

    async def fresh(self) -> None:
        """Returns once the newest shape is fresh enough for a POLL (see ShapeServer.fresh_for_poll)."""
        period = self.frame_period_s
        if self.latest is None or period is None:
            return
        age = time.monotonic() - self.published_at
        if age <= POLL_FRESH_PERIODS * period or age > STREAM_STOPPED_PERIODS * period:
            return
        if self.next_shape is None:
            self.next_shape = asyncio.get_running_loop().create_future()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(self.next_shape), period)


def _patch_named(line: bytes) -> object:
    """The `patch` a POLL line names (None when it names none or is not JSON: parsed properly later)."""
    try:
        request = json.loads(line)
    except ValueError:
        return None
    return request.get("patch") if isinstance(request, dict) else None


def may_control(writer: asyncio.StreamWriter, tcp_control: bool) -> bool:
    """Whether a connection may change state: a Unix-socket peer that is root, the daemon's own user or in
    the daemon's group (SO_PEERCRED), or a TCP peer when the daemon runs with --tcp-control."""
    sock = writer.get_extra_info("socket")
    if sock is None or sock.family != socket.AF_UNIX:
        return tcp_control
    try:
        _, uid, gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, 12))
    except OSError:
        return False
    if uid in (0, os.getuid()) or gid == os.getgid():
        return True
    try:
        user = pwd.getpwuid(uid)
    except KeyError:
        return False
    return os.getgid() in os.getgrouplist(user.pw_name, user.pw_gid)


async def _discard_line(reader: asyncio.StreamReader) -> None:
    """Skips the rest of an oversize line."""
    while True:
        try:
            await reader.readuntil(b"\n")
            return
        except asyncio.LimitOverrunError as exc:
            await reader.readexactly(exc.consumed)


def _listening_unix_socket(path: Path) -> socket.socket:
    """A Unix socket listening at `path` (mode 0660) that appears there only once it accepts connections.

    Bound and listening under a staging name in the same folder, then renamed into place: a client that
    waits for the file and connects at once (as apps and the tests do) never meets a bound socket that
    is not listening yet (ECONNREFUSED).
    """
    staging = path.with_name(f".{os.getpid()}.sock~")
    if len(os.fsencode(staging)) >= 108 or len(os.fsencode(path)) >= 108:
        raise OSError(f"socket path {path} is too long for a Unix socket (at most 107 bytes with its staging name)")
    staging.unlink(missing_ok=True)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(str(staging))
        os.chmod(staging, SOCKET_MODE)
        sock.listen(MAX_CLIENTS)
        os.replace(staging, path)
    except BaseException:
        sock.close()
        staging.unlink(missing_ok=True)
        raise
    sock.setblocking(False)
    return sock


def _clear_stale_socket(path: Path) -> None:
    """Removes a socket file left by a dead daemon; refuses to steal a live one's."""
    if not path.exists() and not path.is_symlink():
        return
    if not stat.S_ISSOCK(path.lstat().st_mode):
        raise OSError(f"{path} exists and is not a socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except (ConnectionRefusedError, FileNotFoundError):
        path.unlink(missing_ok=True)
        return
    finally:
        probe.close()
    raise OSError(f"another daemon is serving {path}")
