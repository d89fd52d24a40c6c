"""The claims the docs make in numbers (tests/test_doc_numbers.py): what a claim is, and readers of the code's
constants that claims use, in Python, C and JavaScript.

A claim is a phrase of a doc (whitespace as in one line) and a function giving the numbers in it, in order,
from the product's constants or a formula over them. COVERED lists the docs whose every number with a unit
must be a claim (tests/doc_claims_apps.py, tests/doc_claims_wire.py); a doc joins it once its figures are
bound (or moved to a generated results file).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COVERED = [
    "host/SOCKET_API.md",
    "firmware/PROTOCOL.md",
    "host/README.md",
    "models/DATASET.md",
    "benchmarks/README.md",
    "view/README.md",
    "DEVELOPERS.md",
    "README.md",
    "firmware/README.md",
    "calibration/JIG.md",
    "calibration/README.md",
]


@dataclass(frozen=True)
class Claim:
    doc: str
    phrase: str
    values: Callable[[], tuple[float, ...]]
    source: str


def module(name: str):
    """shapesense.<name>, imported."""
    return importlib.import_module(f"shapesense.{name}")


def pc():
    """The protocol's generated constants (host/protocol_constants.py)."""
    return module("host.protocol_constants")


def firmware_constant(name: str) -> float:
    """A constant of the firmware's sources (`NAME = value;`) or its Makefile (`-DNAME=value`, `NAME := value`)."""
    texts = [p.read_text() for p in sorted((ROOT / "firmware" / "src").rglob("*")) if p.suffix in (".h", ".cpp")]
    texts.append((ROOT / "firmware" / "Makefile").read_text())
    for pattern in (rf"\b{name}\s*=\s*(\d+)\s*;", rf"-D{name}=(\d+)", rf"^{name}\s*:=\s*(\d+)"):
        for text in texts:
            found = re.search(pattern, text, re.MULTILINE)
            if found:
                return float(found.group(1))
    raise LookupError(f"no firmware constant {name}")


def c_define(file: str, name: str) -> float:
    """`#define NAME value` in a C file of the tree."""
    found = re.search(rf"^#define {name} (\d+)", (ROOT / file).read_text(), re.MULTILINE)
    if not found:
        raise LookupError(f"no #define {name} in {file}")
    return float(found.group(1))


def js_constant(name: str, file: str = "view/static/view.js") -> float:
    """A constant of the live view's JavaScript (`const NAME = value` or `NAME = value` in a const list)."""
    found = re.search(rf"\b{name}\s*=\s*(-?\d+(?:\.\d+)?)", (ROOT / file).read_text())
    if not found:
        raise LookupError(f"no constant {name} in {file}")
    return float(found.group(1))


def adc_clock_hz() -> float:
    """The analog backend's ADC clock: F_CPU over the prescaler its ADPS bits select (ATmega328P, Table 24-5)."""
    line = next(x for x in (ROOT / "firmware/src/analog_bank.cpp").read_text().splitlines() if "ADCSRA =" in x)
    bits = sum(1 << b for b, name in enumerate(("ADPS0", "ADPS1", "ADPS2")) if f"_BV({name})" in line)
    return firmware_constant("F_CPU") / max(2, 1 << bits)


def watchdog_s() -> float:
    """The firmware's watchdog period, from the WDTO_ constant app.cpp enables."""
    found = re.search(r"wdt_enable\(WDTO_(\d+)MS\)", (ROOT / "firmware/src/app.cpp").read_text())
    return float(found.group(1)) / 1000


def asserted_constant(file: str, name: str) -> tuple[float, ...]:
    """A module-level tuple or number a test asserts with (`NAME = (a, b)` or `NAME = a`)."""
    found = re.search(rf"^{name} = \(?([-\d., ]+)\)?", (ROOT / file).read_text(), re.MULTILINE)
    return tuple(float(v) for v in found.group(1).split(",") if v.strip())
