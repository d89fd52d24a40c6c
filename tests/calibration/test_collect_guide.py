"""What the technician reads while collecting (calibration/collect_guide.py), and what counts as a sample."""

from __future__ import annotations

import numpy as np
from shapesense.calibration.collect import Session
from shapesense.calibration.collect_guide import Guide
from shapesense.calibration.sample_rules import DISTINCT_COUNTS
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

        def beyond_range(self):
            return []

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

        def beyond_range(self):
            return []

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


def test_only_frames_of_a_patch_held_still_are_labelled(tmp_path):
    from shapesense.calibration.camera_sources import CameraFrame
    from shapesense.calibration.collect import collect
    from shapesense.calibration.sample_rules import BLUR_SPEED_MM_S, HOLD_SPEED_MM_S
    from shapesense.calibration.strain_recorder import StrainLog
    from shapesense.sim.physics.sensor_array import Electronics, builtin_array, gauge_strains

    rng = np.random.default_rng(4)
    params = builtin_array("c")
    flat, bent = plate.FieldCache(plate.FLAT), plate.FieldCache(plate.random_deformation(rng, "bend_long", 5))

    def points(t):  # flat for 1 s, bent up over 0.3 s (eased), held for 1 s
        w = min(max(t - 1.0, 0.0) / 0.3, 1.0)
        return plate.feature_points(plate.Blend.of(flat, bent, 0.5 - 0.5 * np.cos(np.pi * w)))

    strain_t = np.arange(0.0, 2.4, 1 / 80)
    shapes = [plate.Blend.of(flat, bent, 0.5 - 0.5 * np.cos(np.pi * min(max(t - 1, 0) / 0.3, 1))) for t in strain_t]
    counts = Electronics(params, rng).counts(np.array([gauge_strains(d, params) for d in shapes]))
    n = len(strain_t)
    log = StrainLog(strain_t, counts, np.arange(n), np.ones(n, bool), strain_t, strain_t, "T", 0.0)
    frame_t = np.arange(0.0, 2.3, 1 / 30)
    truth = np.array([points(t) for t in frame_t])  # (F, 20, 3)
    speed = np.r_[0.0, np.linalg.norm(np.diff(truth, axis=0), axis=-1).max(axis=1) * 15]  # over two frames
    frames = [
        CameraFrame(float(t), None, None, str(k), p, measured=True)
        for k, (t, p) in enumerate(zip(frame_t, truth, strict=True))
    ]
    still = collect(iter(frames), log, None, Session.open(tmp_path / "still"), 10**6, check_rig=False)
    anyhow = collect(
        iter(frames), log, None, Session.open(tmp_path / "any"), 10**6, check_rig=False, max_speed_mm_s=BLUR_SPEED_MM_S
    )
    assert still.rejected["motion"] > 0 and anyhow.rejected["motion"] == 0
    at = np.searchsorted(frame_t, still.times)
    assert speed[at].max() < 2 * HOLD_SPEED_MM_S  # the held and slowest frames only (speeds over two used frames)
    assert speed[np.searchsorted(frame_t, anyhow.times)].max() > 2.5 * HOLD_SPEED_MM_S  # the rise too, at any speed
    assert still.distinct > 0 and anyhow.distinct > still.distinct


def test_a_cell_whose_frames_read_saturated_is_beyond_the_patchs_range_and_not_asked_for(tmp_path, capsys):
    from shapesense.calibration.camera_sources import CameraFrame
    from shapesense.calibration.collect import collect
    from shapesense.calibration.commission import judge
    from shapesense.calibration.coverage import classify
    from shapesense.calibration.strain_recorder import StrainLog
    from shapesense.sim.physics.sensor_array import Electronics, builtin_array, gauge_strains

    rng = np.random.default_rng(5)
    params = builtin_array("d")  # its twists at L5 drive gauges to the ADC's limit (nearly every one)
    holds = [plate.FLAT] + [plate.random_deformation(rng, f, lv) for f, lv in [("bend_long", 3), ("twist", 5)] * 12]
    strain_t = np.arange(0.0, len(holds), 1 / 80)  # each shape held for 1 s
    shapes = [holds[int(t)] for t in strain_t]
    counts = Electronics(params, rng).counts(np.array([gauge_strains(d, params) for d in shapes]))
    saturated = (np.abs(counts) >= 2**23 - 1).any(axis=1)  # what the firmware's saturated mask says
    n = len(strain_t)
    log = StrainLog(strain_t, counts, np.arange(n), ~saturated, strain_t, strain_t, "T", 0.0, saturated)
    frame_t = np.arange(0.0, len(holds) - 0.05, 1 / 30)
    frames = [
        CameraFrame(float(t), None, None, str(k), plate.feature_points(holds[int(t)]), measured=True)
        for k, t in enumerate(frame_t)
    ]
    session = collect(iter(frames), log, None, Session.open(tmp_path / "s"), 10**6, check_rig=False)
    assert session.rejected["saturated"] >= 20 and session.rejected["gap"] == 0
    assert session.beyond_range() == [("twist", 5)]
    assert ("twist", 5) not in {classify(p) for p in session.points}  # no twist L5 could be labelled
    guide = Guide(40, per_cell=3)
    assert ("twist", 5, 3) in guide.coverage.missing()
    guide(session)
    assert all((f, lv) != ("twist", 5) for f, lv, _ in guide.coverage.missing())
    assert "twist L5: this patch's gauges read at the ADC's limit" in capsys.readouterr().err
    guide.close()
    session.flush()
    again = Session.open(tmp_path / "s")  # a resumed session knows it too
    assert again.beyond_range() == [("twist", 5)] and again.dataset().metadata["beyond_range"] == ["twist L5"]
    cells = {"twist": [3, 3, 3, 3, 0]}
    assert judge(0.1, {}, 5.0, cells, 3)[0] == "FAIL"  # a cell merely not collected still fails
    assert judge(0.1, {}, 5.0, cells, 3, beyond_range=["twist L5"]) == ("PASS", [])
