"""Client library for the daemon's socket API (host/SOCKET_API.md): blocking and asyncio, at parity.

Every stream:
    with ShapeClient("/run/user/1000/shapesense/shapesense.sock") as client:
        for message in client.watch(rate=20, fields=["seq", "points"]):
            ...
The newest shape at your own pace (the library drains the socket, you never read a backlog):
    with ShapeClient(path) as client:
        client.start()
        shape = client.latest(wait_s=0.1)   # or client.poll(): the daemon's newest, on request
asyncio: the same names, awaited (`AsyncShapeClient`); its `latest()` reads a background task's newest.
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import json
import select
import socket
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

from shapesense.host.errors import ShapeSenseError
from shapesense.host.socket_session import MAX_UNREAD_S

MAX_EVENTS = 256  # events (DEVICE, MODEL, TARE, ...) kept for `events()` while reading for `latest()`


class DaemonUnavailableError(ShapeSenseError, ConnectionError):
    """No daemon answers at the address (not started, another socket, or gone)."""


def _address(target: str | Path) -> tuple[int, object]:
    """(family, address) of 'host:port' (TCP) or a socket path."""
    text = str(target)
    if ":" in text and not text.startswith("/") and text.rsplit(":", 1)[1].isdigit():
        host, port = text.rsplit(":", 1)
        return socket.AF_INET, (host, int(port))
    return socket.AF_UNIX, text


def _unavailable(target: object, exc: OSError) -> DaemonUnavailableError:
    reason = exc.strerror or exc
    return DaemonUnavailableError(f"no ShapeSense daemon at {target} ({reason}): is `shapesense run` running?")


_ids = itertools.count(1)


def _next_id() -> str:
    """A request id of this library's own (an app's ids are integers or its own strings)."""
    return f"shapesense-client-{next(_ids)}"


def _watch_request(rate: float | None, fields: list[str] | None, patches: list[str] | None = None) -> dict:
    request: dict = {"class": "WATCH", "enable": True}
    if rate:
        request["rate"] = rate
    if fields:
        request["fields"] = list(fields)
    if patches is not None:
        request["patches"] = list(patches)
    return request


class _Newest:
    """What a latest-value reader keeps: the newest SHAPE, and the other messages in order."""

    def __init__(self):
        self.shape: dict | None = None
        self.events: collections.deque[dict] = collections.deque(maxlen=MAX_EVENTS)

    def take(self, message: dict) -> None:
        if message.get("class") == "SHAPE":
            self.shape = message
        else:
            self.events.append(message)


class ShapeClient:
    """A blocking client: `request()`, `watch()` (every message, reconnecting), `start()` + `latest()`, `poll()`."""

    def __init__(self, target: str | Path, reconnect: bool = True, timeout: float | None = 5.0, wait_s: float = 0.0):
        """wait_s: how long `connect()` waits for a daemon that is not there yet (0: DaemonUnavailableError at once)."""
        self.target = target
        self.family, self.address = _address(target)
        self.reconnect, self.timeout, self.wait_s = reconnect, timeout, wait_s
        self.sock: socket.socket | None = None
        self._buffer = b""
        self.version: dict | None = None
        self._watching: dict | None = None  # the WATCH sent, sent again after a reconnect
        self._newest = _Newest()
        self._drained_at = time.monotonic()  # when `latest()` last read the socket empty

    def connect(self) -> dict:
        """Connects (waiting up to wait_s for the daemon) and returns its VERSION object."""
        self.close()
        deadline = time.monotonic() + self.wait_s
        while True:
            sock = socket.socket(self.family, socket.SOCK_STREAM)
            sock.settimeout(self.timeout)
            try:
                sock.connect(self.address)
                break
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                sock.close()
                if time.monotonic() >= deadline:
                    raise _unavailable(self.target, exc) from None
                time.sleep(0.1)
        self.sock, self._buffer = sock, b""
        self.version = self.receive()
        if self._watching is not None:
            self.send(self._watching)
        return self.version

    def send(self, request: dict) -> None:
        """Sends one command object."""
        if self.sock is None:
            self.connect()
        self.sock.sendall((json.dumps(request) + "\n").encode())

    def receive(self) -> dict:
        """The next object from the daemon (ConnectionError when it closed the connection)."""
        while b"\n" not in self._buffer:
            self._fill()
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def _fill(self) -> None:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise ConnectionError("the daemon closed the connection")
        self._buffer += chunk

    def request(self, request: dict) -> dict:
        """Sends a command and returns its reply, matched by `id` (one is added, and taken off the reply, when
        the request has none); shapes and events on the way are kept for `latest()` and `events()`."""
        own = "id" in request
        request_id = request["id"] if own else _next_id()
        self.send({**request, "id": request_id})
        while (reply := self.receive()).get("id") != request_id:
            self._newest.take(reply)
        return reply if own else {k: v for k, v in reply.items() if k != "id"}

    def watch(
        self, rate: float | None = None, fields: list[str] | None = None, patches: list[str] | None = None
    ) -> Iterator[dict]:
        """Starts watching (every patch's shapes, or those of `patches`) and yields every object (SHAPE, DEVICE,
        MODEL, ...); reconnects with backoff."""
        self._watching = _watch_request(rate, fields, patches)
        backoff = 0.1
        while True:
            try:
                if self.sock is None:
                    self.connect()  # sends the WATCH again
                else:
                    self.send(self._watching)
                backoff = 0.1
                while True:
                    yield self.receive()
            except (ConnectionError, OSError):
                self.close()
                if not self.reconnect:
                    raise
                time.sleep(backoff)
                backoff = min(backoff * 2, 2.0)

    def start(
        self, rate: float | None = None, fields: list[str] | None = None, patches: list[str] | None = None
    ) -> dict:
        """Starts watching for `latest()` (with several patches, name one in `patches`) and returns the WATCH
        reply."""
        self._watching = _watch_request(rate, fields, patches)
        return self.request(self._watching)

    def latest(self, wait_s: float = 0.0) -> dict | None:
        """The newest SHAPE (after `start()`): reads everything waiting on the socket, keeps the newest shape
        and the other messages (`events()`); waits up to wait_s for a new shape when none waits. Called less
        often than every MAX_UNREAD_S, what waited was sent when the app last read: then it asks the daemon
        (POLL) for its newest. Reconnects (and watches again) when the daemon went away, if reconnecting."""
        seen, away_s = self._newest.shape, time.monotonic() - self._drained_at
        try:
            if self.sock is None:
                self.connect()
            deadline = time.monotonic() + wait_s
            while True:
                while b"\n" in self._buffer:
                    line, self._buffer = self._buffer.split(b"\n", 1)
                    self._newest.take(json.loads(line))
                fresh = self._newest.shape is not seen
                timeout = 0.0 if fresh else max(0.0, deadline - time.monotonic())
                if not select.select([self.sock], [], [], timeout)[0]:
                    break
                self._fill()
            self._drained_at = time.monotonic()
            if away_s > MAX_UNREAD_S and self._newest.shape is not None:
                watching = self._watching or {}
                patches = watching.get("patches") or [None]
                polled = self.poll(fields=watching.get("fields"), patch=patches[0] if len(patches) == 1 else None)
                if polled is not None:
                    self._newest.shape = polled
        except (ConnectionError, OSError):
            self.close()
            if not self.reconnect:
                raise
        return self._newest.shape

    def events(self) -> list[dict]:
        """The non-SHAPE messages `latest()` and `request()` read on the way, oldest first (then forgotten)."""
        taken = list(self._newest.events)
        self._newest.events.clear()
        return taken

    def poll(self, fields: list[str] | None = None, patch: str | None = None) -> dict | None:
        """The daemon's newest shape (of the patch id `patch`, else of any), on request (POLL); None before its
        first."""
        request = {"class": "POLL", **({"fields": list(fields)} if fields else {})}
        return self.request({**request, **({"patch": patch} if patch is not None else {})}).get("shape")

    def close(self) -> None:
        """Closes the connection."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def __enter__(self) -> ShapeClient:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AsyncShapeClient:
    """The asyncio client: `request()`, `async for m in watch()`, `start()` + `latest()`, `poll()`."""

    def __init__(self, target: str | Path, reconnect: bool = True, wait_s: float = 0.0):
        """wait_s: how long `connect()` waits for a daemon that is not there yet (0: DaemonUnavailableError at once)."""
        self.target = target
        self.family, self.address = _address(target)
        self.reconnect, self.wait_s = reconnect, wait_s
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None
        self.version: dict | None = None
        self._watching: dict | None = None
        self._newest = _Newest()
        self._task: asyncio.Task | None = None
        self._futures: dict[object, asyncio.Future] = {}  # request id -> its reply, while the reader task reads

    async def connect(self) -> dict:
        """Connects (waiting up to wait_s for the daemon) and returns its VERSION object."""
        deadline = time.monotonic() + self.wait_s
        while True:
            try:
                if self.family == socket.AF_UNIX:
                    self.reader, self.writer = await asyncio.open_unix_connection(self.address, limit=1 << 20)
                else:
                    self.reader, self.writer = await asyncio.open_connection(*self.address, limit=1 << 20)
                break
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                if time.monotonic() >= deadline:
                    raise _unavailable(self.target, exc) from None
                await asyncio.sleep(0.1)
        self.version = await self._read()
        if self._watching is not None:
            await self.send(self._watching)
        return self.version

    async def send(self, request: dict) -> None:
        """Sends one command object."""
        if self.writer is None:
            await self.connect()
        self.writer.write((json.dumps(request) + "\n").encode())
        await self.writer.drain()

    async def _read(self) -> dict:
        line = await self.reader.readline()
        if not line:
            raise ConnectionError("the daemon closed the connection")
        return json.loads(line)

    async def receive(self) -> dict:
        """The next object (not while `start()`'s reader task reads them)."""
        return await self._read()

    async def request(self, request: dict) -> dict:
        """Sends a command and returns its reply, matched by `id` (one is added, and taken off the reply, when
        the request has none); shapes and events on the way are kept for `latest()` and `events()`."""
        own = "id" in request
        request_id = request["id"] if own else _next_id()
        if self._task is not None:  # the reader task reads: it hands this reply over
            reply_future = asyncio.get_running_loop().create_future()
            self._futures[request_id] = reply_future
            await self.send({**request, "id": request_id})
            reply = await reply_future
        else:
            await self.send({**request, "id": request_id})
            while (reply := await self._read()).get("id") != request_id:
                self._newest.take(reply)
        return reply if own else {k: v for k, v in reply.items() if k != "id"}

    async def watch(
        self, rate: float | None = None, fields: list[str] | None = None, patches: list[str] | None = None
    ) -> AsyncIterator[dict]:
        """Yields every object after WATCH (every patch's shapes, or those of `patches`); reconnects with backoff."""
        self._watching = _watch_request(rate, fields, patches)
        backoff = 0.1
        while True:
            try:
                if self.reader is None:
                    await self.connect()  # sends the WATCH again
                else:
                    await self.send(self._watching)
                backoff = 0.1
                while True:
                    yield await self._read()
            except (ConnectionError, OSError):
                await self._drop()
                if not self.reconnect:
                    raise
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, 2.0)

    async def start(
        self, rate: float | None = None, fields: list[str] | None = None, patches: list[str] | None = None
    ) -> dict:
        """Starts watching (with several patches, name one in `patches`) and a reader task that keeps the newest
        shape for `latest()`; the WATCH reply."""
        if self.reader is None:
            await self.connect()
        self._watching = _watch_request(rate, fields, patches)
        self._task = asyncio.create_task(self._keep_newest())
        return await self.request(self._watching)

    async def _keep_newest(self) -> None:
        """Reads everything as it comes: SHAPEs into `latest()`, replies to `request()`, events to `events()`."""
        backoff = 0.1
        while True:
            try:
                message = await self._read()
                backoff = 0.1
            except (ConnectionError, OSError):
                await self._drop()
                if not self.reconnect:
                    return
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, 2.0)
                try:
                    await self.connect()  # sends the WATCH again
                except (ConnectionError, OSError):
                    pass
                continue
            waiting = self._futures.pop(message.get("id"), None) if "id" in message else None
            if waiting is not None and not waiting.done():
                waiting.set_result(message)
            else:
                self._newest.take(message)

    def latest(self) -> dict | None:
        """The newest SHAPE the reader task received (after `start()`)."""
        return self._newest.shape

    def events(self) -> list[dict]:
        """The non-SHAPE messages received on the way, oldest first (then forgotten)."""
        taken = list(self._newest.events)
        self._newest.events.clear()
        return taken

    async def poll(self, fields: list[str] | None = None) -> dict | None:
        """The daemon's newest shape, on request (POLL); None before its first."""
        reply = await self.request({"class": "POLL", **({"fields": list(fields)} if fields else {})})
        return reply.get("shape")

    async def _drop(self) -> None:
        """Ends the connection; a request still waiting for its reply gets ConnectionError, never a hang."""
        for waiting in self._futures.values():
            if not waiting.done():
                waiting.set_exception(ConnectionError("the daemon connection ended before the reply"))
        self._futures.clear()
        if self.writer is not None:
            self.writer.close()
            try:
                await self.writer.wait_closed()
            except (ConnectionError, OSError):
                pass
        self.reader = self.writer = None

    async def close(self) -> None:
        """Stops the reader task and closes the connection."""
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
            self._task = None
        await self._drop()

    async def __aenter__(self) -> AsyncShapeClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()
