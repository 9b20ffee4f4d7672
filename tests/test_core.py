"""The core: Camera, Pose, Target, rotations and plugins against independent references."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from checkerpose import Camera, Pose, Target, rotations
from checkerpose.plugins import load_callable, resolve
from checkerpose.projection import pose_jacobian, project


def test_from_physical_matches_hand_computed_focal_length():
    camera = Camera.from_physical(18.0, 8.4, 1280, 1024)
    assert camera.fx == pytest.approx(18_000 / 8.4, rel=1e-15)  # 2142.857… px
    assert (camera.cx, camera.cy) == (639.5, 511.5)  # image centre, pixel centres at integers
    np.testing.assert_array_equal(camera.K, [[camera.fx, 0, 639.5], [0, camera.fy, 511.5], [0, 0, 1]])


def test_project_matches_opencv():
    rng = np.random.default_rng(1)
    camera = Camera(800.0, 780.0, 320.2, 239.7, 640, 480)
    rvec, tvec = rng.normal(size=3) * 0.5, np.array([0.1, -0.2, 5.0])
    points = np.column_stack([rng.uniform(-1, 1, (20, 2)), np.zeros(20)])
    expected, _ = cv2.projectPoints(points, rvec, tvec, camera.K, None)
    np.testing.assert_allclose(project(points, Pose.from_rvec(rvec, tvec), camera), expected.reshape(-1, 2), atol=1e-10)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(fx=0.0, fy=1.0, cx=0, cy=0, width=10, height=10), "fx"),
        (dict(fx=1.0, fy=-5.0, cx=0, cy=0, width=10, height=10), "fy"),
        (dict(fx=1.0, fy=1.0, cx=np.nan, cy=0, width=10, height=10), "cx"),
        (dict(fx=1.0, fy=1.0, cx=0, cy=0, width=0, height=10), "width"),
    ],
)
def test_camera_refuses_bad_intrinsics(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Camera(**kwargs)


def test_project_refuses_points_behind_the_camera():
    camera = Camera(100.0, 100.0, 0, 0, 10, 10)
    with pytest.raises(ValueError, match="in front of the camera"):
        camera.project([[0.0, 0.0, -1.0]])


def test_pose_conversions_match_opencv_and_scipy():
    rng = np.random.default_rng(2)
    for _ in range(50):
        axis = rng.normal(size=3)
        rvec = axis / np.linalg.norm(axis) * rng.uniform(0, np.pi - 1e-3)  # rvec angles in [0, π)
        pose = Pose.from_rvec(rvec, rng.normal(size=3))
        R_cv, _ = cv2.Rodrigues(rvec)
        np.testing.assert_allclose(pose.R, R_cv, atol=1e-12)
        np.testing.assert_allclose(pose.rvec, rvec, atol=1e-12)
        q_scipy = Rotation.from_rotvec(rvec).as_quat()  # (x, y, z, w)
        q_scipy = np.roll(q_scipy, 1) * np.sign(q_scipy[3])
        np.testing.assert_allclose(pose.quaternion, q_scipy, atol=1e-12)
        np.testing.assert_allclose(Pose.from_quaternion(pose.quaternion, pose.t).R, pose.R, atol=1e-12)


def test_pose_compose_and_inverse():
    rng = np.random.default_rng(3)
    a = Pose.from_rvec(rng.normal(size=3), rng.normal(size=3))
    b = Pose.from_rvec(rng.normal(size=3), rng.normal(size=3))
    points = rng.normal(size=(5, 3))
    np.testing.assert_allclose((a @ b).apply(points), a.apply(b.apply(points)), atol=1e-12)
    identity = a @ a.inverse()
    np.testing.assert_allclose(identity.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(identity.t, 0, atol=1e-12)


def test_pose_refuses_a_reflection():
    with pytest.raises(ValueError, match=r"det R = \+1"):
        Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match="orthonormal"):
        Pose(np.eye(3) * 2, np.zeros(3))


def test_attitude_error_matches_scipy_including_tiny_and_large_angles():
    rng = np.random.default_rng(4)
    for angle in [1e-9, 1e-6, 1e-3, 0.5, 2.0, np.pi - 1e-6]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R1 = Rotation.random(random_state=rng).as_matrix()
        R2 = Rotation.from_rotvec(axis * angle).as_matrix() @ R1
        assert rotations.attitude_error(R2, R1) == pytest.approx(angle, rel=1e-7, abs=1e-15)


def test_icosahedral_group_is_a_group_of_60_proper_rotations():
    group = rotations.icosahedral_group()
    assert group.shape == (60, 3, 3)
    for R in group:
        rotations.check_matrix(R, tolerance=1e-12)
    # closed under multiplication, and distinct
    products = np.einsum("aij,bjk->abik", group, group).reshape(-1, 3, 3)
    distances = np.abs(products[:, None] - group[None]).max(axis=(2, 3))
    assert np.all(distances.min(axis=1) < 1e-9)
    pairwise = np.abs(group[:, None] - group[None]).max(axis=(2, 3)) + np.eye(60) * 9
    assert pairwise.min() > 0.1
    # its rotation angles: 0 (×1), 72°/144° (×24), 120° (×20), 180° (×15)
    angles = np.round(np.degrees([rotations.attitude_error(R, np.eye(3)) for R in group])).astype(int)
    assert {a: int(np.sum(angles == a)) for a in set(angles)} == {0: 1, 72: 12, 144: 12, 120: 20, 180: 15}


def test_target_corner_order_and_outer_corners():
    target = Target(squares_x=5, squares_y=4, square_mm=10.0, margin_mm=5.0)
    assert target.pattern == (4, 3)
    corners = target.corners()
    assert corners.shape == (12, 3)
    np.testing.assert_array_equal(corners[:, 2], 0)
    # row-major from the top-left, origin at the grid centre
    np.testing.assert_allclose(corners[0], [-15, -10, 0])
    np.testing.assert_allclose(corners[1], [-5, -10, 0])
    np.testing.assert_allclose(corners[4], [-15, 0, 0])
    np.testing.assert_allclose(corners.mean(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(target.outer_corners()[:, :2], [[-15, -10], [15, -10], [15, 10], [-15, 10]])
    assert target.size_mm == (60.0, 50.0)


def test_target_order_matches_opencv_object_points_convention():
    # OpenCV's calibration samples build object points as j*square (rows) / i*square (cols), row-major.
    target = Target(7, 6, 25.0)
    cols, rows = target.pattern
    opencv = np.zeros((rows * cols, 3))
    opencv[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * 25.0
    np.testing.assert_allclose(target.corners() - target.corners()[0], opencv)


@pytest.mark.parametrize(
    "args, message",
    [
        ((4, 4, 10.0, 0.0, "chess"), "kind in"),
        ((5, 4, 10.0, 0.0, "charuco", 7.0, "DICT_9X9_50"), "charuco dictionary in"),
        ((5, 4, 10.0, 0.0, "charuco", 10.0, "DICT_4X4_50"), "marker_mm < square_mm"),
        ((15, 10, 10.0, 0.0, "charuco", 7.0, "DICT_4X4_50"), "at least 75 markers"),
        ((5, 4, 10.0, 0.0, "checker", 7.0), "no marker_mm on a checker"),
        ((1, 4, 10.0), "squares_x"),
        ((5, 4, -1.0), "square_mm"),
        ((5, 4, 1.0, -2.0), "margin_mm"),
    ],
)
def test_target_refuses_bad_specs(args, message):
    with pytest.raises(ValueError, match=message):
        Target(*args)


@pytest.mark.parametrize(
    "squares, turns",
    [((5, 4), 1), ((9, 7), 2), ((8, 6), 2), ((7, 7), 4), ((6, 6), 2)],
)
def test_symmetric_boards_are_accepted_with_every_labelling_a_rotation_of_the_grid(squares, turns):
    """Both counts odd or both even: a half turn (and on an odd square board a quarter turn) maps the board's
    squares, colours included, onto themselves; each labelling is that rotation of the corner grid."""
    target = Target(*squares, 10.0)
    assert target.symmetric == (turns > 1)
    labellings = target.labellings()
    assert labellings.shape == (turns, len(target.corners()))
    np.testing.assert_array_equal(labellings[0], np.arange(len(target.corners())))
    corners = target.corners()[:, :2]
    for labelling in labellings:
        assert sorted(labelling) == list(range(len(corners)))  # a permutation
        moved = corners[labelling]
        # a rotation about the centre by a multiple of 90° (hand-derived matrices) takes each corner to its label's
        rotations = [np.array([[c, -s], [s, c]]) for c, s in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        found = [R for R in rotations if np.allclose(corners @ R.T, moved)]
        assert len(found) == 1
        # ... and keeps every square's colour: square (i, j) is black when i + j is even (the top-left one black)
        sx, sy = squares
        i, j = np.meshgrid(np.arange(sx), np.arange(sy))
        centres = np.stack([(i - (sx - 1) / 2).ravel(), (j - (sy - 1) / 2).ravel()], axis=-1)
        turned = centres @ found[0].T + [(sx - 1) / 2, (sy - 1) / 2]
        assert np.all((np.round(turned).sum(axis=1) % 2) == (i + j).ravel() % 2)


def test_a_charuco_target_round_trips_through_its_dict():
    target = Target(5, 4, 10.0, 2.0, "charuco", 7.0, "DICT_4X4_50")
    assert Target(**target.to_dict()) == target and not target.symmetric
    assert "kind" not in Target(5, 4, 10.0).to_dict()  # a checker's dict as before


def test_pose_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    camera = Camera(900.0, 850.0, 320.0, 240.0, 640, 480)
    pose = Pose.from_rvec([0.3, -0.4, 0.2], [0.1, 0.2, 6.0])
    points = np.column_stack([rng.uniform(-1, 1, (6, 2)), np.zeros(6)])
    J = pose_jacobian(points, pose, camera)
    h = 1e-6
    numeric = np.zeros_like(J)
    for k in range(6):
        delta = np.zeros(6)
        delta[k] = h
        plus = Pose(rotations.matrix_from_rotation_vector(delta[:3]) @ pose.R, pose.t + delta[3:])
        delta[k] = -h
        minus = Pose(rotations.matrix_from_rotation_vector(delta[:3]) @ pose.R, pose.t + delta[3:])
        numeric[:, k] = (project(points, plus, camera) - project(points, minus, camera)).ravel() / (2 * h)
    np.testing.assert_allclose(J, numeric, rtol=1e-6, atol=1e-5)


def test_plugins_load_module_function_and_explain_failures():
    assert load_callable("numpy.linalg:norm") is np.linalg.norm
    assert resolve("numpy:sqrt", {}, "estimator") is np.sqrt
    with pytest.raises(ValueError, match="expected 'module:function'"):
        load_callable("numpy.linalg.norm")
    with pytest.raises(ValueError, match="cannot import module"):
        load_callable("no_such_module_xyz:f")
    with pytest.raises(ValueError, match="has no attribute"):
        load_callable("numpy:no_such_function")
    with pytest.raises(ValueError, match="unknown estimator 'nope'"):
        resolve("nope", {"a": len}, "estimator")


def test_the_aruco_dictionaries_are_opencvs_with_their_sizes():
    """Every dictionary a charuco target accepts is one of OpenCV's predefined ones, of the size stated."""
    cv2 = pytest.importorskip("cv2")
    from checkerpose.target import ARUCO_DICTIONARIES

    for name, size in ARUCO_DICTIONARIES.items():
        assert cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0] == size, name
