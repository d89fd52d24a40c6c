"""The bending jig: former geometry, the twin's presses, STL files, press detection and checks, the map fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
from shapesense.calibration.jig import session as js
from shapesense.calibration.jig.fit import JigFit, Presses, reference_inputs
from shapesense.calibration.jig.formers import Jig, pressed_points, profile, surface_height
from shapesense.host import model_card as mc
from shapesense.host.inference import tared_counts
from shapesense.host.registry import SHIPPED_BASE_MODEL
from shapesense.models import bundle
from shapesense.models.base_runtime import BaseRuntime
from shapesense.sim import dataset_gen
from shapesense.sim.physics import plate
from shapesense.sim.physics.jig import Placement, press_schedule, pressed_deformation, record_presses
from shapesense.sim.physics.sensor_array import random_array

JIG = Jig.load()


def test_the_shipped_jig_has_twelve_formers_one_flat_and_a_session_under_five_minutes():
    assert len(JIG.formers) <= 12 and JIG.presses <= 3 and JIG.flat_former.id == 1
    assert JIG.session_s() < 300


def test_the_twin_presses_a_patch_into_exactly_the_formers_shape():
    for former in JIG.formers:
        twin = plate.feature_points(pressed_deformation(former, Placement()))
        assert np.abs(twin - pressed_points(former)).max() < 1e-3, former.name


def test_a_pressed_patch_keeps_its_lengths_and_lies_on_the_surface():
    thickness = JIG.patch_mm[2]
    u = np.linspace(-30, 30, 601)
    for former in JIG.formers:
        x, z = profile(former, u, thickness)
        assert np.allclose(np.hypot(np.diff(x), np.diff(z)), np.diff(u), atol=1e-6)  # inextensible
        theta = np.arctan2(np.gradient(z, u), np.gradient(x, u))
        bottom_x, bottom_z = x + thickness / 2 * np.sin(theta), z - thickness / 2 * np.cos(theta) + thickness / 2
        phi = np.deg2rad(former.direction_deg)
        height = surface_height(former, bottom_x * np.cos(phi), bottom_x * np.sin(phi))
        assert np.abs(height - bottom_z)[5:-5].max() < 2e-3, former.name  # the gauge face on the surface


def test_placement_error_matters_where_the_curvature_changes_and_rotation_everywhere():
    edge, cylinder = JIG.former(8), JIG.former(2)
    shifted = Placement(offset_mm=(1.0, 0.0))
    assert np.abs(plate.feature_points(pressed_deformation(edge, shifted)) - pressed_points(edge)).max() > 0.05
    assert np.abs(plate.feature_points(pressed_deformation(cylinder, shifted)) - pressed_points(cylinder)).max() < 1e-3
    turned = plate.feature_points(pressed_deformation(cylinder, Placement(rotation_deg=2.0)))
    assert np.abs(turned - pressed_points(cylinder)).max() > 0.05


def _closed_and_oriented(vectors: np.ndarray) -> bool:
    """Triangles (T, 3, 3) form closed, consistently oriented surfaces: every directed edge once, its reverse once.

    (numpy-stl's `is_closed(exact=True)` checks the same in Python loops: seconds per file.)"""
    q = np.rint(vectors.reshape(-1, 3).astype(np.float64) * 1e4).astype(np.int64) + (1 << 20)  # 0.1 µm grid
    assert q.min() >= 0 and q.max() < 1 << 21  # within ±104 mm: three coordinates fit one int64 key
    _, ids = np.unique((q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2], return_inverse=True)
    triangles = ids.reshape(-1, 3)
    a, b = triangles.ravel(), np.roll(triangles, -1, axis=1).ravel()  # directed edges a -> b
    n = int(ids.max()) + 1
    edges, counts = np.unique(a * n + b, return_counts=True)
    return bool((a != b).all() and (counts == 1).all() and np.array_equal(np.sort(b * n + a), edges))


def test_the_closed_solid_check_sees_a_hole_and_a_flipped_triangle():
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    outward = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4)]  # bottom, top, front
    outward += [(2, 3, 7), (2, 7, 6), (0, 4, 7), (0, 7, 3), (1, 2, 6), (1, 6, 5)]  # back, left, right
    cube = corners[np.array(outward)]  # (12, 3, 3)
    assert _closed_and_oriented(cube)
    assert not _closed_and_oriented(cube[:-1])  # a hole
    assert not _closed_and_oriented(np.concatenate([cube[:-1], cube[-1:, ::-1]]))  # one triangle flipped


