"""The live 3-D view's web server: an ordinary client of the daemon, pushing its messages to browsers.

One connection to the daemon's socket (host/SOCKET_API.md) with WATCH on; every SHAPE line is forwarded
to each open page over a WebSocket as the daemon wrote it (no re-encoding: the cheapest path), with INFO
and STATS asked for every second and forwarded too, and DEVICE/MODEL events. When the daemon goes away the
pages get a VIEW message saying so and the server reconnects every 0.5 s; a page whose WebSocket drops
reconnects by itself (view/static/view.js). A page's read-only requests (FORWARDED) go on to the daemon and
their replies come back to that page. It never touches the serial port. A page that reads too slowly
loses the oldest shapes, never the newest, and is told how many (VIEW `dropped`).
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import time
from pathlib import Path

from aiohttp import WSMsgType, web
from shapesense.host import point_grid
from shapesense.host.errors import ShapeSenseError

STATIC = Path(__file__).resolve().parent / "static"
GRID = {  # the feature points' numbering (host/point_grid.py), which the page reads from /grid
    "columns": point_grid.COLUMNS,
    "rows": point_grid.ROWS,
    "spacing_mm": point_grid.SPACING_MM,
    "origin": point_grid.ORIGIN,
}
VENDOR_FILES = ("three.module.js", "three.core.js", "OrbitControls.js", "CSS2DRenderer.js", "LICENSE")
POLL_S = 1.0  # INFO and STATS this often
RECONNECT_S = 0.5
PAGE_QUEUE = 64  # messages waiting for one page before the oldest are dropped
log = logging.getLogger("shapesense.view")


class AssetsMissingError(ShapeSenseError, RuntimeError):
    """three.js is not bundled (view/static/vendor): `make setup` (tools/build_view.sh) builds it."""


def check_assets() -> None:
    """Raises AssetsMissingError unless the bundled three.js files are there."""
    missing = [f for f in VENDOR_FILES if not (STATIC / "vendor" / f).exists()]
    if missing:
        raise AssetsMissingError(
            f"the page's three.js files are missing from {STATIC / 'vendor'} ({', '.join(missing)}): "
            "run `make setup` (or tools/build_view.sh) to bundle them"
        )


class Page:
    """One open page: a bounded queue of messages and the task that sends them."""

    def __init__(self, ws: web.WebSocketResponse):
        self.ws = ws
        self.queue: collections.deque[str] = collections.deque()
        self.ready = asyncio.Event()
        self.dropped = 0

    def push(self, text: str) -> None:
        """Queues a message; when the page lags, the oldest goes."""
        if len(self.queue) >= PAGE_QUEUE:
            self.queue.popleft()
            self.dropped += 1
        self.queue.append(text)
        self.ready.set()

    async def send_loop(self) -> None:
        """Sends queued messages until the page closes."""
        try:
            while not self.ws.closed:
                await self.ready.wait()
                self.ready.clear()
                while self.queue and not self.ws.closed:
                    await self.ws.send_str(self.queue.popleft())
        except (ConnectionError, RuntimeError):  # the page went away mid-send
            return


FORWARDED = ("VERSION", "INFO", "STATS", "CLOCK", "POLL")  # a page's requests the daemon answers


class DaemonFeed:
    """The connection to the daemon: WATCH, INFO/STATS every POLL_S, reconnect when it goes away; a page's
    read-only requests go to the daemon with the page's number in their id, and the reply back to that page."""

    def __init__(self, target: str, pages: set[Page]):
        self.target = target
        self.pages = pages
        self.writer: asyncio.StreamWriter | None = None
        self._asked: dict[str, tuple[Page, object]] = {}  # forwarded id -> (page, the page's own id)
        self._count = 0
        self.connected = False
        self.error: str | None = None
        self.shapes = 0
        self.last_info: dict | None = None

    def status(self) -> dict:
        """The VIEW message: whether the daemon is reachable, and what it says."""
        return {
            "class": "VIEW",
            "daemon": "connected" if self.connected else "disconnected",
            "socket": self.target,
            "error": self.error,
            "shapes_forwarded": self.shapes,
        }

    def ask(self, page: Page, text: str) -> dict:
        """A page's request: forwarded to the daemon ({} returned: the reply comes later), or answered here (a
        WATCH: the page always gets every shape; a state-changing request: refused, the view is read-only)."""
        try:
            request = json.loads(text)
        except ValueError:
            return {"class": "ERROR", "code": "malformed", "message": "a request is one JSON object"}
        if not isinstance(request, dict) or not isinstance(request.get("class"), str):
            return {"class": "ERROR", "code": "malformed", "message": 'every request is a JSON object with a "class"'}
        own_id = request.get("id")
        echo = {} if own_id is None else {"id": own_id}
        if request["class"] == "WATCH":
            return {"class": "WATCH", "enable": True, "rate": None, "fields": None, **echo}
        if request["class"] not in FORWARDED:
            forwarded = ", ".join(FORWARDED)
            message = f"the view forwards only {forwarded}; {request['class'][:40]} needs the daemon's socket"
            return {"class": "ERROR", "code": "not_allowed", "message": message, **echo}
        if self.writer is None or not self.connected:
            return {"class": "ERROR", "code": "no_patch", "message": "the view is not connected to the daemon", **echo}
        self._count += 1
        forwarded = f"view{self._count}"
        self._asked[forwarded] = (page, own_id)
        self.writer.write((json.dumps({**request, "id": forwarded}) + "\n").encode())
        return {}

    def _route(self, text: str) -> bool:
        """Sends a reply to a forwarded request to the page that asked (True), with its own id back."""
        if '"id":"view' not in text:
            return False
        reply = json.loads(text)
        asked = self._asked.pop(reply.get("id"), None)
        if asked is None:
            return False
        page, own_id = asked
        reply.pop("id")
        page.push(json.dumps(reply if own_id is None else {**reply, "id": own_id}))
        return True

    def broadcast(self, text: str) -> None:
        """Sends one message to every open page."""
        for page in self.pages:
            page.push(text)

    async def _open(self):
        if ":" in self.target and not self.target.startswith("/"):
            host, port = self.target.rsplit(":", 1)
            return await asyncio.open_connection(host, int(port), limit=1 << 20)
        return await asyncio.open_unix_connection(self.target, limit=1 << 20)

    async def run(self) -> None:
        """Forever: connect, forward, and on any failure tell the pages and try again."""
        while True:
            try:
                reader, writer = await self._open()
            except OSError as exc:
                self._down(f"cannot reach the daemon at {self.target}: {exc.strerror or exc}")
                await asyncio.sleep(RECONNECT_S)
                continue
            try:
                await self._session(reader, writer)
            except (OSError, ConnectionError, asyncio.IncompleteReadError, ValueError) as exc:
                self._down(f"the daemon connection ended: {exc or type(exc).__name__}")
            finally:
                writer.close()
            await asyncio.sleep(RECONNECT_S)

    def _down(self, message: str) -> None:
        if self.connected or self.error != message:
            log.warning("%s", message)
        self.connected, self.error = False, message
        self.broadcast(json.dumps(self.status()))

    async def _session(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        version = json.loads(await reader.readline())
        if version.get("class") != "VERSION":
            raise ValueError(f"not a ShapeSense daemon (its first message: {str(version)[:80]})")
        self.connected, self.error = True, None
        log.info("connected to the daemon at %s (api %s)", self.target, version.get("api"))
        self.broadcast(json.dumps(self.status()))
        self.broadcast(json.dumps(version))
        writer.write(b'{"class":"WATCH","enable":true}\n{"class":"INFO"}\n')
        await writer.drain()
        self.writer = writer
        poller = asyncio.create_task(self._poll(writer))
        try:
            while line := await reader.readline():
                text = line.decode().rstrip("\n")
                if self._route(text):
                    continue
                if text.startswith('{"class":"SHAPE"'):
                    self.shapes += 1
                elif '"class":"INFO"' in text[:20]:
                    self.last_info = json.loads(text)
                self.broadcast(text)
                if '"class":"DEVICE"' in text[:20] or '"class":"MODEL"' in text[:20]:
                    writer.write(b'{"class":"INFO"}\n')  # what changed: the page shows the new patch/model
            raise ConnectionError("the daemon closed the connection")
        finally:
            self.writer = None
            for page, own_id in self._asked.values():  # asked and never answered: the daemon went away
                gone = {"class": "ERROR", "code": "failed", "message": "the daemon connection ended"}
                page.push(json.dumps(gone if own_id is None else {**gone, "id": own_id}))
            self._asked.clear()
            poller.cancel()
            await asyncio.gather(poller, return_exceptions=True)

    async def _poll(self, writer: asyncio.StreamWriter) -> None:
        while True:
            await asyncio.sleep(POLL_S)
            writer.write(b'{"class":"INFO"}\n{"class":"STATS"}\n')
            await writer.drain()
            for page in self.pages:
                if page.dropped:
                    page.push(json.dumps({**self.status(), "dropped": page.dropped}))


def make_app(target: str) -> web.Application:
    """The aiohttp application: / (the page), /static/*, /ws (the WebSocket), /status and /grid (JSON)."""
    pages: set[Page] = set()
    feed = DaemonFeed(target, pages)
    app = web.Application()
    app["feed"] = feed

    async def index(_request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def status(_request: web.Request) -> web.Response:
        return web.json_response({**feed.status(), "pages": len(pages), "time": time.time()})

    async def grid(_request: web.Request) -> web.Response:
        return web.json_response(GRID)

    async def websocket(request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        page = Page(ws)
        pages.add(page)
        page.push(json.dumps(feed.status()))
        if feed.last_info is not None:
            page.push(json.dumps(feed.last_info))
        sender = asyncio.create_task(page.send_loop())
        try:
            async for message in ws:  # requests from the page's client (and notices it closing)
                if message.type == WSMsgType.ERROR:
                    break
                if message.type == WSMsgType.TEXT:
                    answer = feed.ask(page, message.data)  # a local answer, or {} when the daemon will answer
                    if answer:
                        page.push(json.dumps(answer))
        finally:
            pages.discard(page)
            sender.cancel()
        return ws

    async def start_feed(app: web.Application) -> None:
        app["feed_task"] = asyncio.create_task(feed.run())

    async def stop_feed(app: web.Application) -> None:
        app["feed_task"].cancel()
        await asyncio.gather(app["feed_task"], return_exceptions=True)

    app.router.add_get("/", index)
    app.router.add_get("/status", status)
    app.router.add_get("/grid", grid)
    app.router.add_get("/ws", websocket)
    app.router.add_static("/static/", STATIC)
    app.on_startup.append(start_feed)
    app.on_cleanup.append(stop_feed)
    return app
