"""The one definition of every socket message (host/messages.py): the shipped schema is generated from it, and
SOCKET_API.md's tables name the same fields."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jsonschema
import pytest
from shapesense.host import messages

DOC = (Path(__file__).parents[2] / "host" / "SOCKET_API.md").read_text()


def _documented_fields(title: str) -> set[str]:
    start = DOC.index(f"\n### {title}\n")
    end = DOC.find("\n### ", start + 1)
    names = set()
    for line in DOC[start : end if end > 0 else None].split("\n\n| `code` |")[0].splitlines():
        if line.startswith("| `"):
            names |= set(re.findall(r"`([a-z_0-9]+)`", line.split(" | ")[0]))
    return names - {"class"}


def test_the_shipped_schema_is_generated_from_the_definitions():
    assert messages.SCHEMA_PATH.read_text() == messages.schema_text(), "run python -m shapesense.host.messages --write"
    jsonschema.Draft202012Validator.check_schema(json.loads(messages.SCHEMA_PATH.read_text()))


@pytest.mark.parametrize("name", list(messages.SENT))
def test_each_message_table_in_the_doc_names_the_defined_fields(name):
    titles = [t for t in re.findall(r"\n### (.+)\n", DOC) if t.split(" (")[0] == name and "(" in t]
    assert titles, f"no table for {name}"
    assert _documented_fields(titles[0]) == set(messages.SENT[name]), titles[0]


def test_requests_and_replies_validate_and_strangers_do_not():
    validator = jsonschema.Draft202012Validator(json.loads(messages.SCHEMA_PATH.read_text()))
    assert validator.is_valid({"class": "WATCH", "rate": 25, "fields": ["seq", "points"], "id": 1})
    assert validator.is_valid({"class": "POLL", "shape": {"class": "SHAPE", "seq": 3}})
    assert validator.is_valid({"class": "ERROR", "code": "idle", "message": "idle"})
    for bad in (
        {"class": "WATCH", "rate": 0},
        {"class": "ERROR", "message": "no code"},
        {"class": "SHAPE", "seq": 1, "surprise": 2},  # a field nobody documented
        {"class": "TARE", "status": "done", "patch_id": 7},
        {"class": "NOPE"},
    ):
        assert not validator.is_valid(bad), bad


def test_the_shape_fields_a_watch_may_choose_are_the_shapes_own():
    assert tuple(k for k in messages.SHAPE if k != "drops") == messages.SHAPE_FIELDS
