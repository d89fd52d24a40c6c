"""What the technician reads while collecting (calibration/collect_guide.py), and what counts as a sample."""

from __future__ import annotations

import numpy as np
from shapesense.calibration.collect import Session
from shapesense.calibration.collect_guide import Guide
from shapesense.calibration.near_copies import DISTINCT_COUNTS, MAX_COPIES, copies_of
from shapesense.sim.physics import plate


def _shapes(rng, count, level=None):
    return [plate.feature_points(plate.random_deformation(rng, None, level)) for _ in range(count)]


def _take(session, counts, points, t):
    """What collect does with a labelled sample: a duplicate is rejected, anything else kept."""
    if session.is_duplicate(counts):
        return False
    session.add(counts, points, t)
    return True


def test_near_copies_are_kept_up_to_their_limit_and_neither_they_nor_flat_shapes_count(tmp_path):
    session = Session.open(tmp_path / "s")
    rest, noise = np.full(6, 1e6), np.random.default_rng(0)
    kept = sum(_take(session, rest + noise.normal(0, 60, 6), np.zeros((20, 3)), 0.01 * i) for i in range(30))
    assert kept == 1 + MAX_COPIES and session.distinct == 0  # the patch held flat: a few samples, none counted
    bent = plate.feature_points(plate.random_deformation(np.random.default_rng(1), "bend_long", 3))
    assert _take(session, rest + 5e5, bent, 1.0) and session.distinct == 1
    near = rest + 5e5 + 0.5 * DISTINCT_COUNTS / np.sqrt(6)  # held: a near-copy, kept for the fit, not counted
    assert all(_take(session, near, bent, 1.1 + 0.01 * i) for i in range(MAX_COPIES))
    assert session.distinct == 1 and session.copy[-MAX_COPIES:] == [True] * MAX_COPIES
    assert session.is_duplicate(near)  # its copies are all kept: a further one is a duplicate
    assert not session.is_duplicate(rest + 5e5 + 2 * DISTINCT_COUNTS)
    session.excluded_gauges = [0]  # a left-out gauge's reading does not make a sample distinct
    moved = rest + 5e5
    moved[0] += 1e7
    assert session.is_duplicate(moved)
    session.flush()
    again = Session.open(tmp_path / "s")  # reopened, every sample is judged as it was when taken
    assert again.distinct == 1 and again.copies() == session.copies() and again.flat == session.flat
    assert len(again.counts) == 2 + 2 * MAX_COPIES


def test_copies_of_a_dataset_are_the_collections_own_judgement(tmp_path):
    rng = np.random.default_rng(3)
    session = Session.open(tmp_path / "s")
    base = rng.normal(0, 2e6, (40, 6))
    for i, counts in enumerate(np.repeat(base, 3, axis=0) + rng.normal(0, 1e3, (120, 6))):
        _take(session, counts, np.zeros((20, 3)), float(i))
    copies = copies_of(np.array(session.counts))
    assert copies.tolist() == session.copies() and int((~copies).sum()) == 40  # each base shape once distinct


def test_the_guide_fits_an_80_column_terminal_and_asks_for_larger_bends_when_the_session_is_mild(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "80")
    rng = np.random.default_rng(2)
    guide = Guide(40, 80, per_cell=2)

    class Collected:  # the session's fields the guide reads
        points, flat, rejected = [], [], {"detection": 1, "gap": 2, "duplicate": 300}
        distinct = 0

        def copies(self):
            return [False] * len(self.points)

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

        def copies(self):
            return [False] * len(self.points)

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
