"""The browser view, end to end: the virtual patch, the daemon, `shapesense view`'s server and a real headless
Chromium (Debian's chromium and chromium-driver through Selenium; `make setup` installs them)."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_helpers import DaemonThread, LineClient
from shapesense.host.daemon import DaemonConfig
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.sim.devices.virtual_device import VirtualPatch
from shapesense.view.browser import headless_chromium, page_state
from shapesense.view.view_cli import parse_http, serve

pytestmark = pytest.mark.slow  # trains models, renders or drives a browser: not in make test-fast

ARTEFACTS = Path(__file__).resolve().parents[2] / "build" / "test-artifacts"
REST_S = 9.0  # the patch is held flat this long (the "still" check), then moves


class ViewThread:
    """`shapesense view`'s server on its own event loop in a thread."""

    def __init__(self, target: str):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.target, self.url, self.started = target, None, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.task = self.loop.create_task(serve(self.target, "127.0.0.1", self.port, self._on_started))
        try:
            self.loop.run_until_complete(self.task)
        except asyncio.CancelledError:
            pass

    def _on_started(self, url: str) -> None:
        self.url = url
        self.started.set()

    def __enter__(self) -> ViewThread:
        self.thread.start()
        assert self.started.wait(10), "the view server did not start"
        return self

    def __exit__(self, *exc) -> None:
        self.loop.call_soon_threadsafe(self.task.cancel)
        self.thread.join(timeout=10)


@pytest.fixture
def browser(tmp_path):
    try:
        browser = headless_chromium(download_dir=tmp_path)
    except RuntimeError as exc:
        pytest.fail(str(exc))
    yield browser
    browser.quit()


