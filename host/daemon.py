"""The daemon: the patch's channel (link thread → model → shapes) and the socket server (``shapesense run``).

Threads: the patch's channel (host/patch_channel.py: reading, decoding, inference, JSON encoding) runs in
its own worker thread; the asyncio loop in the main thread serves the clients. A batch of samples (one
read's worth) is run through the model in one onnxruntime call and its shapes are handed to the loop with
call_soon_threadsafe. Installed or replaced models are picked up on a timer of the loop, loaded in a worker
thread, so frames wait in the OS buffer rather than being lost.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from shapesense.host import protocol_constants as pc
from shapesense.host.patch_channel import PatchChannel
from shapesense.host.registry import ModelRegistry
from shapesense.host.socket_json import encode, error
from shapesense.host.socket_server import API_VERSION, IDLE_TIMEOUT_S, MAX_CLIENTS, ShapeServer
from shapesense.host.socket_session import REQUEST_RATE, Client
from shapesense.host.tare_store import TareStore

log = logging.getLogger("shapesense.daemon")
MODEL_POLL_S = 0.5


@dataclass
class DaemonConfig:
    """Where to read, serve and find models."""

    port: str | None  # the (first) patch's serial port; None: auto-detect
    socket_path: Path | None
    base_model: Path
    registry_dir: Path | None = None
    state_dir: Path | None = None
    tcp_port: int | None = None
    tcp_host: str = "127.0.0.1"
    tcp_control: bool = False  # TCP clients may TARE (else TCP is read-only)
    max_clients: int = MAX_CLIENTS
    idle_timeout_s: float = IDLE_TIMEOUT_S
    request_rate: float = REQUEST_RATE  # requests per second per client (bursts of a tenth of it)
    more_ports: tuple[str, ...] = ()  # further patches' serial ports: one channel each

    def ports(self) -> tuple[str | None, ...]:
        """Every patch's serial port, the first one first."""
        return (self.port, *self.more_ports)


CAPABILITIES = (
    "id",
    "tare-clear",
    "watch-rate-exact",
    "watch-fields",
    "flags-frozen",
    "status-stuck-low",
    "control-rights",
    "device-connection",
    "request-budget",
    "clock",
    "gauge-health",
    "degraded-inference",
    "patch-id",
    "commissioned-range",
    "poll",
    "poll-fresh",
    "fresh-shapes",
    "patches",
    "ports",
)