def test_stl_files_are_closed_solids_whose_recess_is_the_formers_surface(tmp_path):
    from shapesense.calibration.jig.stl import file_name, recess_half_size
    from shapesense.main import main
    from stl import mesh

    assert main(["jig", "stl", "--out", str(tmp_path)]) == 0
    paths = sorted(tmp_path.glob("*.stl"))
    assert [p.name for p in paths] == [file_name(f) for f in JIG.formers]
    hx, hy = recess_half_size(JIG)
    for path, former in zip(paths, JIG.formers, strict=True):
        solid = mesh.Mesh.from_file(str(path))
        assert _closed_and_oriented(solid.vectors), path.name
        v0, v1, v2 = solid.vectors[:, 0], solid.vectors[:, 1], solid.vectors[:, 2]
        assert np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6 > 1000  # mm³, positive: outward normals
        v = solid.vectors.reshape(-1, 3)
        floor = (np.abs(v[:, 0]) < hx - 0.1) & (np.abs(v[:, 1]) < hy - 0.1) & (v[:, 2] > v[:, 2].min() + 0.1)
        assert floor.sum() > 10000
        assert np.abs(v[floor, 2] - surface_height(former, v[floor, 0], v[floor, 1])).max() < 1e-4
        rim = (np.abs(v[:, 0]) > hx + 0.1) & (v[:, 2] > v[:, 2].min() + 0.1)
        rim_height = v[rim, 2] - surface_height(former, v[rim, 0], v[rim, 1])
        assert np.allclose(rim_height, JIG.rim_height_mm, atol=1e-4)


def _stream(holds: list[tuple[float, np.ndarray]], rate: float = 80.0, seed: int = 0):
    """Readings: each (seconds, level) held with 60-count noise, joined by 0.5 s ramps."""
    rng = np.random.default_rng(seed)
    t, out, level = 0.0, [], holds[0][1]
    for seconds, target in holds:
        for a in np.linspace(0, 1, int(0.5 * rate)):
            out.append((t, level + a * (target - level) + rng.normal(0, 60, 6)))
            t += 1 / rate
        for _ in range(int(seconds * rate)):
            out.append((t, target + rng.normal(0, 60, 6)))
            t += 1 / rate
        level = target
    return out


def test_the_press_detector_finds_each_steady_hold_once_and_ignores_short_ones():
    a, b = np.full(6, 1e5), np.full(6, -4e6)
    presses = []
    detector = js.PressDetector(hold_s=2.0)
    for t, counts in _stream([(2.0, a), (1.0, b), (2.0, a), (2.5, b), (2.5, b)]):
        press = detector.add(t, counts)
        if press is not None:
            presses.append((round(t, 1), press))
    assert len(presses) == 3  # the 1 s touch is too short; b held twice without a lift is one press
    assert np.abs(presses[0][1] - a).max() < 100 and np.abs(presses[2][1] - b).max() < 100


def _session_inputs(array, schedule, seed=9):
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    counts = record_presses(array, schedule, seed)
    x = base.norm.inputs(tared_counts(counts, counts[0], base.norm.rest))
    return base, x


