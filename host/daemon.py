"""The daemon: patch link thread → model → shapes on the socket (``shapesense run``).

Threads: the serial link (reading, decoding, inference, JSON encoding) runs in one worker thread; the
asyncio loop in the main thread serves the clients. A batch of samples (one read's worth) is run through
the model in one onnxruntime call and each shape is handed to the loop with call_soon_threadsafe. Model
reloads happen in the worker thread between reads, so frames wait in the OS buffer rather than being lost.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import json
import logging
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapesense.host import model_card as mc
from shapesense.host import protocol as p
from shapesense.host import protocol_constants as pc
from shapesense.host.clock_sync import Pinger, clock_reply
from shapesense.host.frozen_channels import FrozenChannels
from shapesense.host.gauge_health import GaugeHealth
from shapesense.host.patch_identity import PatchIdRequests
from shapesense.host.registry import ModelRegistry, safe_patch_id
from shapesense.host.serial_link import PatchLink
from shapesense.host.shape_message import ALL_OK, ALL_USED, ShapeContext, shape_line
from shapesense.host.socket_json import encode, error
from shapesense.host.socket_server import API_VERSION, IDLE_TIMEOUT_S, MAX_CLIENTS, ShapeServer
from shapesense.host.socket_session import REQUEST_RATE, Client
from shapesense.host.tare_store import TareStore

log = logging.getLogger("shapesense.daemon")
TARE_FRAMES = 40
MODEL_POLL_S = 0.5


@dataclass
class DaemonConfig:
    """Where to read, serve and find models."""

    port: str | None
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
)


class Daemon:
    """One patch, one model registry, one socket server."""

    def __init__(self, cfg: DaemonConfig):
        from shapesense import __version__

        self.cfg = cfg
        self.registry = ModelRegistry(cfg.registry_dir, cfg.base_model)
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
            on_watch=self._device_state,
        )
        self.exit_code = 0  # non-zero when the daemon stopped on an error (systemd's Restart=on-failure)
        self.link = PatchLink(cfg.port, self._on_samples, self._on_link_event, on_reply=self._on_reply)
        self.pinger = Pinger(self.link.send, window=300)  # the device→host clock mapping (CLOCK), last minute
        self.stop_event = threading.Event()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=2000)
        self.shapes_published = 0
        self.tare: np.ndarray | None = None
        self.tares = TareStore(cfg.state_dir)  # stored tares by patch id, across restarts
        self.frozen = FrozenChannels()
        self.health = GaugeHealth()
        self._health_json = ALL_OK
        self._tare_frames: list[np.ndarray] | None = None
        self._tare_waiters: list[tuple[Client, object]] = []  # (client, its request's id)
        self.patch_ids = PatchIdRequests()
        self._lock = threading.Lock()
        self._registry_lock = threading.Lock()  # the link thread selects on connect; the reload timer polls
        self.started = time.time()
        self.last_error: str | None = None
        self.device_port: str | None = cfg.port  # the serial port of the last DEVICE event (the one asked for)

    # ------------------------------------------------------------ lifecycle

    async def serve(self) -> None:
        """Runs until stop() or SIGTERM/SIGINT; removes the socket on the way out."""
        self.loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self.loop.add_signal_handler(sig, self.stop)
            except (NotImplementedError, RuntimeError, ValueError):
                pass  # not the main thread (tests run the daemon in a thread)
        for event in self.registry.poll(force=True):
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
        worker = threading.Thread(target=self._link_thread, name="patch-link", daemon=True)
        worker.start()
        reloads = asyncio.create_task(self._reload_models())
        await self._stopped.wait()
        reloads.cancel()
        await asyncio.get_running_loop().run_in_executor(None, worker.join, 3.0)
        await self.server.close()
        log.info("stopped")

    def stop(self) -> None:
        """Asks the daemon to shut down cleanly (from any thread)."""
        self.stop_event.set()
        if self.loop is not None and self._stopped is not None:
            self.loop.call_soon_threadsafe(self._stopped.set)

    def _link_thread(self) -> None:
        """The worker: keeps the patch connected and feeds the pipeline."""
        try:
            self.link.run(self.stop_event.is_set, self._idle)
        except Exception:
            log.exception("patch link failed; stopping with status 1 so that the service manager restarts it")
            self.exit_code = 1
            self.stop()

    def _idle(self) -> None:
        """Between reads: pings for the clock mapping."""
        self.pinger.poll(self.link.connected)

    async def _reload_models(self) -> None:
        """Picks up installed or replaced models every MODEL_POLL_S, on its own timer: whether or not a patch
        streams, and never inside the serial loop (a load runs in a worker thread, not on the event loop)."""
        while True:
            await asyncio.sleep(MODEL_POLL_S)
            await asyncio.get_running_loop().run_in_executor(None, self._select_model, None)

    def _select_model(self, patch_id: str | None) -> None:
        """Switches to a connected patch's model (patch_id), or reloads what changed (None); tells clients."""
        with self._registry_lock:
            events = self.registry.poll() if patch_id is None else self.registry.select(patch_id)
        self._model_events(events)

    # ------------------------------------------------------------ pipeline (worker thread)

    def _on_link_event(self, kind: str, details: dict) -> None:
        """Device events from the link: tell clients, switch models on connect."""
        self._to_clients({"class": "DEVICE", "event": kind, **details})
        self.device_port = details.get("port", self.device_port)
        if kind == "connected":
            self.last_error = None
            self.frozen.reset()
            self.health.reset()
            self._health_json = ALL_OK
            self.pinger.restart()
            log.info(
                "patch %r connected on %s (firmware %s)", details["patch_id"], details["port"], details["firmware"]
            )
            if not safe_patch_id(details["patch_id"]) and details["patch_id"]:
                message = f"patch id {details['patch_id']!r} is not [A-Za-z0-9._-]{{1,16}}: no stored tare or model"
                self.last_error = message
                log.error("%s", message)
                self._to_clients({"class": "DEVICE", "event": "error", "port": self.device_port, "message": message})
                self.tare = None
                self._select_model("")
                return
            self.tare = self.tares.load(details["patch_id"])
            self._select_model(details["patch_id"])
        elif kind == "disconnected":
            log.warning("patch disconnected from %s", details["port"])
        else:
            self.last_error = details.get("message")
            log.error("%s", self.last_error)

    def _on_reply(self, message: p.Message, arrival_mono: float) -> None:
        """Replies from the patch: PONGs feed the clock mapping; a SET_PATCH_ID answer renames the patch."""
        self.pinger.on_reply(message, arrival_mono)
        answered = self.patch_ids.answered(message)
        if answered is None:
            return
        clients, patch_id, problem = answered
        if problem is None and self.link.hello is not None:
            self.link.hello = dataclasses.replace(self.link.hello, patch_id=patch_id)
            log.info("patch id set to %r", patch_id)
            self.tare = self.tares.load(patch_id)
            self._select_model(patch_id)
        if self.loop is None:
            return
        if problem:
            for client, request_id in clients:
                refused = error("patch_refused", problem)
                refused = refused if request_id is None else {**refused, "id": request_id}
                self.loop.call_soon_threadsafe(client.offer, encode(refused))
            return
        reply = {"class": "PATCH_ID", "status": "stored", "patch_id": patch_id, "registry": self._registry_path()}
        self.loop.call_soon_threadsafe(self._announce, reply, clients)

    def _model_events(self, events) -> None:
        for event in events:
            self._to_clients(
                {"class": "MODEL", "event": event.kind, "model_id": event.model_id, "message": event.message}
            )

    def _on_samples(self, samples: list[p.Sample], arrival_wall: float, arrival_mono: float) -> None:
        """Counts -> model -> SHAPE lines, for one batch of samples."""
        model = self.registry.model
        if model is None:
            return
        counts = np.array([s.readings for s in samples], np.float64)  # (B, 6)
        frozen = self.frozen.update(counts, arrival_mono)  # (B,) masks
        health_json = self._update_health(model, samples, counts, arrival_mono)
        self._collect_tare(counts)
        started = time.perf_counter()
        inputs = model.normalise(counts, model.tare_in_use(self.tare))
        used = tuple(state == "ok" and c not in model.excluded for c, state in enumerate(self.health.states))
        used_json = self._leave_out(model, inputs, used)
        judged = used if model.imputer is not None else (True,) * 6  # without an imputer every reading is used
        in_range = model.in_range(inputs, judged)  # (B,) bool, or None: the card has no commissioned range
        points = model.predict(inputs)  # (B, 20, 3) mm
        self.latencies_ms.append((time.perf_counter() - started) * 1e3 / len(samples))
        patch_id = self.link.hello.patch_id if self.link.hello else ""
        context = ShapeContext(arrival_wall, patch_id, model.model_id, health_json, used_json)
        inside = [None] * len(samples) if in_range is None else in_range.tolist()
        lines = [
            shape_line(sample, pts, x, still, context, ok)
            for sample, pts, x, still, ok in zip(samples, points, inputs, frozen, inside, strict=True)
        ]
        self.shapes_published += len(lines)
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._publish_lines, lines, [s.mcu_time_us for s in samples])

    def _leave_out(self, model, inputs: np.ndarray, used: tuple[bool, ...]) -> str:
        """Fills, in place, the inputs (B, 6) of the channels the model should not use (host/imputation.py):
        a failing gauge (health not ok) and one excluded at commissioning (`used` False); returns
        `inputs_used` as JSON.
        A clipped reading (a frame's saturated bit) is kept: on the twin, leaving it out is 1.3-11x worse
        (the model was trained on clipped readings too; `shapesense bench --only degraded_inference`)."""
        if all(used) or model.imputer is None:
            return ALL_USED
        inputs[:] = model.imputer.fill(inputs, used)
        return json.dumps([c for c, u in enumerate(used) if u], separators=(",", ":"))

    def _update_health(self, model, samples: list[p.Sample], counts: np.ndarray, now: float) -> str:
        """Gauge health after this batch (host/gauge_health.py) as SHAPE's JSON list; a DEVICE `health` event
        when a channel's state changes."""
        # this patch's noise (its commissioning's, when the card has it) and the tare in use
        self.health.set_limits(model.card.get(mc.NOISE_COUNTS), model.tare_in_use(self.tare))
        before = list(self.health.states)
        states = self.health.update(counts, [s.timeout_mask for s in samples], [s.saturated_mask for s in samples], now)
        if states != before:
            changed = {str(c): state for c, (was, state) in enumerate(zip(before, states, strict=True)) if was != state}
            self._health_json = json.dumps(states, separators=(",", ":"))
            health = {"class": "DEVICE", "event": "health", "port": self.device_port, "health": states}
            self._to_clients({**health, "changed": changed})
            log.warning("gauge health %s", ", ".join(f"{c}: {s}" for c, s in changed.items()))
        return self._health_json

    def _publish_lines(self, lines: list[bytes], frame_times_us: list[int]) -> None:
        for line, frame_time_us in zip(lines, frame_times_us, strict=True):
            self.server.publish_shape(line, frame_time_us)

    def _to_clients(self, obj: dict) -> None:
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self.server.publish_event, obj)

    # ------------------------------------------------------------ tare

    def _collect_tare(self, counts: np.ndarray) -> None:
        with self._lock:
            if self._tare_frames is None:
                return
            self._tare_frames.extend(counts)
            if len(self._tare_frames) < TARE_FRAMES:
                return
            tare = np.mean(self._tare_frames, axis=0)
            self._tare_frames, waiters, self._tare_waiters = None, self._tare_waiters, []
        self.tare = tare
        patch_id = self.link.hello.patch_id if self.link.hello else ""
        self.tares.save(patch_id, tare)
        reply = {"class": "TARE", "status": "done", "patch_id": patch_id, "tare_counts": np.round(tare, 1).tolist()}
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._announce, reply, waiters)

    def _announce(self, reply: dict, waiters: list[tuple[Client, object]]) -> None:
        """Every watcher hears of a new tare or patch id; whoever asked hears it as the reply to its request
        (with its `id`), watching or not, and once."""
        asked = {client for client, _ in waiters}
        self.server.publish_event(reply, skip=asked)
        for client, request_id in waiters:
            client.offer(encode(reply if request_id is None else {**reply, "id": request_id}))

    # ------------------------------------------------------------ commands (event-loop thread)

    def _command(self, client: Client, request: dict) -> dict | None:
        """INFO, TARE, PATCH_ID, STATS, CLOCK (WATCH is the socket server's); None for an unknown class."""
        kind = request["class"]
        if kind == "INFO":
            return self._info()
        if kind == "STATS":
            return self._stats()
        if kind == "CLOCK":
            return clock_reply(self.pinger.sync, self.link.stats.connects)
        if kind == "TARE":
            if not client.may_control:
                return error(
                    "not_allowed",
                    "TARE changes the daemon's state: it needs the Unix socket as root, the daemon's user or its"
                    " group (or TCP with --tcp-control)",
                )
            if "clear" in request and request["clear"] is not True:
                return error("bad_arguments", 'TARE takes no fields to start a tare, or "clear": true to forget it')
            if request.get("clear") is True:
                return self._clear_tare()
            if not self.link.connected:
                return error("no_patch", "no patch connected; cannot tare")
            with self._lock:
                if self._tare_frames is None:
                    self._tare_frames = []
                self._tare_waiters.append((client, request.get("id")))
            return {"class": "TARE", "status": "started", "frames": TARE_FRAMES}
        if kind == "PATCH_ID":
            if not client.may_control:
                return error("not_allowed", "PATCH_ID changes the patch's EEPROM: it needs the same rights as TARE")
            if not self.link.connected:
                return error("no_patch", "no patch connected; cannot set its id")
            try:
                return self.patch_ids.send((client, request.get("id")), request.get("set"), self.link.send)
            except ValueError as exc:
                return error("bad_arguments", str(exc))
        return None

    def _device_state(self) -> list[dict]:
        """What a client that starts watching hears first: a DEVICE `state` event (as gpsd's DEVICES)."""
        hello = self.link.hello
        state = {"class": "DEVICE", "event": "state", "port": self.device_port, "connected": self.link.connected}
        state["patch_id"] = hello.patch_id if hello is not None and self.link.connected else None
        return [{**state, "health": list(self.health.states), "error": self.last_error}]

    def _registry_path(self) -> str | None:
        """The model registry this daemon serves, resolved (None without one)."""
        folder = self.registry.registry_dir
        return None if folder is None else str(folder.resolve())

    def _clear_tare(self) -> dict:
        """Forgets the stored tare of the connected patch: back to the model card's (or none)."""
        patch_id = self.link.hello.patch_id if self.link.hello else ""
        self.tares.clear(patch_id)
        self.tare = None
        model = self.registry.model
        card = None if model is None or model.card_tare is None else np.round(model.card_tare, 1).tolist()
        reply = {"class": "TARE", "status": "cleared", "patch_id": patch_id, "tare_counts": card}
        self.server.publish_event(reply)
        return reply

    def _info(self) -> dict:
        hello = self.link.hello
        model = self.registry.model
        tare, source = self.tare, "stored" if self.tare is not None else None
        if tare is None and model is not None and model.card_tare is not None:
            tare, source = model.card_tare, "model card"
        _, own = self.registry.wanted_path()
        return {
            "class": "INFO",
            "connected": self.link.connected,
            "patch": None
            if hello is None
            else {
                "patch_id": hello.patch_id,
                "firmware": ".".join(map(str, hello.firmware_version)),
                "protocol": hello.protocol_version,
                "build_id": f"{hello.build_id:08x}",
                "rate_hz": hello.sample_rate_hz,
            },
            "model": None
            if model is None
            else {
                "model_id": model.model_id,
                "path": str(model.path),
                "kind": model.card.get(mc.KIND),
                "fallback": not own,
                "degraded_inference": model.imputer is not None,
            },
            "tare_counts": None if tare is None else np.round(tare, 1).tolist(),
            "tare_source": source,
            "registry": self._registry_path(),
            "health": list(self.health.states),
            "error": self.last_error,
        }

    def _stats(self) -> dict:
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        d = self.link.stats.decoder
        totals = self.server.client_totals()  # every client since start, gone ones too
        return {
            "class": "STATS",
            "frames": self.link.stats.frames,
            "shapes": self.shapes_published,
            "line_drops": self.link.stats.sequence_gaps,
            "drops": self.link.stats.sequence_gaps,  # line_drops' old name (API 1.6 and before)
            "crc_errors": d.crc_errors,
            "bad_frames": d.bad_frames,
            "resyncs": d.framing_errors + d.overflows,
            "recovered": d.recovered,
            "connects": self.link.stats.connects,
            "disconnects": self.link.stats.disconnects,
            "inference_ms": {
                "p50": round(float(np.percentile(lat, 50)), 4),
                "p99": round(float(np.percentile(lat, 99)), 4),
            },
            "clients": len(self.server.clients),
            "client_drops": totals["drops"],
            "client_event_drops": totals["event_drops"],
            "client_request_waits": totals["request_waits"],
            "uptime_s": round(time.time() - self.started, 1),
        }
