"""The camera rehearsal's technician and the twin's self-labelling rig (sim/physics/camera_technician.py,
sim/devices/twin_camera.py)."""

from __future__ import annotations

import time

import numpy as np
from shapesense.calibration import ground_truth as gt
from shapesense.calibration.coverage import ASKED, classify
from shapesense.sim.devices.twin_camera import twin_frames
from shapesense.sim.physics import plate
from shapesense.sim.physics.camera_technician import CameraTechnician


def test_the_technician_rests_then_bends_through_every_cell_the_guide_asks_for_smoothly():
    technician = CameraTechnician(seed=3, rest_s=3.0)
    times = np.arange(0, 360, 1 / 15)  # six minutes of a session at the used frame rate
    points = np.array([plate.feature_points(technician.at(t)) for t in times])  # (T, 20, 3)
    assert np.abs(points[times < 3.0][:, :, 2]).max() < 1e-9  # held flat for the rest capture
    cells = {classify(p) for p in points}
    missing = [(f, lv) for f in ASKED for lv in range(1, 6) if (f, lv) not in cells]
    assert not missing, missing
    step = np.linalg.norm(np.diff(points, axis=0), axis=-1).max(axis=1)  # (T-1,) mm per frame
    assert step.max() < 3.0  # a hand moves the patch: no jumps between frames 1/15 s apart
    again = CameraTechnician(seed=3, rest_s=3.0)  # the same seed, read in another order: the same session
    assert np.allclose(plate.feature_points(again.at(100.0)), points[1500])


def test_the_technician_bends_what_the_guide_still_wants_next():
    technician = CameraTechnician(seed=4, rest_s=1.0)
    technician.at(1.5)  # the first bend is planned
    technician.hear("450/500 distinct samples; rejected: gap 3; still wanted: bend\n  short L5; twist L4,5 (and 2")
    first = len(technician._segments)  # what was planned before the guide spoke
    for t in np.arange(2.0, 60.0, 0.05):
        technician.at(t)
    targets = [seg[2].deformation for seg in technician._segments[first:] if seg[1] is not seg[2]]
    asked = [(d.family, d.level) for d in targets if d.family != "flat"]
    assert sorted(asked[:3]) == [("bend_short", 5), ("twist", 4), ("twist", 5)], asked  # next: the cells asked for


def test_the_twin_rig_labels_what_the_patch_does_as_the_stereo_labelling_would():
    technician = CameraTechnician(seed=1, rest_s=1.0)
    start = time.monotonic() - 100.0  # frames of the past: nothing to wait for
    frames = list(twin_frames(technician, start, seconds=6.0, fps=30.0, seed=2, sigma_mm=0.0))
    assert len(frames) == 180 and all(f.measured and f.left is None for f in frames)
    assert np.allclose(np.diff([f.time_s for f in frames]), 1 / 30)
    found = [f for f in frames if f.points is not None]
    assert 0.9 * len(frames) < len(found) < len(frames)  # a frame now and then without the checker
    rotation = gt.rest_frame(found[0].points)  # the rest capture, as collect takes it
    for frame in found[::20]:
        truth = plate.feature_points(technician.at(frame.time_s - start))
        assert np.abs(gt.to_patch_frame(frame.points, rotation) - truth).max() < 1e-3
    noisy = list(twin_frames(technician, start, seconds=1.0, seed=2))  # the labelling benchmark's error
    truth = plate.feature_points(technician.at(0.5))
    errors = [
        np.linalg.norm(gt.to_patch_frame(f.points, rotation) - truth, axis=1).mean()
        for f in noisy[5:25]
        if f.points is not None
    ]
    assert 0.005 < np.mean(errors) < 0.1
