"""The commissioning benchmark's arithmetic: which test samples are the jig's range, the ratios, the targets."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from shapesense.benchmarks import commissioning as bench
from shapesense.benchmarks import commissioning_report as report
from shapesense.calibration.jig.formers import BEND_KINDS, Jig
from shapesense.models.dataset import Dataset
from shapesense.sim.physics import plate


def test_the_jig_levels_are_those_whose_radii_overlap_the_whole_width_formers():
    assert bench.jig_levels() == (2, 3)  # the shipped jig's R 80–140 mm; L2 reaches R 112–150, L3 R 75–100
    radii = [plate.level_radii_mm(lv) for lv in range(1, plate.LEVELS + 1)]
    assert radii[4][0] == plate.MIN_RADIUS_MM and all(lo < hi for lo, hi in radii)
    tight = Jig.load()
    tight = replace(tight, formers=tuple(replace(f, radius_mm=50.0) if f.kind == "long" else f for f in tight.formers))
    assert bench.jig_levels(tight) == (3, 4, 5)  # R 50–90 mm (the long ones R 50): L5 reaches R 45–60


def test_the_jig_range_is_the_bends_at_the_formers_levels_and_nothing_else():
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
    assert picked == {(f, lv) for f in ("bend_long", "bend_short", "diagonal") for lv in (2, 3)}


def test_the_jig_report_gives_the_bends_and_the_edges_their_own_figures():
    jig = Jig.load()
    per_former = {f.id: {"flat": 0.01, "edge": 0.3}.get(f.kind, 0.1) for f in jig.formers}
    assert jig.by_kind(per_former) == pytest.approx({"bends": 0.1, "edges": 0.3})  # the flat former is in neither
    assert jig.radii_mm(BEND_KINDS) == "R 80–140 mm"


def _row(camera_mm, jig_mm, jig_range_mm, reported_jig, adapt_mm=0.2, paper_mm=0.5, bends=None):
    flow = {"reported_mm": 0.2, "command_s": 100.0}
    return {
        "array": "x",
        "reference_170": {"auto": adapt_mm, "paper": paper_mm},
        "camera": {**flow, "installed_mm": camera_mm, "installed_jig_range_mm": 0.1},
        "jig": {**flow, "installed_mm": jig_mm, "installed_jig_range_mm": jig_range_mm, "reported_mm": reported_jig}
        | {"reported_bends_mm": reported_jig if bends is None else bends},
    }


def test_the_summary_judges_each_target_from_the_rows():
    rows = [bench._ratios(_row(0.21, 0.22, 0.14, 0.13)), bench._ratios(_row(0.26, 0.25, 0.15, 0.14))]
    s = report.summarise(rows)
    assert s["camera_over_adapt_170_median"] == 1.175 and s["met"]["camera_every_patch_within_1.5"]
    assert not s["met"]["camera_median_within_1.15"]
    assert not s["met"]["jig_reported_within_0.75_1.33"]  # 0.13 / 0.22: the full range is beyond the jig
    assert s["met"]["jig_reported_within_0.75_1.33_on_its_range"]  # 0.13 / 0.14 on the shapes it presses
    assert s["jig_reported_over_its_range"] == [0.929, 0.933]
    table = report.table_markdown(rows)
    assert table.count("\n") == 3 and "| 0.140 |" in table
    assert s["met"]["every_flow_installed_on_every_patch"]
    failed = bench._ratios(_row(None, 0.22, 0.14, 0.13))  # the camera flow FAILed: nothing installed
    s = report.summarise([*rows, failed])
    assert not s["met"]["every_flow_installed_on_every_patch"] and not s["met"]["camera_every_patch_within_1.5"]
    assert s["camera_over_adapt_170_median"] == 1.175  # the medians are of the patches with a model


def test_the_jig_on_its_range_is_judged_by_its_bends_figure_not_its_overall_one():
    row = bench._ratios(_row(0.21, 0.22, 0.10, 0.13, bends=0.30))  # edges pull the overall figure away
    assert row["jig"]["reported_over_jig_range"] == 3.0
    assert not report.summarise([row])["met"]["jig_reported_within_0.75_1.33_on_its_range"]
    assert "| 0.300 |" in report.table_markdown([row])


def test_the_range_table_gives_each_flows_in_range_share_and_errors():
    row = _row(0.21, 0.22, 0.10, 0.13)
    row["camera"] |= {"in_range_fraction": 0.97, "installed_in_range_mm": 0.2, "installed_beyond_range_mm": 0.5}
    row["jig"] |= {"in_range_fraction": 0.6, "installed_in_range_mm": 0.1, "installed_beyond_range_mm": None}
    table = report.range_table_markdown([row])
    assert "| x | 97 % | 0.200 | 0.500 | 60 % | 0.100 | – |" in table


def test_each_flows_report_is_judged_against_its_error_on_what_the_daemon_serves_in_range():
    row = _row(0.21, 0.22, 0.10, 0.13)
    row["camera"] |= {"installed_in_range_mm": 0.25}  # reported 0.2
    row["jig"] |= {"installed_in_range_mm": 0.10}  # reported 0.13
    row = bench._ratios(row)
    assert row["camera"]["reported_over_in_range"] == 0.8 and row["jig"]["reported_over_in_range"] == 1.3
    s = report.summarise([row])
    assert s["met"]["camera_reported_within_0.75_1.33_of_its_error_in_range"]
    assert s["met"]["jig_reported_within_0.75_1.33_of_its_error_in_range"]
    row["jig"]["installed_in_range_mm"] = 0.05
    assert not report.summarise([bench._ratios(row)])["met"]["jig_reported_within_0.75_1.33_of_its_error_in_range"]


def test_the_camera_time_target_is_the_guided_bending_and_the_whole_command_is_shown_beside_it():
    row = _row(0.21, 0.22, 0.10, 0.13)
    row["camera"] |= {"command_s": 650.0, "guidance_s": 590.0}
    s = report.summarise([bench._ratios(row)])
    assert s["met"]["camera_guidance_under_10_min"] and s["camera_command_s_median"] == 650.0
    row["camera"]["guidance_s"] = 601.0
    assert not report.summarise([bench._ratios(row)])["met"]["camera_guidance_under_10_min"]
    assert "| 650 | 601 |" in report.table_markdown([row])


def test_the_timed_frames_note_when_the_last_frame_was_taken():
    frames = bench._Timed(iter([1, 2, 3]))
    assert frames.last is None and next(frames) == 1 and frames.last is not None
    assert list(frames) == [2, 3]


def test_a_finished_patchs_row_is_reused_only_by_a_run_of_the_same_committed_code(tmp_path):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    git("config", "user.email", "t@example.com")
    git("config", "user.name", "t")
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "collect.py").write_text("A = 1\n")
    (tmp_path / "README.md").write_text("docs\n")
    git("add", ".")
    git("commit", "-qm", "one")
    first = bench.code_version(tmp_path)
    assert first and len(first) == 12
    (tmp_path / "README.md").write_text("other docs\n")  # not code the figures depend on
    assert bench.code_version(tmp_path) == first
    (tmp_path / "calibration" / "collect.py").write_text("A = 2\n")
    assert bench.code_version(tmp_path) is None  # edited, not committed: nothing cached, nothing reused
    git("commit", "-qam", "two")
    second = bench.code_version(tmp_path)
    assert second not in (None, first)
    (tmp_path / "calibration" / "commissioning_results.md").write_text("partial\n")  # what a run rewrites
    assert bench.code_version(tmp_path) == second  # a second run beside the first still shares its rows
    git("add", ".")
    git("commit", "-qm", "results")
    assert bench.code_version(tmp_path) == second  # committing the results keeps the rows too


def test_a_run_stopped_part_way_says_so_and_names_the_cells_beyond_a_patchs_range():
    row = bench._ratios(_row(None, 0.22, 0.14, 0.13))
    row["camera"] |= {"verdict": "FAIL", "beyond_range": ["twist L5"], "guidance_s": 500.0}
    partial = report.results_markdown(report.result_of([row], False, 13, "abc123"))
    assert "**Partial: 1 of 13 patches finished** (code abc123)" in partial
    assert "x: twist L5" in partial and "| – (FAIL) |" in partial
    whole = report.results_markdown(report.result_of([row], False, 1, "abc123"))
    assert "Partial" not in whole and "from the code whose hash is abc123" in whole


def test_a_second_run_beside_the_first_takes_only_the_patches_nobody_holds(tmp_path):
    import os

    held = tmp_path / "rows" / "b-0-abc.claim"
    assert bench._claim(held) and held.read_text() == str(os.getpid())
    held.write_text(str(os.getppid()))  # another live process (the first run) holds it
    assert not bench._claim(held)
    held.write_text("999999999")  # a run that died: its claim is taken over
    assert bench._claim(held) and held.read_text() == str(os.getpid())
