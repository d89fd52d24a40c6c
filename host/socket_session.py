"""One connected app's session state (host/SOCKET_API.md): its watch settings, its request budget, the replies
and events waiting for it, and one pending shape per patch, written only while it keeps up (MAX_UNREAD_S).

A shape is conflated, never queued: a newer one of the same patch replaces the pending one (counted in
`dropped`, and in that patch's next SHAPE's `drops`), and goes out only while the client has read
everything sent to it within the last MAX_UNREAD_S (the kernel's count of unread bytes, TIOCOUTQ), so what
a slow reader reads next is recent. Each patch has its own slot (its pending shape and its WATCH rate's
token bucket on that patch's clock), so one patch's stream never takes the place of another's.
Replies are never dropped: past QUEUE_EVENTS of them the session stops reading the client's requests.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import fcntl
import json
import os
import struct
import termios
import time

from shapesense.host.messages import SHAPE_FIELDS
from shapesense.host.socket_json import encode, error

MAX_UNREAD_S = 0.5  # a client that has not read all it was sent for this long gets no new shape until it has
QUEUE_EVENTS = 64  # replies and events waiting before a client's requests stop being read
MAX_BROADCAST_BACKLOG = 4 * QUEUE_EVENTS  # events to a watcher that does not read: the oldest go
MAX_WATCH_RATE = 1000.0  # shapes per second a WATCH may ask for
REQUEST_RATE = 2000.0  # requests per second per client, on average; bursts of REQUEST_RATE / 10
RATE_BURST = 2.0  # WATCH `rate`'s token bucket: shapes saved up at most


class RequestBudget:
    """A token bucket on one client's requests: `wait()` is how long to pause before handling the next."""

    def __init__(self, rate: float):
        self.rate, self.burst = rate, max(10.0, rate / 10)
        self.tokens, self.last = self.burst, time.monotonic()
        self.waits = 0  # requests that had to wait for the budget

    def wait(self) -> float:
        """Takes one token; seconds until it was due (0 within the budget)."""
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate) - 1.0
        self.last = now
        if self.tokens >= 0:
            return 0.0
        self.waits += 1
        return -self.tokens / self.rate


class ShapeSlot:
    """One patch's shapes to one client: the pending shape, the conflated ones not yet reported, the rate's
    token bucket on the patch's clock."""

    def __init__(self):
        self.pending: bytes | None = None  # the newest shape not yet written (one at most: conflation)
        self.unreported = 0  # shapes conflated away since the last one sent: the next SHAPE says how many
        self.tokens = 1.0
        self.last_frame_us: int | None = None  # the patch clock's time of the last shape offered

    def take(self) -> bytes:
        """The pending shape, with `drops` when shapes were conflated away since the last one written."""
        line, self.pending = self.pending, None
        if self.unreported:  # '...,"degraded":false}\n' -> '...,"degraded":false,"drops":N}\n'
            line = line[:-2] + b',"drops":%d}\n' % self.unreported
            self.unreported = 0
        return line


