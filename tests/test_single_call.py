"""The single-call fast paths keep every check: remembered target verdicts, the broadcast coincidence
check, the starts that skip re-validation, and poses built without re-checking the rotation."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose import Camera, Pose
from checkerpose.estimate import church, perspective, projective
from checkerpose.projection import project

CAMERA = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)
TRUTH = Pose.from_rvec([0.3, -0.2, 0.1], [5.0, -3.0, 600.0])


def _grid(nx: int, ny: int) -> np.ndarray:
    return np.array([[x, y] for y in np.linspace(-60, 60, ny) for x in np.linspace(-80, 80, nx)])


def test_a_target_changed_in_place_after_a_success_is_checked_again():
    """The verdict is remembered by value: the same array, made collinear, is refused."""
    obj = _grid(2, 2)
    img = project(obj, TRUTH, CAMERA)
    assert perspective(obj, img, CAMERA)
    obj[:, 1] = 0.0  # the four points now on the x axis (two pairs coincide too: move them apart)
    obj[:, 0] = [0.0, 1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="expected object points not all on one line, found them collinear"):
        perspective(obj, img, CAMERA)


def test_a_refusal_is_raised_every_time():
    obj = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    img = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0], [0.0, 10.0]])
    for _ in range(3):
        with pytest.raises(ValueError, match="expected distinct object points, found points 1 and 2 coincident"):
            projective(obj, img, CAMERA)


def test_a_near_degenerate_target_fails_every_time_with_its_reason():
    obj = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 1e-3], [150.0, 0.0]])  # σ2/σ1 ≈ 4e-6
    img = project(obj, TRUTH, CAMERA)
    for _ in range(2):
        result = perspective(obj, img, CAMERA)
        assert not result and result.reason.startswith("near-degenerate target")


@pytest.mark.parametrize("n", [8, 16, 17, 48])
def test_coincident_points_are_named_by_the_lowest_pair_on_both_sides_of_the_broadcast_limit(n):
    """N ≤ 16 by one broadcast array, above by pdist: the same pair (hand-placed: 5 onto 2, 9 onto 7)."""
    obj = np.column_stack([10.0 * np.arange(n), 7.0 * (np.arange(n) % 3)])
    img = project(obj, TRUTH, CAMERA)
    img[5] = img[2] + 1e-12
    if n > 9:
        img[9] = img[7]
    with pytest.raises(ValueError, match="expected distinct image points, found points 2 and 5 coincident"):
        perspective(obj, img, CAMERA)


def test_three_points_are_solved_by_church_starts_as_by_church():
    obj = np.array([[-50.0, -40.0], [60.0, -30.0], [-10.0, 55.0]])
    img = project(obj, TRUTH, CAMERA)
    refined = perspective(obj, img, CAMERA)
    exact = church(obj, img, CAMERA)
    assert refined and exact
    errors = [np.max(np.abs(p.R - TRUTH.R)) for p in refined.poses]
    assert min(errors) < 1e-9  # the truth is one of the exact fits (noise-free)
    assert len(refined.poses) == len(exact.poses)


def test_pose_constructor_still_refuses_a_non_rotation():
    with pytest.raises(ValueError, match="expected an orthonormal matrix"):
        Pose(np.diag([1.0, 1.0, 1.1]), np.zeros(3))
