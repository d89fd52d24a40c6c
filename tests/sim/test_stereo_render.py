"""The twin's stereo renderer: OpenCV finds the boards, and the ground truth is geometrically exact."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from shapesense.sim.physics import plate
from shapesense.sim.physics.motion import DeformationSequence
from shapesense.sim.render import renderer, stereo_capture
from shapesense.sim.render.stereo_rig import calibration_pose, default_rig, patch_pose

CORNER_MEDIAN_PX = 0.1  # findChessboardCornersSB on the renders against the truth, median (sim/README.md)
CALIBRATION_RMS_PX, FOCAL_WITHIN, K1_WITHIN = 0.15, 0.01, 0.03  # calibrateCamera on rendered board views

RIG = default_rig()
SB_FLAGS = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY


def matched_error(found: np.ndarray, truth: np.ndarray, pattern: tuple[int, int]) -> float:
    """Mean pixel error of detected corners against the truth, under the board's symmetric numberings."""
    grid = found.reshape(pattern[1], pattern[0], 2)
    orders = (grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1])
    return min(float(np.linalg.norm(o.reshape(-1, 2) - truth, axis=1).mean()) for o in orders)


def test_rendered_surface_puts_the_checker_corners_at_the_labelled_points():
    # the renderer's mesh (surface_grid) and the dataset labels (feature_points) are one surface
    rng = np.random.default_rng(4)
    s, t = np.arange(-24, 25, 12.0), np.array([-18.0, -6.0, 6.0, 18.0])  # the feature points' grid (no 0 in t)
    for family in ("bend_long", "diagonal", "fold", "twist", "combined"):
        d = plate.random_deformation(rng, family, 5)
        mesh = plate.surface_grid(d, s, t)  # (4, 5, 3)
        points = mesh.transpose(1, 0, 2).reshape(20, 3)  # column by column, as the points are numbered
        assert np.abs((points - points[plate.ORIGIN_POINT - 1]) - plate.feature_points(d)).max() < 1e-9


@pytest.mark.slow
def test_patch_corners_are_found_in_both_views_and_match_the_truth():
    rng = np.random.default_rng(21)
    found, errors = 0, []
    pairs = 12
    for _ in range(pairs):
        deformation = plate.random_deformation(rng)
        look = renderer.Look.random(rng)
        shot = renderer.render_pair(
            RIG, renderer.PATCH_BOARD, renderer.patch_surface(deformation), patch_pose(rng), look, rng
        )
        assert shot.left.shape == (720, 1280) and shot.left.dtype == np.uint8
        both = True
        for image, truth in ((shot.left, shot.corners_left_px), (shot.right, shot.corners_right_px)):
            ok, corners = cv2.findChessboardCornersSB(image, (5, 4), flags=SB_FLAGS)
            both &= bool(ok)
            if ok:
                errors.append(matched_error(corners.reshape(-1, 2), truth, (5, 4)))
        found += both
    assert found >= pairs - 1
    assert np.median(errors) < CORNER_MEDIAN_PX  # the rendered board sits where the ground truth says
    assert max(errors) < 0.5


def test_ground_truth_triangulates_back_to_the_3d_corners():
    rng = np.random.default_rng(2)
    shot = renderer.render_pair(
        RIG, renderer.CALIBRATION_BOARD, renderer.flat_surface, calibration_pose(rng), renderer.Look(), rng
    )
    left = cv2.undistortPoints(shot.corners_left_px.reshape(-1, 1, 2), RIG.left.K, RIG.left.dist).reshape(-1, 2)
    right = cv2.undistortPoints(shot.corners_right_px.reshape(-1, 1, 2), RIG.right.K, RIG.right.dist).reshape(-1, 2)
    p_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    p_right = np.hstack([RIG.right.R, RIG.right.T[:, None]])
    homogeneous = cv2.triangulatePoints(p_left, p_right, left.T, right.T)
    points = (homogeneous[:3] / homogeneous[3]).T
    assert np.abs(points - shot.corners_rig_mm).max() < 1e-3


