"""The apps' docs in numbers: host/SOCKET_API.md, host/README.md, view/README.md, models/DATASET.md,
benchmarks/README.md (tests/doc_claim.py)."""

from __future__ import annotations

import re

from doc_claim import ROOT, Claim, js_constant, module, pc

SOCKET_API = "host/SOCKET_API.md"


def _socket():
    from shapesense.host import clock_sync, frozen_channels, point_grid, socket_session
    from shapesense.sim.physics import plate

    return clock_sync, frozen_channels, point_grid, socket_session, plate


def claims() -> list[Claim]:
    """Every claim of these docs."""
    return (
        [
            Claim(
                SOCKET_API,
                "within the last 0.5 s (`MAX_UNREAD_S`",
                lambda: (_socket()[3].MAX_UNREAD_S,),
                "host/socket_session.py",
            ),
            Claim(
                SOCKET_API,
                "as long as it reads at least every 0.5 s (`MAX_UNREAD_S`)",
                lambda: (_socket()[3].MAX_UNREAD_S,),
                "host/socket_session.py",
            ),
            Claim(
                SOCKET_API,
                "column by column along the 65 mm side, 4 points per column (point k, 1-based, is column (k − 1) // 4,"
                " row (k − 1) % 4), 12 mm apart. x runs along the 65 mm side (the direction the column index grows),"
                " y along the 53 mm side",
                lambda: (
                    _socket()[4].PLATE_LENGTH_MM,
                    _socket()[2].SPACING_MM,
                    _socket()[4].PLATE_LENGTH_MM,
                    _socket()[4].PLATE_WIDTH_MM,
                ),
                "sim/physics/plate.py's plate, host/point_grid.py's spacing",
            ),
            Claim(
                SOCKET_API,
                "The daemon pings the patch every 0.2 s",
                lambda: (_socket()[0].PING_PERIOD_S,),
                "clock_sync.py",
            ),
            Claim(
                SOCKET_API,
                "| `points` | 20 × [x, y, z]",
                lambda: (_socket()[2].COLUMNS * _socket()[2].ROWS,),
                "host/point_grid.py",
            ),
            Claim(
                SOCKET_API,
                "channels whose reading has not changed for 0.5 s",
                lambda: (_socket()[1].HOLD_S,),
                "host/frozen_channels.py",
            ),
            Claim(
                SOCKET_API,
                "valid within ±35.8 min of the reference",
                lambda: (2**31 / 60e6,),
                "a signed 32-bit µs count",
            ),
        ]
        + _host_readme()
        + _view_readme()
        + _others()
    )


