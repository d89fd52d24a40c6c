"""The apps' docs' counts (tests/doc_counts.py): host/SOCKET_API.md, host/README.md, view/README.md."""

from __future__ import annotations

import inspect
import re

from doc_claim import ROOT, Count, js_constant, module


def _default(function, name: str):
    return inspect.signature(function).parameters[name].default


def apps_counts() -> list[Count]:
    """The counts of view/README.md and host/README.md."""
    grid, view_bench, view_server = module("host.point_grid"), module("benchmarks.view"), module("view.server")
    daemon, soak, fresh = module("benchmarks.daemon"), module("benchmarks.daemon_soak"), module("benchmarks.freshness")
    server, health = module("host.socket_server"), module("host.gauge_health")
    zoom = [float(v) for v in re.findall(r'<option value="(\d+)">', (ROOT / "view/static/index.html").read_text())]
    label_hz = 1000 / js_constant("LABEL_PERIOD_MS")
    return [
        Count(
            "view/README.md", "z can be drawn ×3 or ×10), the 20 points", lambda: (*zoom[1:], grid.POINTS), "index.html"
        ),
        Count("view/README.md", "points relative to point 11, z up", lambda: (grid.ORIGIN + 1,), "host/point_grid.py"),
        Count("view/README.md", "(64 queued at most)", lambda: (view_server.PAGE_QUEUE,), "view/server.py PAGE_QUEUE"),
        Count("view/README.md", "virtual patch at 80 frames/s", lambda: (view_bench.RATE_HZ,), "benchmarks/view.py"),
        Count(
            "view/README.md", "at least 60 a second", lambda: (view_bench.TARGET_UPDATES_PER_S,), "benchmarks/view.py"
        ),
        Count("view/README.md", "moved at most 15 times a second", lambda: (label_hz,), "view.js LABEL_PERIOD_MS"),
        Count(
            "host/README.md", "into onnxruntime (1 thread, no spinning)", lambda: (_ort_threads(),), "host/inference.py"
        ),
        Count("host/README.md", "Unix socket 0660", lambda: (int(oct(server.SOCKET_MODE)[2:]),), "SOCKET_MODE"),
        Count("host/README.md", "(SOCKET_API.md, 1.9)", lambda: (float(server.API_VERSION),), "API_VERSION"),
        Count("host/README.md", "(1 and 50 clients at 80 Hz)", lambda: daemon.CLIENTS, "benchmarks/daemon.py CLIENTS"),
        Count(
            "host/README.md", "asks for up to 1500 frames/s", lambda: (max(daemon.SWEEP_HZ),), "benchmarks/daemon.py"
        ),
        Count("host/README.md", "line carries 781)", lambda: (daemon.SERIAL_LIMIT_FPS,), "benchmarks/daemon.py"),
        Count("host/README.md", ", 100 watching clients, line", lambda: (soak.CLIENTS,), "benchmarks/daemon_soak.py"),
        Count("host/README.md", "a client flooding 20 000 requests", lambda: (soak.FLOOD_REQUESTS,), "daemon_soak.py"),
        Count(
            "host/README.md",
            "32 plain clients at once reading at 25 or 12 reads a second",
            lambda: (2 * 2 * len(fresh.READ_RATES) * len(fresh.KINDS), *fresh.READ_RATES),
            "benchmarks/freshness.py: two transports, full and compact, READ_RATES, KINDS",
        ),
        Count("host/README.md", "a gauge that moved 200 σ", lambda: (health.MOVED_SIGMAS,), "host/gauge_health.py"),
    ]


