"""The serial link (host/serial_link.py) alone, with pyserial on the virtual patch's pty: handshake, the
stream and its counters, a device of another protocol version, an unplugged and replugged patch."""

from __future__ import annotations

import threading
import time

import pytest
from shapesense.host.serial_link import PatchLink
from shapesense.sim.devices.virtual_device import Faults, VirtualPatch

pytestmark = pytest.mark.slow  # real-time runs of the virtual patch: not in make test-fast


class LinkThread:
    """A PatchLink running in a thread, recording what it delivers."""

    def __init__(self, port: str):
        self.samples, self.events, self.stop = [], [], threading.Event()
        self.link = PatchLink(port, lambda s, wall, mono: self.samples.extend(s), self._event)
        self.thread = threading.Thread(target=self.link.run, args=(self.stop.is_set,), daemon=True)

    def _event(self, kind: str, details: dict) -> None:
        self.events.append((kind, details))

    def wait_for(self, condition, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f"timed out; events {self.events}"
            time.sleep(0.02)

    def __enter__(self) -> LinkThread:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5)


def test_the_link_says_hello_streams_and_counts(tmp_path):
    with VirtualPatch(tmp_path / "tty", patch_id="SS-7", seed=1) as patch, LinkThread(str(tmp_path / "tty")) as run:
        run.wait_for(lambda: len(run.samples) >= 80)
        sent = {s.sequence: s.counts for s in patch.sent}
    assert run.events[0][0] == "connected" and run.link.hello.patch_id == "SS-7"
    assert run.link.stats.connects == 1 and run.link.stats.sequence_gaps == 0
    assert run.link.stats.frames >= len(run.samples) >= 80
    assert all(tuple(s.readings) == tuple(sent[s.sequence]) for s in run.samples if s.sequence in sent)


def test_corrupted_bytes_are_counted_and_the_stream_goes_on(tmp_path):
    faults = Faults(corrupt_rate=2e-3)
    with VirtualPatch(tmp_path / "tty", faults=faults, seed=2), LinkThread(str(tmp_path / "tty")) as run:
        run.wait_for(lambda: run.link.stats.decoder.bad_frames >= 3 and len(run.samples) >= 200)
    assert run.link.stats.sequence_gaps > 0  # the frames the corruption spoilt are counted as lost


def test_a_device_of_another_protocol_version_is_refused_with_the_reason(tmp_path):
    with VirtualPatch(tmp_path / "tty", protocol_version=99), LinkThread(str(tmp_path / "tty")) as run:
        run.wait_for(lambda: any(kind == "error" for kind, _ in run.events))
    message = next(d["message"] for kind, d in run.events if kind == "error")
    assert "99" in message and not run.samples


def test_an_unplugged_patch_is_reconnected_when_it_comes_back(tmp_path):
    with VirtualPatch(tmp_path / "tty", seed=3) as patch, LinkThread(str(tmp_path / "tty")) as run:
        run.wait_for(lambda: len(run.samples) >= 20)
        patch.unplug()
        run.wait_for(lambda: run.link.stats.disconnects == 1)
        patch.plug()
        run.wait_for(lambda: run.link.stats.connects == 2)
        count = len(run.samples)
        run.wait_for(lambda: len(run.samples) >= count + 20)
    kinds = [kind for kind, _ in run.events]
    assert kinds[:3] == ["connected", "disconnected", "connected"]
    assert run.events[2][1]["connection"] == 2
