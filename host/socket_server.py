"""The local socket API (host/SOCKET_API.md): newline-delimited JSON to any number of apps.

Unix domain socket (mode 0660) and optional TCP on 127.0.0.1. Every client has a bounded queue: a slow
client gets the latest shapes (older ones conflated away, counted in its drop count) and never slows the
pipeline or the other clients. Nothing a client sends can do more than earn an ERROR reply.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import os
import socket
import stat
import time
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger("shapesense.socket")
API_VERSION = "1.0"
MAX_LINE = 64 * 1024
QUEUE_SHAPES = 16  # per client
QUEUE_EVENTS = 64


def encode(obj: dict) -> bytes:
    """One protocol line."""
    return (json.dumps(obj, separators=(",", ":")) + "\n").encode()


class Client:
    """One connected app: its watch settings, its bounded queues and its sender task."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, number: int):
        self.reader, self.writer, self.number = reader, writer, number
        self.watching = False
        self.min_interval = 0.0
        self.last_sent = 0.0
        self.shapes: collections.deque[bytes] = collections.deque(maxlen=QUEUE_SHAPES)
        self.events: collections.deque[bytes] = collections.deque(maxlen=QUEUE_EVENTS)
        self.dropped = 0
        self.wakeup = asyncio.Event()
        sock = writer.get_extra_info("socket")
        self.fd = sock.fileno() if sock is not None else -1  # the connection, non-blocking (asyncio's)

    def offer_shape(self, line: bytes, now: float) -> None:
        """Queues a shape if watching and not rate-limited; a full queue drops its oldest shape."""
        if not self.watching:
            return
        if self.min_interval and now - self.last_sent < self.min_interval:
            return
        self.last_sent = now
        if self._idle():  # nothing queued, nothing unsent: straight to the socket, no task switch
            self._write_now(line)
            return
        if len(self.shapes) == self.shapes.maxlen:
            self.dropped += 1
        self.shapes.append(line)
        self.wakeup.set()

    def _write_now(self, line: bytes) -> None:
        """Sends on the socket itself (what the idle transport would do, minus its layers); the transport
        takes any unsent rest, so order and flow control stay the transport's."""
        try:
            sent = os.write(self.fd, line) if self.fd >= 0 else 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:  # the client went away: its session ends on the reader side
            return
        if sent < len(line):
            self.writer.write(line[sent:])

    def _idle(self) -> bool:
        """True when a write would go out at once: queues empty and the transport's buffer drained."""
        if self.events or self.shapes or self.wakeup.is_set():
            return False
        transport = self.writer.transport
        return not transport.is_closing() and transport.get_write_buffer_size() == 0

    def offer(self, line: bytes) -> None:
        """Queues a reply or event (kept unless 64 are already waiting)."""
        self.events.append(line)
        self.wakeup.set()

    async def sender(self) -> None:
        """Writes queued lines; waits on the socket without holding anyone else up."""
        while True:
            await self.wakeup.wait()
            self.wakeup.clear()
            while self.events or self.shapes:
                line = self.events.popleft() if self.events else self.shapes.popleft()
                self.writer.write(line)
                await self.writer.drain()


class ShapeServer:
    """Accepts clients, answers their commands through `handle_command`, fans out shapes and events."""

    def __init__(self, handle_command: Callable[[Client, dict], dict | None], version: dict):
        self.handle_command = handle_command
        self.version = version
        self.clients: set[Client] = set()
        self.servers: list[asyncio.base_events.Server] = []
        self.socket_path: Path | None = None
        self._count = 0

    async def start(self, socket_path: Path | None, tcp_port: int | None = None, tcp_host: str = "127.0.0.1") -> None:
        """Listens on the Unix socket (stale files removed) and optionally on TCP."""
        if socket_path is not None:
            socket_path = Path(socket_path)
            _clear_stale_socket(socket_path)
            socket_path.parent.mkdir(parents=True, exist_ok=True)
            server = await asyncio.start_unix_server(self._serve, path=str(socket_path), limit=MAX_LINE)
            os.chmod(socket_path, 0o660)
            self.socket_path = socket_path
            self.servers.append(server)
        if tcp_port is not None:
            self.servers.append(await asyncio.start_server(self._serve, tcp_host, tcp_port, limit=MAX_LINE))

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

    def publish_shape(self, line: bytes) -> None:
        """Fans one encoded SHAPE line out to every watching client (event-loop thread)."""
        now = time.monotonic()
        for client in self.clients:
            client.offer_shape(line, now)

    def publish_event(self, obj: dict) -> None:
        """Sends an event object to every watching client."""
        line = encode(obj)
        for client in self.clients:
            if client.watching:
                client.offer(line)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One client's session: VERSION, then commands until it goes away."""
        self._count += 1
        client = Client(reader, writer, self._count)
        self.clients.add(client)
        sender = asyncio.create_task(client.sender())
        client.offer(encode(self.version))
        try:
            while True:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.LimitOverrunError:
                    client.offer(encode(error("line longer than 64 KiB; discarded")))
                    await _discard_line(reader)
                    continue
                except asyncio.IncompleteReadError:
                    break
                if line.strip():
                    client.offer(encode(self._dispatch(client, line)))
        except (ConnectionError, OSError):
            pass
        finally:
            self.clients.discard(client)
            sender.cancel()
            with contextlib.suppress(BaseException):
                await sender
            writer.close()

    def _dispatch(self, client: Client, line: bytes) -> dict:
        """Parses one line and runs its command; any problem becomes an ERROR object."""
        try:
            request = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return error(f"malformed JSON: {exc}")
        if not isinstance(request, dict) or not isinstance(request.get("class"), str):
            return error('every request is a JSON object with a "class"')
        try:
            reply = self.handle_command(client, request)
        except Exception as exc:  # a bug in one command must not take the daemon down
            log.exception("command %s failed", request.get("class"))
            return error(f"{request['class']} failed: {exc}")
        return reply if reply is not None else error(f"unknown command {request['class']!r}")


def error(message: str) -> dict:
    """An ERROR object."""
    return {"class": "ERROR", "message": message}


async def _discard_line(reader: asyncio.StreamReader) -> None:
    """Skips the rest of an oversize line."""
    while True:
        try:
            await reader.readuntil(b"\n")
            return
        except asyncio.LimitOverrunError as exc:
            await reader.readexactly(exc.consumed)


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