def test_check_press_accepts_pressed_presses_and_names_what_is_wrong_with_the_others():
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    reference = reference_inputs(base.card, JIG, base.norm)
    rng = np.random.default_rng(1)
    array = random_array(31, 1.4)
    bent = [f for f in JIG.formers if not f.flat]
    schedule = [(JIG.flat_former, Placement())] + [(f, Placement.draw(rng, JIG.tolerance)) for f in bent]
    schedule += [(JIG.former(2), Placement.draw(rng, JIG.tolerance, upside_down=True))]
    schedule += [(JIG.former(4), Placement(conformity=0.3))]
    _, x = _session_inputs(array, schedule)
    for i, (former, _) in enumerate(schedule[1 : 1 + len(bent)], start=1):
        assert js.check_press(JIG, former.id, x[i], x[0], reference, []) is None, former.name
    assert js.check_press(JIG, 4, x[2], x[0], reference, []).startswith("wrong former?")  # long instead of short
    assert js.check_press(JIG, 2, x[-2], x[0], reference, []).startswith("upside down?")
    assert js.check_press(JIG, 4, x[-1], x[0], reference, []).startswith("not pressed")


def test_every_flat_press_after_the_first_is_checked_against_it():
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    reference = reference_inputs(base.card, JIG, base.norm)
    rng = np.random.default_rng(4)
    array = random_array(32, 1.6)
    schedule = [(JIG.flat_former, Placement.draw(rng, JIG.tolerance)) for _ in range(3)]
    schedule += [(JIG.former(k), Placement.draw(rng, JIG.tolerance)) for k in (2, 12, 6)]
    _, x = _session_inputs(array, schedule)
    assert js.check_press(JIG, 1, x[0], None, reference, []) is None  # the first flat press: nothing to compare
    assert js.check_press(JIG, 1, x[1], x[0], reference, []) is None  # lifted and laid flat again
    assert js.check_press(JIG, 1, x[2], x[0], reference, []) is None
    for i in (3, 4, 5):  # a bent press where the guide asked for the flat former: never the tare
        reason = js.check_press(JIG, 1, x[i], x[0], reference, [])
        assert reason is not None and reason.startswith("not flat"), (schedule[i][0].name, reason)


def test_a_wrong_press_with_a_saturated_gauge_is_judged_on_the_others_and_asked_again():
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    reference = reference_inputs(base.card, JIG, base.norm)
    rng = np.random.default_rng(6)
    schedule = [(JIG.flat_former, Placement())] + [(JIG.former(k), Placement.draw(rng, JIG.tolerance)) for k in (3, 6)]
    _, x = _session_inputs(random_array(33, 1.2), schedule)
    for gauge in range(6):  # whichever gauge saturates, the others still tell a long ridge from a diagonal trough
        free = [c for c in range(6) if c != gauge]
        assert js.check_press(JIG, 6, x[2], x[0], reference, [], channels=free) is None
        assert js.check_press(JIG, 6, x[1], x[0], reference, [], channels=free) is not None, gauge


def test_a_kind_of_former_with_no_accepted_press_is_named():
    from shapesense.calibration.jig.commission import missing_kinds

    kinds = ["flat", "long", "long", "short", "short", "diagonal", "diagonal", "edge"]
    assert [f.kind for f in JIG.formers[:8]] == kinds
    every = {f.id for f in JIG.formers}
    assert missing_kinds(JIG, every, []) == []
    rejected = [{"former_id": 6, "reason": "gauge 2 reads the ADC's limit"}]
    reasons = missing_kinds(JIG, every - {6, 7}, rejected)
    assert len(reasons) == 1 and reasons[0].startswith("no diagonal former") and "former 6" in reasons[0]
    assert "ADC's limit" in reasons[0] and "former 7" in reasons[0]
    assert missing_kinds(JIG, every - {6}, rejected) == []  # one diagonal former left is enough


def test_the_bare_jig_flag_means_the_shipped_jig(tmp_path):
    import argparse

    from shapesense.calibration import commission_cli

    parser = argparse.ArgumentParser()
    commission_cli.configure(parser)
    args = parser.parse_args(["--jig", "--session", str(tmp_path)])
    assert Jig.load(args.jig).fingerprint() == JIG.fingerprint()
    assert parser.parse_args(["--session", str(tmp_path)]).jig is None