@pytest.mark.slow
def test_calibrating_on_rendered_boards_recovers_the_lens():
    rng = np.random.default_rng(8)
    object_points = np.hstack([renderer.CALIBRATION_BOARD.corner_positions(), np.zeros((54, 1))]).astype(np.float32)
    obj, img = [], []
    for _ in range(10):
        shot = renderer.render_pair(
            RIG,
            renderer.CALIBRATION_BOARD,
            renderer.flat_surface,
            calibration_pose(rng),
            renderer.Look.random(rng),
            rng,
        )
        ok, corners = cv2.findChessboardCorners(shot.left, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
        if ok:
            corners = cv2.cornerSubPix(
                shot.left, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
            )
            obj.append(object_points)
            img.append(corners)
    assert len(obj) >= 9
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, RIG.left.size, None, None)
    assert rms < CALIBRATION_RMS_PX
    assert abs(K[0, 0] / RIG.left.K[0, 0] - 1) < FOCAL_WITHIN
    assert np.abs(K[:2, 2] - RIG.left.K[:2, 2]).max() < 5.0
    assert abs(dist[0, 0] - RIG.left.dist[0]) < K1_WITHIN


@pytest.mark.slow
def test_side_by_side_video_has_timestamps_and_truth(tmp_path):
    truth_path = stereo_capture.write_video(tmp_path / "session", seconds=0.3, fps=30, motion_seed=5)
    doc = json.loads(truth_path.read_text())
    video = tmp_path / doc["video"]
    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == len(doc["records"]) == 9
    assert frames[0].shape[:2] == (720, 2560)
    motion = DeformationSequence(np.random.default_rng(5))
    for record in doc["records"]:
        assert record["time_s"] == pytest.approx(record["frame"] / 30, abs=1e-6)
        expected = plate.feature_points(motion.at(record["time_s"]))
        assert np.allclose(record["points_mm"], expected, atol=1e-4)
    ok, corners = cv2.findChessboardCornersSB(
        cv2.cvtColor(frames[4][:, 1280:], cv2.COLOR_BGR2GRAY), (5, 4), flags=SB_FLAGS
    )
    assert ok  # the right half is the right camera's view of the patch
    assert matched_error(corners.reshape(-1, 2), np.array(doc["records"][4]["corners_right_px"]), (5, 4)) < 0.3


@pytest.mark.slow
def test_views_command_writes_pairs_and_truth(tmp_path):
    out = tmp_path / "calib"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "shapesense",
            "sim",
            "views",
            "--board",
            "calibration",
            "--pairs",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    doc = json.loads((out / "truth.json").read_text())
    assert doc["board"]["corners"] == [9, 6] and len(doc["records"]) == 2
    assert cv2.imread(str(out / doc["records"][1]["right"]), cv2.IMREAD_GRAYSCALE).shape == (720, 1280)
    assert set(doc["rig"]) >= {"K1", "D1", "K2", "D2", "R", "T"}


def test_a_video_rendered_in_parts_joins_into_one_with_every_frame_and_its_truth(tmp_path):
    rig = default_rig(320, 180, focal_px=262.5)  # small: the parts' join is under test, not the rendering
    parts = [
        stereo_capture.write_video(tmp_path / f"part{i}", 0.4, fps=10, motion_seed=5, rig=rig, frames=numbers)
        for i, numbers in enumerate((range(0, 2), range(2, 4)))
    ]
    doc = json.loads(stereo_capture.join_videos(parts, tmp_path / "whole").read_text())
    assert [r["frame"] for r in doc["records"]] == [0, 1, 2, 3] and doc["fps"] == 10
    motion = DeformationSequence(np.random.default_rng(5))
    for record in doc["records"]:  # each part rendered its own frame numbers on the one motion clock
        assert np.allclose(record["points_mm"], plate.feature_points(motion.at(record["frame"] / 10)), atol=1e-4)
    capture = cv2.VideoCapture(str(tmp_path / doc["video"]))
    frames = []
    while (frame := capture.read())[0]:
        frames.append(frame[1])
    assert len(frames) == 4 and frames[0].shape[:2] == (180, 640)
    first = cv2.VideoCapture(str(tmp_path / "part1.avi")).read()[1]
    assert np.abs(frames[2].astype(int) - first.astype(int)).mean() < 3  # part 1's first frame is frame 2
