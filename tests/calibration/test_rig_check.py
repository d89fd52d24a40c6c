"""The rig check at the start of commissioning, and the image-folder and video camera sources."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from shapesense.calibration import ground_truth as gt
from shapesense.calibration import rig_check
from shapesense.calibration.camera_sources import image_folder, side_by_side_video
from shapesense.sim.physics import plate
from shapesense.sim.render.renderer import PATCH_BOARD, Look, patch_surface, render_pair
from shapesense.sim.render.stereo_capture import write_patch_views
from shapesense.sim.render.stereo_rig import default_rig, patch_pose


@pytest.fixture(scope="module")
def flat_capture():
    """The flat patch as the twin's rig sees it, and the rig's JSON."""
    rig = default_rig()
    rng = np.random.default_rng(4)
    shot = render_pair(rig, PATCH_BOARD, patch_surface(plate.FLAT), patch_pose(), Look(), rng)
    return json.loads(rig.to_json()), shot


def test_a_good_rig_and_a_flat_patch_pass(flat_capture):
    doc, shot = flat_capture
    rig_check.check_rig_file(doc)
    points = gt.measure(gt.RigGeometry.from_json(doc), shot.left, shot.right)
    result = rig_check.check_rest(points)
    assert abs(result.spacing_mm - 12.0) < 0.05 and result.flatness_mm < 0.05


def test_a_rig_in_the_wrong_units_is_caught_by_the_spacing(flat_capture):
    doc, shot = flat_capture
    wrong = dict(doc, T=(np.asarray(doc["T"]) * 1.1).tolist())  # calibrated with a 10 % wrong --square
    points = gt.measure(gt.RigGeometry.from_json(wrong), shot.left, shot.right)
    with pytest.raises(rig_check.RigCheckError, match="--square"):
        rig_check.check_rest(points)


def test_a_bent_rest_capture_is_refused(flat_capture):
    doc, _ = flat_capture
    rng = np.random.default_rng(2)
    bent = plate.random_deformation(rng, "bend_long", 4)
    shot = render_pair(default_rig(), PATCH_BOARD, patch_surface(bent), patch_pose(), Look(), rng)
    points = gt.measure(gt.RigGeometry.from_json(doc), shot.left, shot.right)
    with pytest.raises(rig_check.RigCheckError, match="hold the patch flat"):
        rig_check.check_rest(points)


@pytest.mark.parametrize(
    ("change", "reason"),
    [({"stereo_rms": 0.9}, "stereo RMS"), ({"forced_despite": ["coverage 10 %"]}, "forced"), ({"R": None}, "lacks R")],
)
def test_a_poor_rig_file_is_refused_with_its_reason(flat_capture, change, reason):
    doc = {k: v for k, v in {**flat_capture[0], **change}.items() if v is not None}
    with pytest.raises(rig_check.RigCheckError, match=reason):
        rig_check.check_rig_file(doc)


@pytest.mark.slow
def test_an_image_folder_is_a_camera_source_with_its_times(tmp_path):
    write_patch_views(tmp_path, 3, seed=5)
    frames = list(image_folder(tmp_path, start_host_s=100.0, fps=10.0))
    assert [f.name for f in frames] == ["left01", "left02", "left03"]
    assert np.allclose([f.time_s for f in frames], [100.0, 100.1, 100.2])
    assert frames[0].left.ndim == 2 and frames[0].left.shape == (720, 1280)
    (tmp_path / "times.json").write_text(json.dumps({"left02": 7.5}))
    assert [f.time_s for f in image_folder(tmp_path)][1] == 7.5
    resumed = list(image_folder(tmp_path, start_host_s=100.0, fps=10.0, after_s=100.05))  # 100.0 and 7.5 skipped
    assert [f.name for f in resumed] == ["left03"]
    (tmp_path / "right03.png").unlink()
    with pytest.raises(ValueError, match="as many left"):
        list(image_folder(tmp_path))


def test_a_resumed_video_starts_at_the_first_frame_after_the_last_sample(tmp_path):
    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 16), isColor=False)
    for k in range(40):
        writer.write(np.full((16, 64), 5 * k, np.uint8))  # frame k is grey level 5 k in both halves
    writer.release()
    frames = list(side_by_side_video(path, 100.0, after_s=100.0 + 25 / 30))  # the last sample was frame 25
    assert frames[0].name == "frame26" and len(frames) == 14
    assert abs(float(frames[0].left.mean()) - 130) < 3 and abs(float(frames[-1].right.mean()) - 195) < 3
    assert np.isclose(frames[0].time_s, 100.0 + 26 / 30)
    assert len(list(side_by_side_video(path, 100.0))) == 40
