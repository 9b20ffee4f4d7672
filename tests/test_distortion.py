"""checkerpose.distortion against OpenCV's own projection and undistortion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from checkerpose.distortion import TOLERANCE, check_invertible, distort, undistort

#: Realistic lenses, OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4), one per count.
OPENCV = {
    4: [-0.28, 0.07, 1e-3, -5e-4],
    5: [-0.3, 0.1, 8e-4, -3e-4, -0.02],
    8: [0.9, -0.3, 5e-4, 2e-4, 0.05, 1.2, -0.2, 0.08],
    12: [-0.25, 0.06, 6e-4, -4e-4, -0.01, 0.02, 0.01, -0.005, 1e-3, -2e-4, 5e-4, 1e-4],
}
FISHEYE = [0.05, -0.01, 0.004, -0.001]
#: The image of a 1280 × 1024 camera with f = 1000 px, in normalised coordinates.
IMAGE = np.array([[-0.64, -0.512], [0.64, 0.512]])


def _field(n: int, half: float = 0.6, seed: int = 11) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-half, half, (n, 2))


def _cv_project(xy: np.ndarray, dist, fisheye: bool = False) -> np.ndarray:
    points = np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3)
    zero = np.zeros((3, 1))
    if fisheye:
        out, _ = cv2.fisheye.projectPoints(points, zero, zero, np.eye(3), np.asarray(dist, float))
    else:
        out, _ = cv2.projectPoints(points, zero, zero, np.eye(3), np.asarray(dist, float))
    return out.reshape(-1, 2)


@pytest.mark.parametrize("count", sorted(OPENCV))
def test_distort_matches_cv2_project_points(count):
    xy = _field(500)
    np.testing.assert_allclose(distort(xy, OPENCV[count]), _cv_project(xy, OPENCV[count]), rtol=0, atol=1e-12)


def test_fisheye_distort_matches_cv2_fisheye_project_points():
    xy = _field(500, half=1.5)  # up to ~65° off axis
    np.testing.assert_allclose(
        distort(xy, FISHEYE, "fisheye"), _cv_project(xy, FISHEYE, fisheye=True), rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("count", sorted(OPENCV))
def test_undistort_inverts_distort_to_the_tolerance(count):
    xy = _field(2000, half=0.6)  # ±31° at f = 1000 px over a 1280 px wide image
    back, ok = undistort(distort(xy, OPENCV[count]), OPENCV[count])
    assert ok.all()
    np.testing.assert_allclose(back, xy, rtol=0, atol=1e-12)  # 1e-9 px at f = 1000 px
    assert np.max(np.abs(distort(back, OPENCV[count]) - distort(xy, OPENCV[count]))) <= TOLERANCE


def test_fisheye_undistort_inverts_distort():
    xy = _field(2000, half=1.5)
    back, ok = undistort(distort(xy, FISHEYE, "fisheye"), FISHEYE, "fisheye")
    assert ok.all()
    np.testing.assert_allclose(back, xy, rtol=0, atol=1e-12)


@pytest.mark.parametrize("count", sorted(OPENCV))
def test_undistort_agrees_with_cv2_undistort_points(count):
    dist = np.asarray(OPENCV[count], float)
    xd = distort(_field(300), dist)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    theirs = cv2.undistortPoints(xd.reshape(-1, 1, 2), np.eye(3), dist, criteria=criteria).reshape(-1, 2)
    ours, ok = undistort(xd, dist)
    assert ok.all()
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)  # cv2: ~1e-15 in 1000 steps


def test_fisheye_undistort_agrees_with_cv2_fisheye_undistort_points():
    xd = distort(_field(300, half=1.2), FISHEYE, "fisheye")
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    theirs = cv2.fisheye.undistortPoints(
        xd.reshape(-1, 1, 2), np.eye(3), np.asarray(FISHEYE, float), criteria=criteria
    ).reshape(-1, 2)
    ours, ok = undistort(xd, FISHEYE, "fisheye")
    assert ok.all()
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)


@pytest.mark.parametrize("count", sorted(OPENCV))
def test_zero_coefficients_are_the_identity(count):
    xy = _field(100, half=1.0)
    np.testing.assert_array_equal(distort(xy, np.zeros(count)), xy)
    back, ok = undistort(xy, np.zeros(count))
    assert ok.all()
    np.testing.assert_array_equal(back, xy)
    assert check_invertible(np.zeros(count), "opencv", IMAGE) == ""


def test_zero_fisheye_coefficients_are_the_equidistant_projection():
    xy = _field(100, half=1.0)
    r = np.hypot(xy[:, 0], xy[:, 1])
    expected = xy * (np.arctan(r) / r)[:, None]  # r_d = θ = atan r
    np.testing.assert_allclose(distort(xy, np.zeros(4), "fisheye"), expected, rtol=0, atol=1e-15)
    back, ok = undistort(expected, np.zeros(4), "fisheye")
    assert ok.all()
    np.testing.assert_allclose(back, xy, rtol=0, atol=1e-12)


def test_realistic_lenses_are_invertible_over_the_image():
    for dist in OPENCV.values():
        assert check_invertible(dist, "opencv", IMAGE) == ""
    assert check_invertible(FISHEYE, "fisheye", IMAGE * 2) == ""


def test_a_fold_gives_nan_and_a_mask_and_check_invertible_says_why():
    dist = [-0.5, 0.0, 0.0, 0.0]  # r_d = r - 0.5 r³ peaks at r = 1/√1.5 ≈ 0.816, r_d ≈ 0.544
    xd = np.array([[0.1, 0.0], [0.3, 0.2], [0.6, 0.0], [0.5, 0.5]])  # beyond the fold's image 0.544
    back, ok = undistort(xd, dist)
    np.testing.assert_array_equal(ok, [True, True, False, False])
    assert np.isnan(back[~ok]).all() and np.isfinite(back[ok]).all()
    np.testing.assert_allclose(distort(back[ok], dist), xd[ok], rtol=0, atol=TOLERANCE)
    reason = check_invertible(dist, "opencv", [[-0.6, -0.5], [0.6, 0.5]])
    assert reason.startswith("expected the distortion to be invertible") and "found" in reason
    assert check_invertible(dist, "opencv", [[-0.3, -0.3], [0.3, 0.3]]) == ""


def test_a_fisheye_whose_theta_d_turns_back_is_not_invertible():
    # θ_d = θ − 0.2 θ⁵ peaks at θ = 1 rad (θ_d = 0.8): a distorted radius of 1.27 has no preimage
    dist = [0.0, -0.2, 0.0, 0.0]
    back, ok = undistort([[0.3, 0.0], [0.9, 0.9]], dist, "fisheye")
    np.testing.assert_array_equal(ok, [True, False])
    assert np.isnan(back[1]).all()
    reason = check_invertible(dist, "fisheye", [[-0.9, -0.9], [0.9, 0.9]])
    assert reason.startswith("expected the distortion to be invertible") and "found" in reason
    assert check_invertible(dist, "fisheye", [[-0.5, -0.5], [0.5, 0.5]]) == ""


@pytest.mark.parametrize(
    ("dist", "model", "message"),
    [
        ([0.1, 0.0, 0.0], "opencv", "expected 4 or 5 or 8 or 12 or 14 opencv distortion coefficients, found 3"),
        ([0.1] * 13, "opencv", "expected 4 or 5 or 8 or 12 or 14 opencv distortion coefficients, found 13"),
        ([0.1] * 5, "fisheye", "expected 4 fisheye distortion coefficients, found 5"),
        ([0.1, np.nan, 0.0, 0.0], "opencv", "expected finite distortion coefficients"),
        ([0.1, 0.0, np.inf, 0.0], "fisheye", "expected finite distortion coefficients"),
        ([0.1] * 4, "pinhole", "expected a distortion model in"),
    ],
)
def test_bad_coefficients_are_errors_naming_expected_and_found(dist, model, message):
    for call in (
        lambda: distort(np.zeros((1, 2)), dist, model),
        lambda: undistort(np.zeros((1, 2)), dist, model),
        lambda: check_invertible(dist, model, IMAGE),
    ):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            call()


def test_the_radial_check_catches_a_root_past_the_fold(monkeypatch):
    # with the ray check reduced to the root itself, the point-reflected root of r_d = r − 0.5 r³ (x ≈ −1.65 for
    # x_d = 0.6, det J > 0 there) passes Newton; the radial check still finds dr_d/dr ≤ 0 before it
    from checkerpose import distortion

    monkeypatch.setattr(distortion, "RAY_SAMPLES", 1)
    reason = check_invertible([-0.5, 0.0, 0.0, 0.0], "opencv", [[0.6, 0.0], [0.6, 0.0]])
    assert reason.startswith("expected the radial distortion to increase (dr_d/dr > 0) out to 1.6"), reason
    assert "found dr_d/dr = " in reason and "at 0.8" in reason
