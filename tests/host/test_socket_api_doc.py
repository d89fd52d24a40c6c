"""host/SOCKET_API.md against the code: the version, the capabilities, the freshness bound, every request."""

from __future__ import annotations

import re
from pathlib import Path

from shapesense.host.daemon import CAPABILITIES
from shapesense.host.socket_server import API_VERSION
from shapesense.host.socket_session import MAX_UNREAD_S

DOC = (Path(__file__).parents[2] / "host" / "SOCKET_API.md").read_text()


def _section(title: str) -> str:
    start = DOC.index(f"\n### {title}\n")
    end = DOC.find("\n### ", start + 1)
    return DOC[start : end if end > 0 else None]


def test_the_doc_states_the_api_version_the_daemon_sends():
    assert DOC.startswith(f"# ShapeSense socket API, version {API_VERSION}\n")
    assert f'this document\'s version, `"{API_VERSION}"`' in _section("VERSION (first line on every connection)")
    assert f"{API_VERSION} added" in DOC  # the change log says what this version added


def test_the_doc_lists_exactly_the_capabilities_the_daemon_announces():
    table = _section("VERSION (first line on every connection)").splitlines()
    row = next(line for line in table if "capabilities" in line)
    documented = re.findall(r"`([a-z-]+)`", row.split("API 1.0:", 1)[1])
    assert documented == list(CAPABILITIES)


def test_the_freshness_bound_in_the_doc_is_the_servers():
    stated = f"{MAX_UNREAD_S:g} s (`MAX_UNREAD_S`"
    assert DOC.count(stated) >= 2, stated  # the transport rules and the freshness table


def test_every_request_has_its_section_and_its_reply_one():
    requests = DOC[DOC.index("## Requests (client → daemon)") : DOC.index("## Messages (daemon → client)")]
    for name in ("WATCH", "POLL", "INFO", "TARE", "PATCH_ID", "STATS", "CLOCK"):
        assert f"\n### {name}\n" in requests, name
        assert f"\n### {name} (reply)\n" in DOC, name
    assert "\n### VERSION\n" in requests and "\n### VERSION (first line on every connection)\n" in DOC


def test_no_table_is_cut_by_a_blank_line():
    lines = DOC.splitlines()
    starts = [i for i in range(len(lines)) if lines[i].startswith("|") and not lines[i - 1].startswith("|")]
    for i in starts:  # every table begins with its header and the separator; a cut one's rest does not
        assert lines[i + 1].startswith("|---"), f"line {i + 1}: {lines[i][:60]}"


def test_the_error_codes_in_the_doc_are_the_servers():
    from shapesense.host.socket_json import ERROR_CODES

    table = DOC[DOC.index("| `code` | meaning |") :].split("\n\n")[0].splitlines()[2:]
    assert [row.split("`")[1] for row in table] == list(ERROR_CODES)


def test_every_field_row_has_a_type():
    for line in DOC.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| `") and len(cells) == 3 and not line.startswith("| `class`"):
            assert cells[1], line
