"""Family and level guidance during collection: the classifier on the twin's shapes, and what it asks for."""

from __future__ import annotations

import collections

import numpy as np
from shapesense.calibration.coverage import (
    ASKED,
    LEVELS,
    READ_SCALE,
    TIGHTEST_RADIUS_MM,
    Coverage,
    classify,
    level_of,
    peak_curvature,
)
from shapesense.sim.physics import plate

RECOGNISED = 0.95  # bends, diagonal, twist, single corners: their family, and their level within one (README)
MULTI_CORNER_RECOGNISED = 0.7


def _shapes(family: str, count: int, seed: int) -> list[tuple[np.ndarray, int]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        deformation = plate.random_deformation(rng, family)
        out.append((plate.feature_points(deformation), deformation.level))
    return out


def test_the_paper_families_are_recognised_from_the_labels_alone():
    accuracy, level_within_one = {}, {}
    for family in ASKED:
        shapes = _shapes(family, 200, seed=100 + ASKED.index(family))  # fixed seeds: reproducible
        results = [classify(points) for points, _ in shapes]
        accuracy[family] = np.mean([f == family for f, _ in results])
        level_within_one[family] = np.mean(
            [abs(lv - true) <= 1 for (_, lv), (_, true) in zip(results, shapes, strict=True)]
        )
    for family in ("bend_long", "bend_short", "diagonal", "twist", "corner"):
        assert accuracy[family] >= RECOGNISED, (family, accuracy)
    assert accuracy["multi_corner"] >= MULTI_CORNER_RECOGNISED  # two adjacent corners can look like one wide lift
    for family in ("bend_long", "bend_short", "diagonal"):
        assert level_within_one[family] >= RECOGNISED, (family, level_within_one)


def test_flat_and_levels():
    assert classify(plate.feature_points(plate.FLAT)) == ("flat", 0)
    full = READ_SCALE["bend_long"] / TIGHTEST_RADIUS_MM  # level 5 as the grid reads a bend
    assert [level_of(full * k / 5) for k in (0.5, 1.5, 2.5, 3.5, 4.5, 9)] == [1, 2, 3, 4, 5, 5]


def test_the_read_scales_are_the_twins_medians():
    for family in ASKED:
        ratios = []
        for points, level in _shapes(family, 200, seed=11):
            ratios.append(peak_curvature(points) * TIGHTEST_RADIUS_MM * LEVELS / level)
        assert abs(np.median(ratios) - READ_SCALE[family]) < 0.06, (family, np.median(ratios))


def test_guidance_names_what_is_missing_until_every_cell_is_filled():
    coverage = Coverage(target_samples=120)  # 2 per cell of 6 families x 5 levels
    assert coverage.per_cell == 2
    assert "still wanted" in coverage.guidance() and len(coverage.missing()) == len(ASKED) * LEVELS
    for points, _ in _shapes("bend_long", 60, seed=1):
        coverage.add(points)
    wanted = {family for family, _, _ in coverage.missing()}
    assert "bend_long" not in wanted or all(f != "bend_long" or lv == 1 for f, lv, _ in coverage.missing())
    assert "twist" in wanted and "twist" in coverage.guidance(limit=10)
    rng = np.random.default_rng(5)
    counts = collections.Counter()
    while coverage.missing() and sum(counts.values()) < 5000:
        family, level = ASKED[rng.integers(len(ASKED))], int(rng.integers(1, LEVELS + 1))
        counts[family] += 1
        coverage.add(plate.feature_points(plate.random_deformation(rng, family, level)))
    assert coverage.guidance() == "every family and level covered"
    table = coverage.table()
    assert set(ASKED) <= set(table) and all(len(table[f]) == LEVELS for f in ASKED)


def test_collection_goes_on_past_the_target_until_covered_or_at_the_limit(capsys):
    from shapesense.calibration.collect_guide import Guide

    class Collected:  # the session's fields the guide reads
        def __init__(self):
            self.points, self.rejected = [], {}

        @property
        def distinct(self):
            return len(self.points)

        def beyond_range(self):
            return []

    rng = np.random.default_rng(1)
    mild = [plate.feature_points(plate.random_deformation(rng, "bend_long", 1)) for _ in range(16)]
    guide = Guide(target=10, limit=15)
    session = Collected()
    session.points = list(mild[:9])
    assert not guide.enough(session)  # under the target
    session.points.append(mild[9])
    assert not guide.enough(session)  # the target, but the families not covered: collecting on
    assert "collecting on up to 15" in capsys.readouterr().err
    session.points += mild[10:14]
    assert not guide.enough(session)
    session.points.append(mild[14])
    assert guide.enough(session)  # the limit
    guide.close()
    covered = Guide(target=30, limit=10_000)
    session = Collected()
    rng = np.random.default_rng(3)
    stopped_at = None
    for k in range(5000):
        family, level = ASKED[k % len(ASKED)], k // len(ASKED) % LEVELS + 1  # every cell in turn
        session.points.append(plate.feature_points(plate.random_deformation(rng, family, level)))
        if covered.enough(session):
            stopped_at = len(session.points)
            break
    assert stopped_at is not None and stopped_at >= 30 and not covered.coverage.missing()
    covered.coverage.counts.clear()
    assert not covered.enough(session)  # it was the coverage that allowed the stop
