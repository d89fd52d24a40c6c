"""Ground truth from the stereo rig on the twin's rendered images: detection, numbering, frame, accuracy."""

from __future__ import annotations

import numpy as np
import pytest
from shapesense.calibration import ground_truth as gt
from shapesense.sim import plate, renderer
from shapesense.sim.stereo_rig import default_rig, facing_pose, patch_pose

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
