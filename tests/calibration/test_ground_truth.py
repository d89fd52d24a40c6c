"""Ground truth from the stereo rig on the twin's rendered images: detection, numbering, frame, accuracy."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from shapesense.calibration import ground_truth as gt
from shapesense.sim.physics import plate
from shapesense.sim.render import renderer
from shapesense.sim.render.stereo_rig import default_rig, facing_pose, patch_pose
from test_stereo_calibration import shared_pairs

RIG = default_rig()
GEOMETRY = gt.RigGeometry(RIG.left.K, RIG.left.dist, RIG.right.K, RIG.right.dist, RIG.right.R, RIG.right.T)


def shot(deformation, pose, rng):
    return renderer.render_pair(
        RIG, renderer.PATCH_BOARD, renderer.patch_surface(deformation), pose, renderer.Look.random(rng), rng
    )


@pytest.mark.parametrize("spin_deg", [0.0, 90.0, 180.0, 270.0])
def test_numbering_follows_the_dataset_whatever_the_patch_orientation(spin_deg):
    rng = np.random.default_rng(int(spin_deg))
    pose = facing_pose(190.0, (10.0, 0.0, spin_deg))
    flat = shot(plate.FLAT, pose, rng)
    found = gt.detect_patch(flat.left)
    truth = RIG.left.project(pose.apply(plate.surface_points(plate.FLAT, plate.feature_points_flat())))
    assert found is not None and np.abs(found - truth).max() < 0.3  # px, point by point


@pytest.mark.slow
def test_labels_match_the_renderers_truth_within_a_fifth_of_a_millimetre():
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(2):
        pose = patch_pose(rng)
        flat = shot(plate.FLAT, pose, rng)
        rotation = gt.rest_frame(gt.measure(GEOMETRY, flat.left, flat.right))
        assert np.abs(rotation - pose.R).max() < 0.005  # the frame is the patch's, not the camera's
        for _ in range(5):
            deformation = plate.random_deformation(rng)
            pair = shot(deformation, pose, rng)
            points = gt.measure(GEOMETRY, pair.left, pair.right)
            assert points is not None
            labels = gt.to_patch_frame(points, rotation)
            assert np.allclose(labels[10], 0.0)
            errors.append(np.linalg.norm(labels - plate.feature_points(deformation), axis=1).mean())
    assert np.mean(errors) < 0.2  # mm
    assert max(errors) < 0.3


def test_a_view_without_the_patch_gives_none():
    blank = np.full((720, 1280), 150, np.uint8)
    assert gt.detect_patch(blank) is None
    assert gt.measure(GEOMETRY, blank, blank) is None


@pytest.mark.slow
def test_the_fast_path_labels_rendered_views_as_the_exhaustive_detector_does():
    rng = np.random.default_rng(5)
    pose = patch_pose(rng)
    for _ in range(3):
        pair = shot(plate.random_deformation(rng), pose, rng)
        for view in (pair.left, pair.right):
            fast, path = gt.locate_corners(view)
            assert path in ("classic", "sb")  # the fast path, not the 1 s fallback
            ok, exhaustive = cv2.findChessboardCornersSB(
                view, gt.PATTERN, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
            )
            assert ok
            nearest = np.linalg.norm(fast.reshape(-1, 1, 2) - exhaustive.reshape(1, -1, 2), axis=2).min(axis=1)
            assert nearest.max() < 0.15  # px: the same corners, refined as well


@pytest.mark.slow
def test_the_fast_path_finds_the_same_corners_on_real_camera_images():
    folder = shared_pairs()
    medians = []
    for image in sorted(folder.glob("*.jpg")):
        gray = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
        fast, path = gt.locate_corners(gray, (9, 6))
        flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        ok, reference = cv2.findChessboardCornersSB(gray, (9, 6), flags=flags)
        if path not in ("classic", "sb") or not ok:
            continue
        nearest = np.linalg.norm(fast.reshape(-1, 1, 2) - reference.reshape(1, -1, 2), axis=2).min(axis=1)
        medians.append(float(np.median(nearest)))
    assert len(medians) >= 22  # of the 26 views (the reference misses one)
    assert max(medians) < 0.25 and np.median(medians) < 0.15  # px, on 640 x 480 images


def test_a_board_too_small_for_the_fast_path_is_still_found_by_the_exhaustive_one():
    rng = np.random.default_rng(8)
    pair = shot(plate.random_deformation(rng), patch_pose(rng), rng)
    far = cv2.resize(pair.left, None, fx=1 / 5, fy=1 / 5, interpolation=cv2.INTER_AREA)  # 13 px squares
    canvas = np.full((720, 1280), int(np.median(pair.left)), np.uint8)
    canvas[: far.shape[0], : far.shape[1]] = far
    assert all(gt._fast_corners(canvas, gt.PATTERN, name, 4) is None for name in ("classic", "sb"))
    corners, path = gt.locate_corners(canvas)
    assert path == "exhaustive"
    truth = (pair.corners_left_px + 0.5) / 5 - 0.5
    nearest = np.linalg.norm(corners.reshape(-1, 1, 2) - truth.reshape(1, -1, 2), axis=2).min(axis=1)
    assert nearest.max() < 0.3  # px of the small image
