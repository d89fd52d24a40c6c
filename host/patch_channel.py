"""One patch as the daemon serves it: its serial link, clock mapping, model, tare, gauge health and statistics.

A `PatchChannel` owns everything that belongs to one plugged-in patch and runs its pipeline in its own
worker thread (the link's reads, decoding, inference, JSON encoding): counts → model (the registry's
choice for this patch id) → SHAPE lines. What leaves it goes through an `Outlet` (the daemon's socket
server, on the event loop's thread): shapes, events, and the replies to the requests it answers late (a
tare, a patch id). One patch's fault, unplug or model swap touches only its own channel.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
from shapesense.host import model_card as mc
from shapesense.host import protocol as p
from shapesense.host.clock_sync import Pinger, clock_reply
from shapesense.host.frozen_channels import FrozenChannels
from shapesense.host.gauge_health import GaugeHealth
from shapesense.host.patch_identity import PatchIdRequests
from shapesense.host.registry import ModelRegistry, safe_patch_id
from shapesense.host.serial_link import PatchLink
from shapesense.host.shape_message import ALL_OK, ALL_USED, ShapeContext, shape_line
from shapesense.host.socket_json import encode, error
from shapesense.host.socket_session import Client
from shapesense.host.tare_store import TareStore

log = logging.getLogger("shapesense.daemon")
TARE_FRAMES = 40
LATENCY_WINDOW = 2000  # batches whose inference time STATS `inference_ms` summarises


class Outlet(Protocol):
    """Where a channel's output goes; each method may be called from any thread."""

    def event(self, obj: dict) -> None:
        """An event object for every watching client."""

    def shapes(self, lines: list[bytes], frame_times_us: list[int], source: object, patch_id: str) -> None:
        """Encoded SHAPE lines of one channel (`source`, its patch's id) with their frames' times on its clock."""

    def announce(self, reply: dict, waiters: list[tuple[Client, object]]) -> None:
        """A late reply: to whoever asked (with its request's id) and, as an event, to every other watcher."""

    def offer(self, client: Client, line: bytes) -> None:
        """One line for one client."""


