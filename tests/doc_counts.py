"""The counts the docs state without a unit (tests/test_doc_counts.py): the numbers of points, gauges, patches,
samples, clients, versions and the like, each bound to the code that decides it.

A count is a phrase of a doc and a function giving, in order, every number in it that has no unit (the
numbers with units are tests/doc_claims_*.py's). DEFINITIONS are phrases whose numbers the doc itself
defines (a format's conventions, another work's figure): the code follows them, nothing to check here.
COUNTED lists the docs whose every unitless number is a count or a definition; a doc joins it once bound.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable
from dataclasses import dataclass

import pytest
from doc_claim import ROOT, module


@dataclass(frozen=True)
class Count:
    doc: str
    phrase: str
    values: Callable[[], tuple[float, ...]]
    source: str


@dataclass(frozen=True)
class Definition:
    doc: str
    phrase: str
    why: str


COUNTED = ["host/APP_GUIDE.md", "DEVELOPERS.md", "models/DATASET.md", "benchmarks/README.md", "README.md"]


def _default(function, name: str):
    return inspect.signature(function).parameters[name].default


def _jig() -> dict:
    return json.loads((ROOT / "calibration" / "jig" / "jig.json").read_text())


def counts() -> list[Count]:
    """Every count of the COUNTED docs."""
    grid, pc, dataset = module("host.point_grid"), module("host.protocol_constants"), module("models.dataset")
    device = module("sim.devices.virtual_device")
    adaptation, soak = module("benchmarks.adaptation"), module("benchmarks.daemon_soak")
    firmware, health, collect = (
        module("benchmarks.firmware"),
        module("benchmarks.gauge_health"),
        module("benchmarks.collect_soak"),
    )
    view_port = int(_default_http().rsplit(":", 1)[1])
    jig = _jig()
    return [
        Count(
            "host/APP_GUIDE.md",
            "The patch streams 80 shapes a second",
            lambda: (_default(device.VirtualPatch, "rate_hz"),),
            "the HX711s' 80/s (the twin's VirtualPatch rate)",
        ),
        Count("DEVELOPERS.md", "3.11 or later", lambda: (_python_floor(),), "pyproject.toml requires-python"),
        Count(
            "DEVELOPERS.md",
            "pytest's exit status 5 (no tests collected)",
            lambda: (int(pytest.ExitCode.NO_TESTS_COLLECTED),),
            "pytest.ExitCode",
        ),
        Count(
            "DEVELOPERS.md",
            "The 10-minute soak is in `make bench`",
            lambda: (firmware.SOAK_S / 60,),
            "benchmarks/firmware.py SOAK_S",
        ),
        Count(
            "models/DATASET.md",
            "# ShapeSense dataset format, version 1",
            lambda: (dataset.VERSION,),
            "models/dataset.py VERSION",
        ),
        Count("models/DATASET.md", "| `strain_counts` | (N, 6) int32", lambda: (pc.CHANNELS,), "CHANNELS"),
        Count(
            "models/DATASET.md",
            "| `points_mm` | (N, 20, 3) float32",
            lambda: (grid.POINTS, 3),
            "host/point_grid.py POINTS; x, y, z",
        ),
        Count("models/DATASET.md", "(column by column, 4 per column)", lambda: (grid.ROWS,), "host/point_grid.py ROWS"),
        Count(
            "models/DATASET.md",
            "relative to point 11 (so row 10 is all zero)",
            lambda: (grid.ORIGIN + 1, grid.ORIGIN),
            "host/point_grid.py ORIGIN",
        ),
        Count(
            "benchmarks/README.md",
            "the 10-minute soak with HX711",
            lambda: (firmware.SOAK_S / 60,),
            "benchmarks/firmware.py SOAK_S",
        ),
        Count(
            "benchmarks/README.md",
            "with 100 watching clients",
            lambda: (soak.CLIENTS,),
            "benchmarks/daemon_soak.py CLIENTS",
        ),
        Count(
            "benchmarks/README.md",
            "false flags in a 10-minute healthy run",
            lambda: (health.FAULT_FREE_S / 60,),
            "benchmarks/gauge_health.py FAULT_FREE_S",
        ),
        Count(
            "benchmarks/README.md",
            "b, c, d and 20 random patches, 50/170/510 samples",
            lambda: (adaptation.RANDOM_ARRAYS, *adaptation.SAMPLES),
            "benchmarks/adaptation.py",
        ),
        Count(
            "benchmarks/README.md",
            "the adaptation time targets on 510 samples",
            lambda: (adaptation.SAMPLES[-1],),
            "benchmarks/adaptation.py SAMPLES",
        ),
        Count(
            "benchmarks/README.md",
            "a 2000-sample collection",
            lambda: (collect.SAMPLES,),
            "benchmarks/collect_soak.py SAMPLES",
        ),
        Count(
            "README.md", "relative to point 11, with no camera", lambda: (grid.ORIGIN + 1,), "host/point_grid.py ORIGIN"
        ),
        Count(
            "README.md",
            "the camera commissioning collects 1500 distinct ones by default, the printed jig 36 presses",
            lambda: (_commission_samples(), len(jig["formers"]) * jig["presses"]),
            "commission --samples; calibration/jig/jig.json",
        ),
        Count("README.md", "(http://127.0.0.1:8765/;", lambda: (view_port,), "shapesense view --http's default"),
        Count("README.md", "its 20 points numbered", lambda: (grid.POINTS,), "host/point_grid.py POINTS"),
        Count(
            "README.md",
            "three times each, about 4 minutes",
            lambda: (len(jig["formers"]) * jig["presses"] * (jig["hold_s"] + jig["move_s"]) / 60,),
            "calibration/jig/jig.json: formers × presses × (hold + move)",
        ),
    ]


DEFINITIONS = [
    Definition("models/DATASET.md", "bending level 1..5, 0 flat, -1 unknown", "the format's level codes"),
    Definition("README.md", "about 500 stereo-camera-labelled ones in the paper", "the paper's figure"),
]


def _default_http() -> str:
    import argparse

    parser = argparse.ArgumentParser()
    module("view.view_cli").configure(parser)
    return parser.parse_args([]).http


def _commission_samples() -> int:
    import argparse

    parser = argparse.ArgumentParser()
    module("calibration.commission_cli").configure(parser)
    return next(a.default for a in parser._actions if a.dest == "samples")


def _python_floor() -> float:
    text = (ROOT / "pyproject.toml").read_text()
    return float(text.split('requires-python = ">=', 1)[1].split('"', 1)[0])
