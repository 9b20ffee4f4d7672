"""Metrics against hand-computed values, and which pose of several is scored."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Pose
from checkerpose.estimate import ESTIMATOR_SPECS, EstimatorSpec
from checkerpose.eval.metrics import attitude_error_deg, pose_to_score, translation_error_mm, translation_error_percent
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