class Daemon:
    """A channel per patch (each with its own link thread and model selection), one socket server."""

    def __init__(self, cfg: DaemonConfig):
        from shapesense import __version__

        self.cfg = cfg
        self.server = ShapeServer(
            self._command,
            {
                "class": "VERSION",
                "release": __version__,
                "api": API_VERSION,
                "protocol": pc.PROTOCOL_VERSION,
                "capabilities": list(CAPABILITIES),
            },
            cfg.max_clients,
            cfg.idle_timeout_s,
            cfg.tcp_control,
            cfg.request_rate,
            on_watch=lambda: [channel.device_state() for channel in self.channels],
        )
        self.exit_code = 0  # non-zero when the daemon stopped on an error (systemd's Restart=on-failure)
        self.tares = TareStore(cfg.state_dir)
        self.channels = [self._new_channel(port) for port in cfg.ports()]
        self.channel = self.channels[0]  # the first patch (what a one-patch daemon serves)
        self._workers: dict[PatchChannel, tuple[threading.Thread, threading.Event]] = {}
        self.stop_event = threading.Event()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self.started = time.time()

    # ------------------------------------------------------------ lifecycle

    async def serve(self) -> None:
        """Runs until stop() or SIGTERM/SIGINT; removes the socket on the way out."""
        self.loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self.loop.add_signal_handler(sig, self.stop)
            except (NotImplementedError, RuntimeError, ValueError):
                pass  # not the main thread (tests run the daemon in a thread)
        for channel in self.channels:
            for event in channel.registry.poll(force=True):
                log.info("model: %s", event.message)
        await self.server.start(self.cfg.socket_path, self.cfg.tcp_port, self.cfg.tcp_host)
        log.info(
            "serving on %s%s",
            self.cfg.socket_path,
            f" and tcp {self.cfg.tcp_host}:{self.server.tcp_port()}" if self.cfg.tcp_port is not None else "",
        )
        self._stopped = asyncio.Event()
        if self.stop_event.is_set():
            self._stopped.set()
        for channel in self.channels:
            self._start(channel)
        reloads = asyncio.create_task(self._reload_models())
        await self._stopped.wait()
        reloads.cancel()
        for worker, _ in list(self._workers.values()):
            await asyncio.get_running_loop().run_in_executor(None, worker.join, 3.0)
        await self.server.close()
        log.info("stopped")

    def stop(self) -> None:
        """Asks the daemon to shut down cleanly (from any thread)."""
        self.stop_event.set()
        if self.loop is not None and self._stopped is not None:
            self.loop.call_soon_threadsafe(self._stopped.set)

    def _new_channel(self, port: str | None) -> PatchChannel:
        return PatchChannel(port, ModelRegistry(self.cfg.registry_dir, self.cfg.base_model), self.tares, self)

    def _start(self, channel: PatchChannel) -> None:
        """Starts a channel's worker thread (it stops with the daemon, or alone when the port is removed)."""
        removed = threading.Event()
        worker = threading.Thread(target=self._link_thread, args=(channel, removed), name="patch-link", daemon=True)
        self._workers[channel] = (worker, removed)
        worker.start()

    def _link_thread(self, channel: PatchChannel, removed: threading.Event) -> None:
        """A worker: one patch's channel, until the daemon stops or its port is removed."""
        try:
            channel.run(lambda: self.stop_event.is_set() or removed.is_set())
        except Exception:
            log.exception("patch link failed; stopping with status 1 so that the service manager restarts it")
            self.exit_code = 1
            self.stop()

    async def _reload_models(self) -> None:
        """Picks up installed or replaced models every MODEL_POLL_S, on its own timer: whether or not a patch
        streams, and never inside the serial loop (a load runs in a worker thread, not on the event loop)."""
        while True:
            await asyncio.sleep(MODEL_POLL_S)
            for channel in list(self.channels):
                await asyncio.get_running_loop().run_in_executor(None, channel.select_model, None)

    # ------------------------------------------------------------ the channel's outlet (any thread)

    def event(self, obj: dict) -> None:
        """An event for every watching client."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self.server.publish_event, obj)

    def shapes(self, lines: list[bytes], frame_times_us: list[int], source: object, patch_id: str) -> None:
        """One channel's SHAPE lines for the clients watching its patch, in order."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._publish_lines, lines, frame_times_us, source, patch_id)

    def announce(self, reply: dict, waiters: list[tuple[Client, object]]) -> None:
        """A late reply (a tare done, a patch id stored), on the event loop's thread."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._announce, reply, waiters)

    def offer(self, client: Client, line: bytes) -> None:
        """One line for one client, on the event loop's thread."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(client.offer, line)

    def _publish_lines(self, lines: list[bytes], frame_times_us: list[int], source: object, patch_id: str) -> None:
        if source not in self.channels:  # its port was removed while these were on their way
            return
        for line, frame_time_us in zip(lines, frame_times_us, strict=True):
            self.server.publish_shape(line, frame_time_us, source, patch_id)

    def _announce(self, reply: dict, waiters: list[tuple[Client, object]]) -> None:
        """Every watcher hears of a new tare or patch id; whoever asked hears it as the reply to its request
        (with its `id`), watching or not, and once."""
        asked = {client for client, _ in waiters}
        self.server.publish_event(reply, skip=asked)
        for client, request_id in waiters:
            client.offer(encode(reply if request_id is None else {**reply, "id": request_id}))

    # ------------------------------------------------------------ commands (event-loop thread)

    def _command(self, client: Client, request: dict) -> dict | None:
        """INFO, TARE, PATCH_ID, STATS, CLOCK (WATCH and POLL are the socket server's); None for an unknown class."""
        kind = request["class"]
        if kind == "INFO":
            patches = [{"port": channel.device_port, **channel.info()} for channel in self.channels]
            return {"class": "INFO", **self.channel.info(), "patches": patches}
        if kind == "STATS":
            return self._stats()
        if kind == "PORT":
            return self._port(client, request)
        if kind not in ("CLOCK", "TARE", "PATCH_ID"):
            return None
        channel = self._channel_named(request.get("patch"))
        if isinstance(channel, dict):  # an ERROR
            return channel
        if kind == "CLOCK":
            return channel.clock()
        if not client.may_control:
            return error(
                "not_allowed",
                f"{kind} changes the daemon's state (PATCH_ID the patch's EEPROM): it needs the Unix socket as root,"
                " the daemon's user or its group (or TCP with --tcp-control)",
            )
        if kind == "PATCH_ID":
            return channel.set_patch_id(client, request)
        if "clear" in request and request["clear"] is not True:
            return error("bad_arguments", 'TARE takes no fields to start a tare, or "clear": true to forget it')
        if request.get("clear") is True:
            reply = channel.clear_tare()
            self.server.publish_event(reply)
            return reply
        return channel.start_tare(client, request.get("id"))

    def _port(self, client: Client, request: dict) -> dict:
        """A PORT request: serves one more patch's port (`add`), or stops serving one (`remove`), as udev's
        hot-plug calls it (gpsd's gpsdctl); the first port stays."""
        if not client.may_control:
            return error("not_allowed", "PORT changes what the daemon serves: it needs the same rights as TARE")
        add, remove = request.get("add"), request.get("remove")
        if (add is None) == (remove is None) or not isinstance(add or remove, str) or not (add or remove):
            return error("bad_arguments", 'PORT takes "add": a serial port to serve, or "remove": one served')
        served = {c.link.port_arg: c for c in self.channels}
        if add is not None:
            if add in served:
                return {"class": "PORT", "status": "served", "port": add, "ports": list(served)}
            channel = self._new_channel(add)  # its model loads in its own thread when the patch says HELLO
            self.channels.append(channel)
            self._start(channel)
            log.info("serving one more patch port %s", add)
            return {"class": "PORT", "status": "added", "port": add, "ports": [c.link.port_arg for c in self.channels]}
        channel = served.get(remove)
        if channel is None:
            return error("no_such_patch", f"no patch port {remove!r} is served here")
        if channel is self.channel:
            return error("bad_arguments", f"{remove} is the daemon's first port (--port): it stays")
        self.channels.remove(channel)
        self._workers.pop(channel)[1].set()  # its thread closes the port and ends
        self.server.forget(channel)
        log.info("no longer serving patch port %s", remove)
        reply = {
            "class": "PORT",
            "status": "removed",
            "port": remove,
            "ports": [c.link.port_arg for c in self.channels],
        }
        self.server.publish_event({"class": "DEVICE", "event": "removed", "port": remove})
        return reply

    def _channel_named(self, patch: object) -> PatchChannel | dict:
        """The channel a request names by `patch` (a patch id, or a serial port), else the only patch plugged
        in (or the only one served); an ERROR when that is not one patch."""
        if patch is not None:
            if not isinstance(patch, str):
                return error("bad_arguments", '"patch" is a patch id or a serial port (a string)')
            named = [c for c in self.channels if c.link.connected and c.patch_id == patch]
            named = named or [c for c in self.channels if patch in (c.patch_id, c.device_port, c.link.port_arg)]
            if not named:
                return error("no_such_patch", f"no patch {patch!r} is served here")
            return named[0]
        if len(self.channels) == 1:
            return self.channel
        connected = [c for c in self.channels if c.link.connected]
        if len(connected) == 1:
            return connected[0]
        ids = ", ".join(repr(c.patch_id or c.device_port) for c in connected or self.channels)
        return error(
            "which_patch",
            f'{len(connected)} of {len(self.channels)} patches are plugged in ({ids}): name one with "patch"',
        )

    def _stats(self) -> dict:
        totals = self.server.client_totals()  # every client since start, gone ones too
        patches = [{"port": channel.device_port, **channel.stats()} for channel in self.channels]
        return {
            "class": "STATS",
            **self.channel.stats(),
            "clients": len(self.server.clients),
            "client_drops": totals["drops"],
            "client_event_drops": totals["event_drops"],
            "client_request_waits": totals["request_waits"],
            "uptime_s": round(time.time() - self.started, 1),
            "patches": patches,
        }
