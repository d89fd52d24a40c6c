"""Client library for the daemon's socket API (host/SOCKET_API.md): blocking and asyncio, with reconnect.

with ShapeClient("/run/user/1000/shapesense/shapesense.sock") as client:
    for message in client.watch():
        if message["class"] == "SHAPE":
            print(message["points"][0])
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path


def _address(target: str | Path) -> tuple[int, object]:
    """(family, address) of 'host:port' (TCP) or a socket path."""
    text = str(target)
    if ":" in text and not text.startswith("/") and text.rsplit(":", 1)[1].isdigit():
        host, port = text.rsplit(":", 1)
        return socket.AF_INET, (host, int(port))
    return socket.AF_UNIX, text


class ShapeClient:
    """A blocking client; `watch()` yields every object the daemon sends, reconnecting when it goes away."""

    def __init__(self, target: str | Path, reconnect: bool = True, timeout: float | None = 5.0):
        self.family, self.address = _address(target)
        self.reconnect, self.timeout = reconnect, timeout
        self.sock: socket.socket | None = None
        self._buffer = b""
        self.version: dict | None = None

    def connect(self) -> dict:
        """Connects and returns the VERSION object."""
        self.close()
        self.sock = socket.socket(self.family, socket.SOCK_STREAM)
        self.sock.settimeout(self.timeout)
        self.sock.connect(self.address)
        self._buffer = b""
        self.version = self.receive()
        return self.version

    def send(self, request: dict) -> None:
        """Sends one command object."""
        if self.sock is None:
            self.connect()
        self.sock.sendall((json.dumps(request) + "\n").encode())

    def receive(self) -> dict:
        """The next object from the daemon (ConnectionError when it closed the connection)."""
        while b"\n" not in self._buffer:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the daemon closed the connection")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def request(self, request: dict, reply_class: str | None = None) -> dict:
        """Sends a command and returns its reply (skipping shapes and events in between)."""
        self.send(request)
        wanted = {reply_class or request["class"], "ERROR"}
        while True:
            message = self.receive()
            if message.get("class") in wanted:
                return message

    def watch(self, rate: float | None = None) -> Iterator[dict]:
        """Starts watching and yields every object (SHAPE, DEVICE, MODEL, ...); reconnects with backoff."""
        backoff = 0.1
        while True:
            try:
                if self.sock is None:
                    self.connect()
                self.send({"class": "WATCH", "enable": True, **({"rate": rate} if rate else {})})
                backoff = 0.1
                while True:
                    yield self.receive()
            except (ConnectionError, OSError):
                self.close()
                if not self.reconnect:
                    raise
                time.sleep(backoff)
                backoff = min(backoff * 2, 2.0)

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
    """The asyncio client: `async for message in client.watch()`."""

    def __init__(self, target: str | Path, reconnect: bool = True):
        self.family, self.address = _address(target)
        self.reconnect = reconnect
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def connect(self) -> dict:
        """Connects and returns the VERSION object."""
        if self.family == socket.AF_UNIX:
            self.reader, self.writer = await asyncio.open_unix_connection(self.address, limit=1 << 20)
        else:
            self.reader, self.writer = await asyncio.open_connection(*self.address, limit=1 << 20)
        return await self.receive()

    async def send(self, request: dict) -> None:
        """Sends one command object."""
        self.writer.write((json.dumps(request) + "\n").encode())
        await self.writer.drain()

    async def receive(self) -> dict:
        """The next object."""
        line = await self.reader.readline()
        if not line:
            raise ConnectionError("the daemon closed the connection")
        return json.loads(line)

    async def watch(self, rate: float | None = None) -> AsyncIterator[dict]:
        """Yields every object after WATCH; reconnects with backoff."""
        backoff = 0.1
        while True:
            try:
                if self.reader is None:
                    await self.connect()
                await self.send({"class": "WATCH", "enable": True, **({"rate": rate} if rate else {})})
                backoff = 0.1
                while True:
                    yield await self.receive()
            except (ConnectionError, OSError):
                await self.close()
                if not self.reconnect:
                    raise
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2, 2.0)

    async def close(self) -> None:
        """Closes the connection."""
        if self.writer is not None:
            self.writer.close()
            try:
                await self.writer.wait_closed()
            except (ConnectionError, OSError):
                pass
        self.reader = self.writer = None