def socket_api_counts() -> list[Count]:
    """The counts of host/SOCKET_API.md, from the daemon's constants."""
    server, session, json_rules = (
        module("host.socket_server"),
        module("host.socket_session"),
        module("host.socket_json"),
    )
    grid, pc, channel, run = (
        module("host.point_grid"),
        module("host.protocol_constants"),
        module("host.patch_channel"),
        module("host.run_cli"),
    )
    soak, fresh, device = (
        module("benchmarks.daemon_soak"),
        module("benchmarks.freshness"),
        module("sim.devices.virtual_device"),
    )
    shape = (ROOT / "host" / "shape_message.py").read_text()
    point_decimals = int(re.search(r"%\.(\d)f,%", shape).group(1))
    strain_decimals = int(re.search(r'"%\.(\d)f"\] \* 6', shape).group(1))
    a = "host/SOCKET_API.md"
    return [
        Count(a, "# ShapeSense socket API, version 1.9", lambda: (float(server.API_VERSION),), "API_VERSION"),
        Count(a, "mode 0660, so members", lambda: (int(oct(server.SOCKET_MODE)[2:]),), "SOCKET_MODE"),
        Count(a, "Lines longer than 64 KiB", lambda: (server.MAX_LINE / 1024,), "MAX_LINE"),
        Count(a, "integers of more than 18 digits", lambda: (json_rules.MAX_INT_DIGITS,), "socket_json.py"),
        Count(a, "(a string of at most 64 characters", lambda: (server.MAX_ID_CHARS,), "MAX_ID_CHARS"),
        Count(a, "While 64 replies wait", lambda: (session.QUEUE_EVENTS,), "QUEUE_EVENTS"),
        Count(a, "(20 000 lines in one write)", lambda: (soak.FLOOD_REQUESTS,), "the soak's flood"),
        Count(
            a,
            "a budget of 2000 requests per second on average (bursts of 200;",
            lambda: (session.REQUEST_RATE, session.REQUEST_RATE / 10),
            "REQUEST_RATE",
        ),
        Count(
            a, "events once 256 lines wait for it", lambda: (session.MAX_BROADCAST_BACKLOG,), "MAX_BROADCAST_BACKLOG"
        ),
        Count(
            a,
            "(default 256, lowered to the descriptor limit minus 32",
            lambda: (server.MAX_CLIENTS, run.RESERVED_DESCRIPTORS),
            "socket_server, run_cli",
        ),
        Count(a, "seconds (default 300)", lambda: (server.IDLE_TIMEOUT_S,), "IDLE_TIMEOUT_S"),
        Count(a, "one that leaves 64 replies unread", lambda: (session.QUEUE_EVENTS,), "QUEUE_EVENTS"),
        Count(
            a,
            "the 20 feature points of the checkerboard in mm, relative to point 11: the model estimates all 20",
            lambda: (grid.POINTS, grid.ORIGIN + 1, grid.POINTS),
            "point_grid",
        ),
        Count(a, "for a shape pinned at point 11)", lambda: (grid.ORIGIN + 1,), "point_grid"),
        Count(a, "so point 11 reads near", lambda: (grid.ORIGIN + 1,), "point_grid"),
        Count(
            a,
            "4 points per column (point k, 1-based, is column (k − 1) // 4, row (k − 1) % 4)",
            lambda: (grid.ROWS, 1, 1, grid.ROWS, 1, grid.ROWS),
            "point_grid ROWS",
        ),
        Count(
            a,
            "The patch streams 80 shapes a second",
            lambda: (_default(device.VirtualPatch, "rate_hz"),),
            "the HX711s' 80/s",
        ),
        Count(
            a, "full and compact shapes, 25 and 12 reads a second", lambda: fresh.READ_RATES, "benchmarks/freshness.py"
        ),
        Count(a, "0 < rate ≤ 1000, optional", lambda: (0, session.MAX_WATCH_RATE), "MAX_WATCH_RATE"),
        Count(a, "at most 2 saved up)", lambda: (session.RATE_BURST,), "RATE_BURST"),
        Count(a, "averages the next 40 frames", lambda: (channel.TARE_FRAMES,), "TARE_FRAMES"),
        Count(a, "when the 40 frames are in", lambda: (channel.TARE_FRAMES,), "TARE_FRAMES"),
        Count(a, "the id: 1 to 16 of", lambda: (1, pc.PATCH_ID_BYTES), "PATCH_ID_BYTES"),
        Count(a, "+1 per frame, wraps at 65536", lambda: (2 ** (8 * 2),), "seq: u16 (PROTOCOL.md)"),
        Count(
            a, "mm to 4 decimals, relative to point 11", lambda: (point_decimals, grid.ORIGIN + 1), "shape_message.py"
        ),
        Count(a, "(column by column, 4 per column), mm", lambda: (grid.ROWS,), "point_grid ROWS"),
        Count(a, "| `strain_raw` | 6 ints |", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(
            a,
            "| `strain` | 6 floats, or null | the model's normalised input (after tare), 5 decimals",
            lambda: (pc.CHANNELS, strain_decimals),
            "shape_message.py",
        ),
        Count(a, "the frame's 6-bit channel masks", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(a, "| `health` | 6 strings | each gauge channel", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(a, "| `health` | 6 strings | on `health` and `state`", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(a, "| `tare_counts` | 6 floats or null | the tare in use", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(a, "| `health` | 6 strings | each channel's health now", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(a, "over the last 2000 batches", lambda: (channel.LATENCY_WINDOW,), "LATENCY_WINDOW"),
        Count(
            a, "watchers that had 256 lines unread", lambda: (session.MAX_BROADCAST_BACKLOG,), "MAX_BROADCAST_BACKLOG"
        ),
        Count(a, "| string, 6 numbers or null | on `done`", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(a, "the line is longer than 64 KiB (discarded)", lambda: (server.MAX_LINE / 1024,), "MAX_LINE"),
    ]


def _ort_threads() -> int:
    text = (ROOT / "host" / "inference.py").read_text()
    return int(text.split("options.intra_op_num_threads = ", 1)[1].split()[0])
