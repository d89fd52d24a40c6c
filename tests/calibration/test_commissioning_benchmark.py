"""The commissioning benchmark's arithmetic: which test samples are the jig's range, the ratios, the targets."""

from __future__ import annotations

import numpy as np
from shapesense.benchmarks import commissioning as bench
from shapesense.models.dataset import Dataset
from shapesense.sim.physics import plate


def test_the_jig_range_is_the_bends_up_to_level_3_and_nothing_else():
    families = list(plate.FAMILIES)
    cases = [(f, lv) for f in [*families, None] for lv in range(0, 6)]
    family = np.array([-1 if f is None else families.index(f) for f, _ in cases], np.int8)
    level = np.array([lv for _, lv in cases], np.int8)
    n = len(cases)
    test = Dataset(
        np.zeros((n, 6), np.int32),
        np.zeros((n, 20, 3), np.float32),
        np.arange(n, dtype=float),
        "t",
        family=family,
        level=level,
        metadata={"families": families},
    )
    picked = {cases[i] for i in np.flatnonzero(bench.jig_range(test))}
    assert picked == {(f, lv) for f in ("bend_long", "bend_short", "diagonal") for lv in (1, 2, 3)}


def _row(camera_mm, jig_mm, jig_range_mm, reported_jig, adapt_mm=0.2, paper_mm=0.5):
    flow = {"reported_mm": 0.2, "command_s": 100.0}
    return {
        "array": "x",
        "reference_170": {"auto": adapt_mm, "paper": paper_mm},
        "camera": {**flow, "installed_mm": camera_mm, "installed_jig_range_mm": 0.1},
        "jig": {**flow, "installed_mm": jig_mm, "installed_jig_range_mm": jig_range_mm, "reported_mm": reported_jig},
    }


def test_the_summary_judges_each_target_from_the_rows():
    rows = [bench._ratios(_row(0.21, 0.22, 0.14, 0.13)), bench._ratios(_row(0.26, 0.25, 0.15, 0.14))]
    s = bench.summarise(rows)
    assert s["camera_over_adapt_170_median"] == 1.175 and s["met"]["camera_every_patch_within_1.5"]
    assert not s["met"]["camera_median_within_1.15"]
    assert not s["met"]["jig_reported_within_0.75_1.33"]  # 0.13 / 0.22: the full range is beyond the jig
    assert s["met"]["jig_reported_within_0.75_1.33_on_its_range"]  # 0.13 / 0.14 on the shapes it presses
    assert s["jig_reported_over_its_range"] == [0.929, 0.933]
    table = bench.table_markdown(rows)
    assert table.count("\n") == 3 and "| 0.140 |" in table