class Client:
    """One connected app: its watch settings, its bounded queues and its sender task."""

    def __init__(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        number: int,
        may_control: bool = False,
        request_rate: float = REQUEST_RATE,
    ):
        self.reader, self.writer, self.number = reader, writer, number
        self.may_control = may_control  # may send state-changing requests (TARE)
        self.budget = RequestBudget(request_rate)
        self.watching = False
        self.rate: float | None = None  # shapes per second, a token bucket on the frame stream
        self.fields: tuple[str, ...] | None = None  # WATCH "fields": a compact SHAPE with just these
        self.patches: frozenset[str] | None = None  # WATCH "patches": the patch ids whose shapes it gets
        self.slots: dict[object, ShapeSlot] = {}  # per patch (the daemon's source of its shapes)
        self.read_all_at = time.monotonic()  # when the client was last seen to have read all it was sent
        self.events: collections.deque[bytes] = collections.deque()
        self.dropped = 0
        self.events_dropped = 0
        self.wakeup = asyncio.Event()
        self.room = asyncio.Event()  # set when the reply queue drains below QUEUE_EVENTS
        self.closed = False  # set when the sender stopped: the connection is gone
        sock = writer.get_extra_info("socket")
        self.fd = sock.fileno() if sock is not None else -1  # the connection, non-blocking (asyncio's)

    def watch(self, request: dict) -> dict:
        """A WATCH request: starts or stops this client's shapes and events, at a rate and with fields."""
        enable = request.get("enable", True)
        rate = request.get("rate")
        rate_ok = rate is None or (
            isinstance(rate, (int, float)) and not isinstance(rate, bool) and 0 < rate <= MAX_WATCH_RATE
        )
        fields, patches = request.get("fields"), request.get("patches")
        patches_ok = patches is None or (
            isinstance(patches, list) and len(patches) <= 64 and all(isinstance(x, str) for x in patches)
        )
        if not isinstance(enable, bool) or not rate_ok or not fields_valid(fields) or not patches_ok:
            return error(
                "bad_arguments",
                f'WATCH takes "enable": true/false, an optional "rate", 0 < rate <= {MAX_WATCH_RATE:g}'
                f' (shapes per second, per patch), an optional "fields" list from {", ".join(SHAPE_FIELDS)}'
                ' and an optional "patches" list of patch ids',
            )
        self.watching = enable
        self.slots = {}  # a shape for a client that stopped watching is not sent; the rate starts afresh
        self.rate = float(rate) if rate else None
        self.fields = tuple(fields) if fields else None
        self.patches = None if patches is None else frozenset(patches)
        return {"class": "WATCH", "enable": enable, "rate": rate, "fields": fields, "patches": patches}

    def offer_shape(self, line: bytes, frame_time_us: int, source: object = None, patch_id: str = "") -> None:
        """Offers a shape of one patch (`source`, its id `patch_id`) if watching it and not rate-limited:
        written now when the client keeps up, else it becomes that patch's pending shape (replacing an
        older one: conflated).

        frame_time_us: the frame's `mcu_time_us`. The rate's token bucket runs on the patch's clock, not on
        when frames reach the host: a USB adapter, a busy host or a device catching up delivers frames in
        bursts, and a bucket on arrival times would let only 2 of a burst through (a rate of 60 got 52/s)."""
        if not self.watching or (self.patches is not None and patch_id not in self.patches):
            return
        slot = self.slots.get(source)
        if slot is None:
            slot = self.slots[source] = ShapeSlot()
        if self.rate:  # one token per shape, rate tokens a second: exact on average, at most 2 in a burst
            if slot.last_frame_us is not None:
                step_us = (frame_time_us - slot.last_frame_us + 2**31) % 2**32 - 2**31  # the 32-bit clock wraps
                slot.tokens = min(RATE_BURST, slot.tokens + max(step_us, 0) * 1e-6 * self.rate)  # < 0: restarted
            slot.last_frame_us = frame_time_us
            if slot.tokens < 1.0:
                return
            slot.tokens -= 1.0
        if self.fields is not None:
            line = compact_shape(line, self.fields)
        if slot.pending is not None:  # never written: the newer one takes its place
            self.dropped += 1
            slot.unreported += 1
        slot.pending = line
        if not self.events and not self.wakeup.is_set() and self._transport_drained() and self.keeping_up():
            self._write_now(slot.take())  # straight to the socket, no task switch
        else:  # replies first, or a client behind: the sender writes it when it may
            self.wakeup.set()

    def _has_pending(self) -> bool:
        return any(slot.pending is not None for slot in self.slots.values())

    def keeping_up(self) -> bool:
        """Whether the client has read all it was sent within the last MAX_UNREAD_S (then a shape may go).

        The kernel is asked only once half the window has gone by since it last said so (a reader that keeps
        up is asked a few times a second, not at every shape)."""
        since = time.monotonic() - self.read_all_at
        if since > MAX_UNREAD_S / 2 and _unread_bytes(self.fd) == 0:
            self.read_all_at, since = time.monotonic(), 0.0
        return since <= MAX_UNREAD_S

    def _transport_drained(self) -> bool:
        transport = self.writer.transport
        return not transport.is_closing() and transport.get_write_buffer_size() == 0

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

    def offer(self, line: bytes) -> None:
        """Queues a reply: never dropped (the session stops reading requests while QUEUE_EVENTS wait)."""
        self.events.append(line)
        if len(self.events) >= QUEUE_EVENTS:
            self.room.clear()
        self.wakeup.set()

    def offer_event(self, line: bytes) -> None:
        """Queues a broadcast event; to a watcher that reads nothing, events beyond a backlog are not queued
        (and counted), so that the queue's replies are never the ones to go."""
        if len(self.events) >= MAX_BROADCAST_BACKLOG:
            self.events_dropped += 1
            return
        self.offer(line)

    async def wait_for_room(self, timeout: float | None) -> None:
        """Returns once fewer than QUEUE_EVENTS replies wait (back-pressure on the client's requests).

        Raises ConnectionResetError when the client went away while its replies waited (its session must end,
        or a client that floods and disconnects would leave its session behind), TimeoutError when it has
        read none of them for `timeout` seconds."""
        while len(self.events) >= QUEUE_EVENTS:
            if self.closed:
                raise ConnectionResetError("the client went away with replies unread")
            self.room.clear()
            await asyncio.wait_for(self.room.wait(), timeout)

    async def sender(self) -> None:
        """Writes the replies and events in order, then each patch's pending shape once the client keeps up;
        waits on the socket without holding anyone else up (a pending shape is looked at again every
        MAX_UNREAD_S / 4: the last shape of a stream that stops still goes out)."""
        try:
            while True:
                if not self._has_pending():
                    await self.wakeup.wait()
                else:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self.wakeup.wait(), MAX_UNREAD_S / 4)
                self.wakeup.clear()
                while self.events:
                    line = self.events.popleft()
                    if len(self.events) < QUEUE_EVENTS:
                        self.room.set()
                    self.writer.write(line)
                    await self.writer.drain()
                for slot in list(self.slots.values()):  # each patch's newest, while the client keeps up
                    if slot.pending is not None and self.keeping_up():
                        self.writer.write(slot.take())
                        await self.writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:  # the connection is gone: wake a session waiting for room, so that it ends
            self.closed = True
            self.room.set()


def fields_valid(fields: object) -> bool:
    """Whether a WATCH or POLL `fields` is absent or a non-empty list of SHAPE field names."""
    return fields is None or (
        isinstance(fields, list) and bool(fields) and all(isinstance(f, str) and f in SHAPE_FIELDS for f in fields)
    )


def compact_shape(line: bytes, fields: tuple[str, ...]) -> bytes:
    """A SHAPE line with only `class` and the given fields (and `drops`, added when sent)."""
    shape = json.loads(line)
    return encode({"class": "SHAPE", **{name: shape[name] for name in fields if name in shape}})


def _unread_bytes(fd: int) -> int:
    """What the peer has not yet read of what was written to the socket (TIOCOUTQ: on a Unix socket the
    kernel's count of unread data, on TCP unsent and unacknowledged bytes); 0 when it cannot be asked."""
    if fd < 0:
        return 0
    try:
        return _INT.unpack(fcntl.ioctl(fd, termios.TIOCOUTQ, _INT_ZERO))[0]
    except OSError:
        return 0


_INT = struct.Struct("i")
_INT_ZERO = bytes(_INT.size)