_state = page_state


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _canvas(browser) -> np.ndarray:
    """The scene's pixels (H, W, 3) from a screenshot of the page."""
    import cv2

    png = np.frombuffer(browser.get_screenshot_as_png(), np.uint8)
    image = cv2.imdecode(png, cv2.IMREAD_COLOR)
    rect = browser.execute_script("const r = document.querySelector('#scene canvas').getBoundingClientRect();"
                                  "return [r.left, r.top, r.width, r.height];")  # fmt: skip
    x, y, w, h = (int(v) for v in rect)
    return image[y : y + h, x : x + w].astype(np.int16)


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels that changed visibly (more than 24 levels in a channel)."""
    return float((np.abs(a - b).max(axis=2) > 24).mean())


def test_http_is_loopback_unless_allowed():
    assert parse_http("127.0.0.1:8765", False) == ("127.0.0.1", 8765)
    assert parse_http("[::1]:9000", False) == ("[::1]", 9000)
    with pytest.raises(ValueError, match="loopback"):
        parse_http("0.0.0.0:8765", False)
    assert parse_http("0.0.0.0:8765", True) == ("0.0.0.0", 8765)
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_http("8765", False)


def test_the_view_server_gives_the_page_the_points_numbering_from_its_one_home(tmp_path):
    import json
    import urllib.request

    from shapesense.host import point_grid

    with ViewThread(str(tmp_path / "no-daemon.sock")) as view:
        grid = json.loads(urllib.request.urlopen(view.url.rstrip("/") + "/grid", timeout=5).read())
    assert grid == {"columns": point_grid.COLUMNS, "rows": point_grid.ROWS, "spacing_mm": point_grid.SPACING_MM,
                    "origin": point_grid.ORIGIN}  # fmt: skip
    script = (Path(__file__).resolve().parents[2] / "view" / "static" / "view.js").read_text()
    assert "fetch('/grid')" in script and "COLUMNS = 5" not in script  # the page repeats no grid of its own


def test_the_page_shows_every_shape_follows_the_patch_and_survives_a_daemon_restart(tmp_path, browser):
    sock = tmp_path / "run" / "s.sock"
    cfg = DaemonConfig(str(tmp_path / "tty"), sock, SHIPPED_BASE_MODEL, None, tmp_path / "state")
    patch = VirtualPatch(tmp_path / "tty", seed=4, patch_id="VIEW1", rest_s=REST_S)
    with patch, ViewThread(str(sock)) as view:
        first = DaemonThread(cfg)
        first.__enter__()
        try:
            browser.get(view.url)
            _wait(lambda: (_state(browser, "applied") or 0) > 20, 20, "the first shapes in the page")
            load_id = _state(browser, "loadId")
            # still: the patch is held flat, the canvas stays as it is
            assert patch.clock_s() < REST_S - 1.5, "the browser took too long to start for the still check"
            still_a = _canvas(browser)
            time.sleep(0.6)
            still_b = _canvas(browser)
            # every shape the daemon serves at 80/s reaches the page
            r0, p0, t0 = _state(browser, "received"), first.daemon.channel.shapes_published, time.monotonic()
            time.sleep(2.0)
            r1, p1 = _state(browser, "received"), first.daemon.channel.shapes_published
            rate = (r1 - r0) / (time.monotonic() - t0)
            # the numbers shown are the daemon's
            client = LineClient(sock)
            client.send({"class": "INFO"})
            info = client.until(lambda m: m["class"] == "INFO")
            client.close()
            text = {k: browser.find_element("id", k).text for k in ("patch-id", "model-id", "rate", "daemon")}
            # the page's own client (view/static/shapesense-client.js) asks the daemon through the view
            asked = browser.execute_async_script(
                "const done = arguments[arguments.length - 1], c = window.shapesenseView.client;"
                "Promise.all([c.request({class: 'INFO', id: 5}), c.poll(['seq']), c.request({class: 'TARE'})])"
                ".then(done, (e) => done(String(e)));"
            )
            # moving: the canvas changes
            _wait(lambda: patch.clock_s() > REST_S + 0.7, REST_S + 5, "the patch to move")
            moving = [_canvas(browser)]
            for _ in range(3):
                time.sleep(0.4)
                moving.append(_canvas(browser))
            ARTEFACTS.mkdir(parents=True, exist_ok=True)
            browser.save_screenshot(str(ARTEFACTS / "view.png"))
            # pause holds the picture while shapes still arrive; record saves what arrived
            browser.find_element("id", "pause").click()
            applied, received = _state(browser, "applied"), _state(browser, "received")
            time.sleep(0.5)
            assert _state(browser, "applied") == applied and _state(browser, "received") > received + 20
            browser.find_element("id", "pause").click()
            browser.find_element("id", "record").click()
            time.sleep(0.5)
            browser.find_element("id", "record").click()
            recording = _state(browser, "lastRecording")
            # a replug: the daemon reconnects, the page goes on
            patch.unplug()
            time.sleep(0.5)
            patch.plug()
            replugged = _state(browser, "received")
            _wait(lambda: _state(browser, "received") > replugged + 40, 15, "shapes after the replug")
        finally:
            first.__exit__(None, None, None)
        # the daemon restarts: the page says so, then follows the new one without a reload
        _wait(lambda: _state(browser, "daemon") == "disconnected", 10, "the page to see the daemon gone")
        before = _state(browser, "received")
        with DaemonThread(cfg):
            _wait(lambda: _state(browser, "received") > before + 40, 20, "shapes from the restarted daemon")
            assert _state(browser, "daemon") == "connected" and _state(browser, "loadId") == load_id
        errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors
    assert _changed(still_a, still_b) < 0.002, _changed(still_a, still_b)
    steps = [_changed(a, b) for a, b in zip(moving, moving[1:], strict=False)]
    away = max(_changed(still_a, m) for m in moving)  # how far the picture got from the still one
    assert max(steps) > 0.003 and away > 0.01, (steps, away)
    # every shape the daemon published reached the page (the rate itself, on an unloaded machine, is the bench's)
    assert r1 - r0 >= p1 - p0 - 16 and p1 - p0 > 80, (r1 - r0, p1 - p0, rate)  # 16: 0.2 s in flight
    assert asked[0]["class"] == "INFO" and asked[0]["id"] == 5 and asked[0]["patch"]["patch_id"] == "VIEW1"
    assert set(asked[1]) == {"class", "seq"} and asked[2]["code"] == "not_allowed"  # the view is read-only
    assert text["patch-id"] == info["patch"]["patch_id"] == "VIEW1"
    assert text["model-id"] == info["model"]["model_id"] and text["daemon"] == "connected"
    # shapes/s shown: the arrivals of the last second, which after a stall of a loaded machine's browser hold
    # the shapes the socket kept for it too (conflated: at most about a second's worth more), never double
    assert 0 < int(text["rate"]) <= 2 * 80
    assert recording["format"] == "ndjson" and recording["shapes"] >= 20
