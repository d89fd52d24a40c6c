"""A number a doc states is generated or checked: every figure with a unit in the docs below is a claim of
tests/doc_claims.py, and each claim's numbers are what the code says (its constants, or a formula over them).

A doc sentence that drifts from the code fails here: the phrase is gone (reworded: update the claim), a
number in it differs from the code's (the doc is wrong, or the code changed), or a new number has no claim
(bind it to the code, move a measured figure to a generated results file, or drop it).
"""

from __future__ import annotations

import re
from pathlib import Path

import doc_claims_apps
import doc_claims_calibration
import doc_claims_models
import doc_claims_sim
import doc_claims_wire
import pytest
from doc_claim import COVERED, NOT_YET, UNBOUND

CLAIMS = doc_claims_apps.claims() + doc_claims_wire.claims() + doc_claims_calibration.claims()
CLAIMS += doc_claims_calibration.readme_claims() + doc_claims_sim.claims() + doc_claims_models.claims()

ROOT = Path(__file__).resolve().parents[1]
UNIT = r"(?:mm|ms|s|%|B|kB|KB|MB|GB|×|Hz|µs|us|SPS|min|counts|baud|bytes?|px|kHz|MHz|µε|Ω)"
CODE_SPAN = re.compile(r"`[^`]*`")
NUMBER = re.compile(rf"(?<![\w.·/^−+-])([−+-]?\d+(?:[  ]\d{{3}})*(?:\.\d+)?)(?=(?:–\d+(?:\.\d+)?)?[\s-]?{UNIT}(?!\w))")


def text_of(doc: str) -> str:
    """The doc's text with its whitespace runs made single spaces (a claim may span a line break)."""
    return " ".join((ROOT / doc).read_text(encoding="utf-8").split())


def numbers_in(text: str) -> list[tuple[int, float, int]]:
    """(position, value, decimals) of every number followed by a unit, outside `code spans` (examples)."""
    found = []
    masked = CODE_SPAN.sub(lambda m: " " * len(m.group()), text)
    for m in NUMBER.finditer(masked):
        digits = m.group(1).replace(" ", "").replace(" ", "").replace("−", "-").lstrip("+")
        decimals = len(digits.split(".")[1]) if "." in digits else 0
        found.append((m.start(1), float(digits), decimals))
    return found


def agrees(stated: float, decimals: int, value: float) -> bool:
    """Whether the code's value, rounded as the doc prints it, is the stated number."""
    return abs(stated - value) <= 0.5 * 10.0**-decimals + 1e-9


def checked_spans(doc: str, text: str, bound: list, numbers) -> tuple[list[tuple[int, int]], list[str]]:
    """Where each claim or count of `bound` (phrase, values(), source) stands in the doc's text, and the numbers
    (as `numbers` finds them in its phrase) that are not the code's; fails when a phrase is gone or not unique,
    or states another count of numbers than its values."""
    spans, wrong = [], []
    for item in bound:
        at = text.find(item.phrase)
        assert at >= 0, f"{doc}: the phrase is gone (reworded?): {item.phrase!r}"
        assert text.find(item.phrase, at + 1) < 0, f"{doc}: the phrase is not unique: {item.phrase!r}"
        spans.append((at, at + len(item.phrase)))
        stated, values = numbers(item.phrase), item.values()
        assert len(stated) == len(values), f"{doc}: {item.phrase!r} states {len(stated)} numbers, the code {values}"
        wrong += [
            f"{item.phrase!r}: {s:g} stated, the code says {v:g} ({item.source})"
            for (_, s, d), v in zip(stated, values, strict=True)
            if not agrees(s, d, v)
        ]
    return spans, wrong


@pytest.mark.parametrize("doc", COVERED)
def test_every_number_in_the_doc_is_a_claim_that_holds(doc):
    text = text_of(doc)
    spans, wrong = checked_spans(doc, text, [c for c in CLAIMS if c.doc == doc], numbers_in)
    assert not wrong, f"{doc}: numbers that are not the code's: {wrong}"
    unclaimed = [
        text[max(0, pos - 40) : pos + 20] for pos, _, _ in numbers_in(text) if not any(a <= pos < b for a, b in spans)
    ]
    assert not unclaimed, f"{doc}: numbers no claim checks (tests/doc_claims_*.py): {unclaimed}"


def test_every_doc_is_checked_or_says_why_not():
    import subprocess

    listed = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True, check=True)
    docs = {d for d in listed.stdout.split() if not d.startswith("benchmarks/results/")}
    unaccounted = docs - set(COVERED) - set(NOT_YET) - set(UNBOUND)
    assert not unaccounted, f"docs whose numbers nothing checks (add them to tests/doc_claim.py): {unaccounted}"
    assert not set(COVERED) & set(NOT_YET)


def test_the_check_sees_a_drifted_number_and_an_unclaimed_one():
    stated = numbers_in("every 0.25 s, a 128-byte queue, 1 500 frames, HX711 counts, v1.4, `### X, 4-byte payload`")
    assert [v for _, v, _ in stated] == [0.25, 128.0]
    assert [v for _, v, _ in numbers_in("from −3 mm to +3 mm, every 0.25–2 s")] == [-3.0, 3.0, 0.25, 2.0]
    assert agrees(0.7, 1, 0.704) and not agrees(0.7, 1, 0.76) and agrees(72, 0, 71.6) and not agrees(75, 0, 71.4)
