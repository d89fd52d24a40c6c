"""`make bench` (view): what the live 3-D view costs and how much of the 80 Hz stream a real page shows.

The twin's virtual patch (80 frames/s), a real `shapesense run` and a real `shapesense view`, each its own
process, and Debian's headless Chromium on the page (WebGL on the CPU). Per run: the view server's CPU
(% of one core, /proc), the daemon's in the same window for scale, and what the page observed: shapes
received, shapes applied to the geometry and frames drawn per second, and the latency from the daemon's
arrival time of the frame to the page's handling of it (median, p95). A second window with no page open
gives the server's idle cost (connected to the daemon, forwarding to nobody).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from shapesense.benchmarks.daemon import proc_cpu_s
from shapesense.host.registry import SHIPPED_BASE_MODEL

WINDOW_S = 10.0
TARGET_UPDATES_PER_S = 60  # shapes the page applies a second
RATE_HZ = 80.0  # the virtual patch's frame rate
TARGET_VIEW_CPU_PERCENT = 5.0  # the view server's CPU with a page open, % of a core


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _window(processes: dict[str, int], seconds: float, during=None) -> dict:
    """CPU % of a core of each process over `seconds` (calling during() every 0.1 s, if given)."""
    before = {k: proc_cpu_s(pid) for k, pid in processes.items()}
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        if during:
            during()
        time.sleep(0.1)
    elapsed = time.monotonic() - t0
    return {k: round(100 * (proc_cpu_s(pid) - before[k]) / elapsed, 2) for k, pid in processes.items()}


def run_benchmark(quick: bool = False) -> dict:
    """The view server's CPU with and without a page, and what headless Chromium's page observed."""
    from shapesense.host.run_cli import spawn_daemon
    from shapesense.sim.devices.virtual_device import VirtualPatch
    from shapesense.view.browser import headless_chromium, page_state

    seconds = 4.0 if quick else WINDOW_S
    with tempfile.TemporaryDirectory(prefix="shapesense-view-bench-") as tmp:
        tmp = Path(tmp)
        patch = VirtualPatch(tmp / "tty", rate_hz=RATE_HZ, seed=3, patch_id="BENCH").start()
        daemon = spawn_daemon(tmp / "tty", tmp / "s.sock", SHIPPED_BASE_MODEL, tmp, log=tmp / "daemon.log")
        port = _free_port()
        view = subprocess.Popen(
            [sys.executable, "-m", "shapesense.main", "view", "--socket", str(tmp / "s.sock"), "--http",
             f"127.0.0.1:{port}"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        browser = None
        try:
            if not view.stdout.readline().startswith("view: "):
                raise RuntimeError("shapesense view did not start")
            time.sleep(1.0)
            idle = _window({"view": view.pid, "daemon": daemon.pid}, seconds / 2)
            browser = headless_chromium()
            browser.get(f"http://127.0.0.1:{port}/")
            deadline = time.monotonic() + 30
            while (page_state(browser, "applied") or 0) < 40:
                if time.monotonic() > deadline:
                    raise RuntimeError("the page showed no shapes within 30 s")
                time.sleep(0.1)
            time.sleep(1.0)
            counts0 = {k: page_state(browser, k) for k in ("received", "applied", "rendered")}
            latencies: list[float] = []
            t0 = time.monotonic()
            cpu = _window(
                {"view": view.pid, "daemon": daemon.pid},
                seconds,
                lambda: latencies.append(page_state(browser, "latencyMs")),
            )
            elapsed = time.monotonic() - t0
            counts1 = {k: page_state(browser, k) for k in ("received", "applied", "rendered")}
            errors = [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]
        finally:
            if browser is not None:
                browser.quit()
            view.terminate()
            daemon.terminate()
            view.wait(timeout=10)
            daemon.wait(timeout=10)
            patch.stop()
    per_s = {k: round((counts1[k] - counts0[k]) / elapsed, 1) for k in counts0}
    lat = np.array([v for v in latencies if v is not None])
    return {
        "rate_hz": RATE_HZ,
        "window_s": seconds,
        "page": {
            "shapes_received_per_s": per_s["received"],
            "shapes_applied_per_s": per_s["applied"],
            "frames_drawn_per_s": per_s["rendered"],
            "latency_ms": {"median": round(float(np.median(lat)), 1), "p95": round(float(np.percentile(lat, 95)), 1)},
            "console_errors": errors,
        },
        "cpu_percent_of_a_core": {"view_with_page": cpu["view"], "daemon": cpu["daemon"]},
        "cpu_percent_idle": {"view_no_page": idle["view"], "daemon": idle["daemon"]},
        "targets": {"page_updates_per_s": TARGET_UPDATES_PER_S, "view_cpu_percent": TARGET_VIEW_CPU_PERCENT},
    }


def summary(result: dict) -> str:
    """The figures as text."""
    page, cpu, idle = result["page"], result["cpu_percent_of_a_core"], result["cpu_percent_idle"]
    return (
        f"page (headless Chromium): {page['shapes_received_per_s']} shapes/s received, "
        f"{page['shapes_applied_per_s']} applied, {page['frames_drawn_per_s']} frames drawn/s "
        f"(target ≥ {TARGET_UPDATES_PER_S} updates/s); latency from the daemon median"
        f" {page['latency_ms']['median']} ms, "
        f"p95 {page['latency_ms']['p95']} ms; console errors {len(page['console_errors'])}\n"
        f"view server CPU {cpu['view_with_page']} % of a core with the page (target < {TARGET_VIEW_CPU_PERCENT:g} %), "
        f"{idle['view_no_page']} % with none; the daemon {cpu['daemon']} % in the same window"
    )
