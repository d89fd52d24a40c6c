"""What the technician reads while collecting (calibration/collect_guide.py), and what counts as a sample."""

from __future__ import annotations

import numpy as np
from shapesense.calibration.collect import DISTINCT_COUNTS, Session
from shapesense.calibration.collect_guide import Guide
from shapesense.sim.physics import plate


def _shapes(rng, count, level=None):
    return [plate.feature_points(plate.random_deformation(rng, None, level)) for _ in range(count)]


def test_duplicates_and_flat_shapes_do_not_count_towards_the_target(tmp_path):
    session = Session.open(tmp_path / "s")
    rest = np.full(6, 1e6)
    for _ in range(30):  # the patch held flat: one sample of it, and it does not count
        if not session.is_duplicate(rest + np.random.default_rng(0).normal(0, 60, 6)):
            session.add(rest, np.zeros((20, 3)), 0.0)
    assert len(session.counts) == 1 and session.distinct == 0
    bent = plate.feature_points(plate.random_deformation(np.random.default_rng(1), "bend_long", 3))
    session.add(rest + 5e5, bent, 1.0)
    assert session.distinct == 1
    assert session.is_duplicate(rest + 5e5 + 0.5 * DISTINCT_COUNTS / np.sqrt(6))  # held: a near-copy
    assert not session.is_duplicate(rest + 5e5 + 2 * DISTINCT_COUNTS)
    session.excluded_gauges = [0]  # a left-out gauge's reading does not make a sample distinct
    moved = rest + 5e5
    moved[0] += 1e7
    assert session.is_duplicate(moved)
    session.flush()
    again = Session.open(tmp_path / "s")
    assert again.distinct == 1 and again.flat == [True, False]


def test_the_guide_fits_an_80_column_terminal_and_asks_for_larger_bends_when_the_session_is_mild(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "80")
    rng = np.random.default_rng(2)
    guide = Guide(40, 80, per_cell=2)

    class Collected:  # the session's fields the guide reads
        points, flat, rejected = [], [], {"detection": 1, "gap": 2, "duplicate": 300}
        distinct = 0

    session = Collected()
    for points in _shapes(rng, 60, level=1):
        session.points.append(points)
        session.flat.append(False)
        session.distinct += 1
        guide(session)
    assert guide.mild().startswith("bend further")
    assert not guide.enough(session)  # the target, but cells still wanted: on up to the limit
    guide.close()
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert all(len(line) <= 80 for line in lines), max(lines, key=len)
    assert "L1..L5 is how far" in err and "still wanted" in err and "collecting on up to 80" in err
    strong = Guide(40, per_cell=2)
    for points in _shapes(rng, 40, level=5):
        strong.coverage.add(points)
    assert strong.mild() == ""


def test_a_session_resumed_past_its_limit_with_cells_still_wanted_collects_on():
    rng = np.random.default_rng(3)

    class Collected:
        points, flat, rejected = [], [], {}
        distinct = 0

    session = Collected()
    for points in _shapes(rng, 80, level=1):  # the first run stopped at its limit, the tight cells still empty
        session.points.append(points)
        session.flat.append(False)
        session.distinct += 1
    guide = Guide(40, 80, per_cell=2, already=session.distinct)
    assert not guide.enough(session)  # the same command, run again after the FAIL: it collects on
    session.distinct = 100
    assert guide.enough(session)  # half a target more, then it stops whatever is still wanted
    guide.close()
