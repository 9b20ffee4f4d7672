"""Metrics against hand-computed values, and which pose of several is scored."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Pose
from checkerpose.estimate import ESTIMATOR_SPECS, EstimatorSpec
from checkerpose.eval.metrics import (
    attitude_error_deg,
    points_behind,
    pose_to_score,
    scored_pose,
    translation_error_mm,
    translation_error_percent,
)
from checkerpose.rotations import matrix_from_rotation_vector


def test_attitude_error_of_a_known_rotation_batched():
    R_true = np.eye(3)
    R_est = np.stack([matrix_from_rotation_vector([0, 0, np.radians(a)]) for a in (0.001, 1.0, 90.0)])
    np.testing.assert_allclose(attitude_error_deg(R_true, R_est), [0.001, 1.0, 90.0], rtol=1e-9)


def test_translation_errors():
    assert translation_error_mm([0, 0, 1600], [3, 4, 1600]) == pytest.approx(5.0)
    assert translation_error_percent([0, 0, 1600], [0, 0, 1616]) == pytest.approx(1.0)
    np.testing.assert_allclose(translation_error_mm(np.zeros(3), [[1, 0, 0], [0, 2, 0]]), [1, 2])


def _about_z(degrees: float) -> Pose:
    return Pose(matrix_from_rotation_vector([0.0, 0.0, np.radians(degrees)]), [0.0, 0.0, 1000.0])


#: Hand-built poses: 30°, 2° and 10° about z; the truth is the identity, so the nearest is the second.
POSES = (_about_z(30.0), _about_z(2.0), _about_z(10.0))


def _spec(several_exact_fits: bool) -> EstimatorSpec:
    return EstimatorSpec("x", lambda *a: None, 3, None, True, None, several_exact_fits, "")


def test_several_exact_fits_on_three_points_scores_the_pose_nearest_the_truth():
    assert pose_to_score(_spec(True), POSES, 3, np.eye(3)) is POSES[1]
    assert pose_to_score(ESTIMATOR_SPECS["church"], POSES, 3, _about_z(11.0).R) is POSES[2]


def test_otherwise_the_estimators_first_pose_is_scored():
    assert pose_to_score(_spec(True), POSES, 3, None) is POSES[0]  # no truth: its own order
    assert pose_to_score(_spec(True), POSES, 4, np.eye(3)) is POSES[0]  # a fourth point ranks them
    assert pose_to_score(_spec(False), POSES, 3, np.eye(3)) is POSES[0]  # one pose it ranks best
    assert pose_to_score(ESTIMATOR_SPECS["church4"], POSES, 4, np.eye(3)) is POSES[0]  # the fourth point chose


def test_no_pose_to_score_is_an_error():
    with pytest.raises(ValueError, match="expected at least one pose of x to score, found none"):
        pose_to_score(_spec(True), (), 3, np.eye(3))
    with pytest.raises(ValueError, match="expected at least one pose of x to score, found none"):
        scored_pose(_spec(True), (), THREE, np.eye(3))


#: Three target points (mm) and four more; 1000 mm ahead of the camera at the poses above.
THREE = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0]])
FOUR = np.vstack([THREE, [100.0, 100.0, 0.0]])


def _behind(pose: Pose) -> Pose:
    """``pose`` mirrored through the camera centre: the same attitude, the target 1000 mm behind the camera."""
    return Pose(pose.R, -pose.t)


def test_points_behind_the_camera_are_counted_on_or_behind_its_image_plane():
    assert points_behind(THREE, POSES[0]) == 0 and points_behind(THREE, _behind(POSES[0])) == 3
    # z = 0 counts: the target turned −90° about x (its y axis towards the camera) 100 mm ahead, so that
    # z = 100 − y: (0, 0, 0) and (100, 0, 0) at z = 100, (0, 100, 0) at z = 0 exactly
    tipped = Pose(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 100.0])
    assert tipped.apply(THREE)[:, 2].tolist() == [100.0, 100.0, 0.0]
    assert points_behind(THREE, tipped) == 1
    assert points_behind(THREE[:, :2], _behind(POSES[0])) == 3  # planar (N, 2) points


def test_of_several_exact_fits_on_three_points_those_behind_are_dropped_then_the_nearest_scored():
    nearest_behind = (POSES[0], _behind(POSES[1]), POSES[2])  # the nearest the truth (2°) is behind
    assert scored_pose(_spec(True), nearest_behind, THREE, np.eye(3)) == (POSES[2], "")
    assert scored_pose(_spec(True), (_behind(POSES[0]), POSES[2]), THREE, None) == (POSES[2], "")  # no truth
    pose, reason = scored_pose(_spec(True), tuple(map(_behind, POSES)), THREE, np.eye(3), name="mine")
    assert pose is None
    assert reason == "mine's pose puts 3 of 3 target points behind the camera (z ≤ 0): not a solution, not scored"


def test_otherwise_a_first_pose_behind_the_camera_is_refused_never_replaced_by_the_next():
    for spec, points in ((_spec(False), THREE), (_spec(True), FOUR), (ESTIMATOR_SPECS["church4"], FOUR)):
        pose, reason = scored_pose(spec, (_behind(POSES[1]), POSES[1]), points, np.eye(3))
        n = len(points)
        assert pose is None and reason == (
            f"{spec.name}'s pose puts {n} of {n} target points behind the camera (z ≤ 0): not a solution, not scored"
        )
        assert scored_pose(spec, (POSES[0], _behind(POSES[1])), points, np.eye(3)) == (POSES[0], "")
