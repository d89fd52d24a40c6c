"""A count a doc states is checked: every number without a unit in the COUNTED docs (tests/doc_counts.py) is a
count bound to the code, or a definition the doc makes; the numbers with units are test_doc_numbers.py's."""

from __future__ import annotations

import re

import pytest
from doc_claim import ROOT
from doc_counts import COUNTED, DEFINITIONS, counts
from test_doc_numbers import CODE_SPAN, checked_spans, numbers_in, text_of

COUNTS = counts()
# a number of its own: not part of a name (r901, L5, 0x47, v1.4), a path, a range's dots (1..20), 3-D
COUNT = re.compile(r"(?<![\w.·^−+\-#])(\d+(?:[  ]\d{3})*(?:\.\d+)?)(?![\w.]|-D\b|/\w*[A-Za-z])")


def counts_in(text: str) -> list[tuple[int, float, int]]:
    """(position, value, decimals) of every number without a unit, outside `code spans`."""
    masked = CODE_SPAN.sub(lambda m: " " * len(m.group()), text)
    with_unit = {pos for pos, _, _ in numbers_in(text)}
    found = []
    for m in COUNT.finditer(masked):
        if m.start(1) in with_unit:
            continue
        digits = m.group(1).replace(" ", "").replace(" ", "")
        found.append((m.start(1), float(digits), len(digits.split(".")[1]) if "." in digits else 0))
    return found


SPEC_TABLES = {  # docs whose tables with these headers define what the code is generated from
    "firmware/PROTOCOL.md": (
        "| name | value | meaning |",
        "| offset | field | type | meaning |",
        "| fresh | timeout |",
    ),
}


def spec_tables(doc: str, text: str) -> list[tuple[int, int]]:
    """Spans (in the whitespace-collapsed `text`) of the doc's spec tables: tools/gen_protocol.py reads the
    constants and the layouts from them (and checks them), so their numbers are definitions."""
    raw = (ROOT / doc).read_text(encoding="utf-8")
    spans = []
    for header in SPEC_TABLES.get(doc, ()):
        for start in (m.start() for m in re.finditer(re.escape(header), raw)):
            end = raw.find("\n\n", start)
            table = " ".join(raw[start : end if end > 0 else len(raw)].split())
            at = text.find(table)
            assert at >= 0, f"{doc}: a table under {header!r} is not where it was"
            spans.append((at, at + len(table)))
    return spans


@pytest.mark.parametrize("doc", COUNTED)
def test_every_count_in_the_doc_is_the_codes_or_a_definition(doc):
    text = text_of(doc)
    spans, wrong = checked_spans(doc, text, [c for c in COUNTS if c.doc == doc], counts_in)
    spans += spec_tables(doc, text)
    for definition in (d for d in DEFINITIONS if d.doc == doc):
        at = text.find(definition.phrase)
        assert at >= 0, f"{doc}: the definition's phrase is gone: {definition.phrase!r}"
        spans.append((at, at + len(definition.phrase)))
    assert not wrong, f"{doc}: counts that are not the code's: {wrong}"
    unbound = [text[max(0, p - 40) : p + 20] for p, _, _ in counts_in(text) if not any(a <= p < b for a, b in spans)]
    assert not unbound, f"{doc}: counts nothing checks (tests/doc_counts.py): {unbound}"


def test_the_check_sees_a_count_and_passes_names_and_units_by():
    stated = [v for _, v, _ in counts_in("20 points, r901, L5, 0x47, v1.4, 3-D, 1..20, 12 mm, `7 in code`, 50/170")]
    assert stated == [20.0, 50.0, 170.0]