def test_a_press_at_the_adc_limit_is_saturated():
    from shapesense.host.protocol_constants import ADC_MAX_COUNTS

    assert js.saturated_channels(np.array([0, ADC_MAX_COUNTS, 5, -3, 0, 0])) == [1]
    assert js.saturated_channels(np.zeros(6)) == []


def test_the_map_from_presses_alone_beats_the_tared_base_on_every_family():
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    array = random_array(41, 1.6)  # a patch the project never tuned to
    schedule = press_schedule(JIG, 3, np.random.default_rng(5))
    counts = record_presses(array, schedule, 3)
    keep = [i for i, c in enumerate(counts) if not js.saturated_channels(c)]
    presses = Presses(np.array([schedule[i][0].id for i in keep]), counts[keep])
    fit = JigFit(base, JIG, presses)
    a_b = fit.fit("map", np.ones(len(keep), bool))
    data = dataset_gen.generate(array, 600, seed=8)
    x = base.norm.inputs(tared_counts(data.strain_counts, fit.rest, base.norm.rest))
    mapped = np.linalg.norm(fit.predict(a_b, x) - data.points_mm, axis=-1).mean()
    tared = np.linalg.norm(base(x) - data.points_mm, axis=-1).mean()
    assert mapped < 0.8 * tared and mapped < 0.35, (mapped, tared)


def test_a_reference_recorded_on_another_jig_is_refused():
    base = BaseRuntime(SHIPPED_BASE_MODEL)
    assert base.card[mc.JIG_REFERENCE]["jig"] == JIG.fingerprint()  # the shipped base matches the shipped jig
    doc = dict(base.card[mc.JIG_REFERENCE], jig="0" * 16)
    with pytest.raises(ValueError, match="another jig"):
        reference_inputs({mc.JIG_REFERENCE: doc}, JIG, base.norm)
    with pytest.raises(ValueError, match="no jig reference"):
        reference_inputs({}, JIG, base.norm)


def test_a_session_saves_every_press_and_resumes_where_it_stopped(tmp_path):
    session = js.JigSession.open(tmp_path)
    assert session.plan(JIG, 2)[:3] == [1, 2, 3] and session.plan(JIG, 2)[12] == 1  # each round starts flat
    session.add(1, np.arange(6.0))
    session.add(1, np.arange(6.0))
    session.skip(3, "gauge 2 reads the ADC's limit")
    again = js.JigSession.open(tmp_path)
    assert again.former_ids == [1, 1] and again.skipped == [3]
    assert 1 not in again.plan(JIG, 2) and 3 not in again.plan(JIG, 2) and len(again.plan(JIG, 2)) == 20
    assert json.loads(json.dumps(again.presses().to_dict()))["former_ids"] == [1, 1]
    assert again.drop(1) == 2 and js.JigSession.open(tmp_path).plan(JIG, 2)[:2] == [1, 2]
    (tmp_path / js.SESSION_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="damaged"):
        js.JigSession.open(tmp_path)


def test_a_reference_patchs_session_becomes_the_base_cards_reference_recording(tmp_path):
    from daemon_helpers import shipped_base_copy
    from shapesense.calibration.jig.commission import record_reference
    from shapesense.sim.physics.sensor_array import builtin_array

    base_dir = shipped_base_copy(tmp_path / "base")
    session = js.JigSession.open(tmp_path / "session")
    schedule = press_schedule(JIG, 1, np.random.default_rng(2))
    for (former, _), counts in zip(schedule, record_presses(builtin_array("a"), schedule, 4), strict=True):
        session.add(former.id, counts)
    session.drop(12)
    with pytest.raises(ValueError, match="every former"):
        record_reference(session, JIG, base_dir)
    session.add(12, record_presses(builtin_array("a"), schedule[-1:], 5)[0])
    record_reference(session, JIG, base_dir)
    card = bundle.load(base_dir).card
    assert card[mc.JIG_REFERENCE]["jig"] == JIG.fingerprint() and len(card[mc.JIG_REFERENCE]["former_ids"]) == 12
    assert len(reference_inputs(card, JIG, bundle.load(base_dir).norm)) == 12