def _host_readme() -> list[Claim]:
    doc = "host/README.md"
    health, bench = module("host.gauge_health"), module("benchmarks.gauge_health")
    daemon, soak, fresh = (
        module("benchmarks.daemon"),
        module("benchmarks.daemon_soak"),
        module("benchmarks.freshness"),
    )
    return [
        Claim(
            doc,
            "three 10 s runs per case (1 and 50 clients at 80 Hz)",
            lambda: (daemon.RUN_S, daemon.RATE_HZ),
            "benchmarks/daemon.py",
        ),
        Claim(doc, "(the 250000-baud line carries", lambda: (pc().BAUD_RATE,), "BAUD_RATE"),
        Claim(
            doc,
            "| 600 s at 80 Hz, 100 watching clients, line faults (flipped bits, garbage bursts), the patch unplugged"
            " for a second every minute, a client flooding 20 000 requests every 30 s",
            lambda: (soak.SOAK_S, soak.RATE_HZ, soak.FLOOD_EVERY_S),
            "benchmarks/daemon_soak.py",
        ),
        Claim(doc, "a real daemon at 80 Hz on the Unix socket", lambda: (fresh.RATE_HZ,), "benchmarks/freshness.py"),
        Claim(
            doc,
            "(each HX711 on its own clock, 80/s ± 2 %)",
            lambda: (100 * bench.CLOCK_SPREAD,),
            "benchmarks/gauge_health.py CLOCK_SPREAD",
        ),
        Claim(
            doc,
            "started at 8 s of motion on array c, seconds to the first frame that names it per channel; false flags"
            " in 600 s of fault-free motion",
            lambda: (bench.FAULT_AT_S, bench.FAULT_FREE_S),
            "benchmarks/gauge_health.py",
        ),
        Claim(doc, "no frame lost at 80 Hz to any client", lambda: (fresh.RATE_HZ,), "the streams' rate"),
        Claim(
            doc,
            "at most 45 ms old at p99 (POLL: 15 ms;",
            lambda: (fresh.TARGET_P99_MS["newest waiting"], fresh.TARGET_P99_MS["POLL"]),
            "benchmarks/freshness.py TARGET_P99_MS",
        ),
        Claim(
            doc,
            "a gauge failure named within 1 s, and no false flag in a healthy run. A lost bond is named later, by"
            " its 3 s rule",
            lambda: (bench.TARGET_NAMED_S, health.LOST_WINDOW_S),
            "benchmarks/gauge_health.py TARGET_NAMED_S, host/gauge_health.py LOST_WINDOW_S",
        ),
        Claim(
            doc,
            "(more than 4× the channel's largest step of the last 5 s and 200 000 counts: a bend reaches the limit"
            " in steps, a short jumps there), `saturated` after 0.1 s, and any other spell at the limit after 3 s",
            lambda: (
                health.JUMP_STEPS,
                health.LONG_WINDOW_S,
                health.JUMP_FLOOR_COUNTS,
                health.SATURATED_JUMP_S,
                health.SATURATED_HOLD_S,
            ),
            "host/gauge_health.py",
        ),
        Claim(
            doc,
            "the commissioned noise plus 5 % of the median frame-to-frame step",
            lambda: (100 * health.NOISY_STEP_FRACTION,),
            "host/gauge_health.py NOISY_STEP_FRACTION",
        ),
        Claim(
            doc,
            "a gauge that moved 200 σ within the last 30 s stays within noise for 3 s",
            lambda: (health.LOST_MEMORY_S, health.LOST_WINDOW_S),
            "host/gauge_health.py",
        ),
    ]


def _view_readme() -> list[Claim]:
    doc = "view/README.md"
    server, bench = module("view.server"), module("benchmarks.view")
    return [
        Claim(
            doc,
            "(−3 mm blue … +3 mm red",
            lambda: (-js_constant("Z_RANGE_MM"), js_constant("Z_RANGE_MM")),
            "view.js Z_RANGE_MM",
        ),
        Claim(
            doc,
            "a 10 mm floor grid",
            lambda: (js_constant("GRID_SIZE_MM") / js_constant("GRID_DIVISIONS"),),
            "view.js's floor grid",
        ),
        Claim(doc, "the server reconnects every 0.5 s", lambda: (server.RECONNECT_S,), "view/server.py RECONNECT_S"),
        Claim(
            doc,
            "(every 0.25–2 s)",
            lambda: (js_constant("RETRY_FIRST_MS") / 1000, js_constant("RETRY_MAX_MS") / 1000),
            "view.js's reconnect back-off",
        ),
        Claim(doc, "10 s windows)", lambda: (bench.WINDOW_S,), "benchmarks/view.py WINDOW_S"),
        Claim(
            doc,
            "the view server under 5 % of a core",
            lambda: (bench.TARGET_VIEW_CPU_PERCENT,),
            "benchmarks/view.py",
        ),
        Claim(
            doc, "(held flat for 9 s, then moving)", lambda: (_view_test_rest_s(),), "tests/view/test_view.py REST_S"
        ),
    ]


def _view_test_rest_s() -> float:
    found = re.search(r"^REST_S = (\d+(?:\.\d+)?)", (ROOT / "tests/view/test_view.py").read_text(), re.MULTILINE)
    return float(found.group(1))


def _others() -> list[Claim]:
    plate = module("sim.physics.plate")
    soak = module("benchmarks.daemon_soak")
    return [
        Claim(
            "models/DATASET.md",
            "x along the patch's 65 mm side, y along its 53 mm side",
            lambda: (plate.PLATE_LENGTH_MM, plate.PLATE_WIDTH_MM),
            "sim/physics/plate.py",
        ),
        Claim(
            "benchmarks/README.md",
            "| 600 s at 80 Hz with 100 watching clients",
            lambda: (soak.SOAK_S, soak.RATE_HZ),
            "benchmarks/daemon_soak.py",
        ),
    ]