class PatchChannel:
    """One patch's link, model selection, tare and gauge health; `run` is its worker thread's body."""

    def __init__(self, port: str | None, registry: ModelRegistry, tares: TareStore, outlet: Outlet):
        self.registry = registry
        self.tares = tares  # stored tares by patch id, across restarts
        self.outlet = outlet
        self.link = PatchLink(port, self._on_samples, self._on_link_event, on_reply=self._on_reply)
        self.pinger = Pinger(self.link.send, window=300)  # the device→host clock mapping (CLOCK), last minute
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self.shapes_published = 0
        self.tare: np.ndarray | None = None
        self.frozen = FrozenChannels()
        self.health = GaugeHealth()
        self._health_json = ALL_OK
        self._tare_frames: list[np.ndarray] | None = None
        self._tare_waiters: list[tuple[Client, object]] = []  # (client, its request's id)
        self.patch_ids = PatchIdRequests()
        self._lock = threading.Lock()
        self._registry_lock = threading.Lock()  # the link thread selects on connect; the reload timer polls
        self.last_error: str | None = None
        self.device_port: str | None = port  # the serial port of the last DEVICE event (the one asked for)

    @property
    def patch_id(self) -> str:
        """The connected (or last connected) patch's id; empty before any HELLO."""
        return self.link.hello.patch_id if self.link.hello else ""

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Keeps the patch connected and feeds the pipeline until should_stop() (the worker thread); between
        reads, pings for the clock mapping."""
        self.link.run(should_stop, lambda: self.pinger.poll(self.link.connected))

    def select_model(self, patch_id: str | None) -> None:
        """Switches to a connected patch's model (patch_id), or reloads what changed (None); tells clients."""
        with self._registry_lock:
            events = self.registry.poll() if patch_id is None else self.registry.select(patch_id)
        for event in events:
            model = {"class": "MODEL", "event": event.kind, "model_id": event.model_id, "message": event.message}
            self.outlet.event({**model, "port": self.device_port, "patch_id": self.patch_id})

    # ------------------------------------------------------------ pipeline (worker thread)

    def _on_link_event(self, kind: str, details: dict) -> None:
        """Device events from the link: tell clients, switch models on connect."""
        self.outlet.event({"class": "DEVICE", "event": kind, **details})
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
                self.outlet.event({"class": "DEVICE", "event": "error", "port": self.device_port, "message": message})
                self.tare = None
                self.select_model("")
                return
            self.tare = self.tares.load(details["patch_id"])
            self.select_model(details["patch_id"])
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
            self.select_model(patch_id)
        if problem:
            for client, request_id in clients:
                refused = error("patch_refused", problem)
                self.outlet.offer(client, encode(refused if request_id is None else {**refused, "id": request_id}))
            return
        reply = {"class": "PATCH_ID", "status": "stored", "patch_id": patch_id, "registry": self.registry_path()}
        self.outlet.announce(reply, clients)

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
        context = ShapeContext(arrival_wall, self.patch_id, model.model_id, health_json, used_json)
        inside = [None] * len(samples) if in_range is None else in_range.tolist()
        lines = [
            shape_line(sample, pts, x, still, context, ok)
            for sample, pts, x, still, ok in zip(samples, points, inputs, frozen, inside, strict=True)
        ]
        self.shapes_published += len(lines)
        self.outlet.shapes(lines, [s.mcu_time_us for s in samples], self, self.patch_id)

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
            self.outlet.event({**health, "changed": changed})
            log.warning("gauge health %s", ", ".join(f"{c}: {s}" for c, s in changed.items()))
        return self._health_json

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
        self.tares.save(self.patch_id, tare)
        reply = {"class": "TARE", "status": "done", "patch_id": self.patch_id}
        reply["tare_counts"] = np.round(tare, 1).tolist()
        self.outlet.announce(reply, waiters)

    def start_tare(self, client: Client, request_id: object) -> dict:
        """A TARE request: the next TARE_FRAMES frames' mean becomes the tare (the reply comes when it is done)."""
        if not self.link.connected:
            return error("no_patch", "no patch connected; cannot tare")
        with self._lock:
            if self._tare_frames is None:
                self._tare_frames = []
            self._tare_waiters.append((client, request_id))
        return {"class": "TARE", "status": "started", "frames": TARE_FRAMES}

    def clear_tare(self) -> dict:
        """Forgets the stored tare of the connected patch: back to the model card's (or none)."""
        self.tares.clear(self.patch_id)
        self.tare = None
        model = self.registry.model
        card = None if model is None or model.card_tare is None else np.round(model.card_tare, 1).tolist()
        return {"class": "TARE", "status": "cleared", "patch_id": self.patch_id, "tare_counts": card}

    def set_patch_id(self, client: Client, request: dict) -> dict:
        """A PATCH_ID request: sends SET_PATCH_ID to the patch (the reply comes when the patch answers)."""
        if not self.link.connected:
            return error("no_patch", "no patch connected; cannot set its id")
        try:
            return self.patch_ids.send((client, request.get("id")), request.get("set"), self.link.send)
        except ValueError as exc:
            return error("bad_arguments", str(exc))

    # ------------------------------------------------------------ what clients ask (event-loop thread)

    def clock(self) -> dict:
        """The CLOCK reply: the device→host clock mapping of the current connection."""
        return clock_reply(self.pinger.sync, self.link.stats.connects)

    def device_state(self) -> dict:
        """The DEVICE `state` event a client that starts watching hears first (as gpsd's DEVICES)."""
        hello = self.link.hello
        state = {"class": "DEVICE", "event": "state", "port": self.device_port, "connected": self.link.connected}
        state["patch_id"] = hello.patch_id if hello is not None and self.link.connected else None
        return {**state, "health": list(self.health.states), "error": self.last_error}

    def registry_path(self) -> str | None:
        """The model registry this patch's models come from, resolved (None without one)."""
        folder = self.registry.registry_dir
        return None if folder is None else str(folder.resolve())

    def info(self) -> dict:
        """This patch's part of INFO: the link, the patch, its model, its tare, its gauges."""
        hello = self.link.hello
        model = self.registry.model
        tare, source = self.tare, "stored" if self.tare is not None else None
        if tare is None and model is not None and model.card_tare is not None:
            tare, source = model.card_tare, "model card"
        _, own = self.registry.wanted_path()
        return {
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
            "registry": self.registry_path(),
            "health": list(self.health.states),
            "error": self.last_error,
        }

    def stats(self) -> dict:
        """This patch's part of STATS: its link's and decoder's counters and the inference latency."""
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        d = self.link.stats.decoder
        return {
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
        }
