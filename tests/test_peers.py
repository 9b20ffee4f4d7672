"""The peers as plugins (``checkerpose[peers]``): PoseLib's and COLMAP's solvers as estimators, libcbdetect's and
chess-corners' detectors as detectors, their versions in provenance.

Each test imports its peer with ``pytest.importorskip``: without the extra the suite still passes. The
references are independent: OpenCV (``cv2.solvePnPRefineLM``, ``cv2.projectPoints``), exact projections of a
known pose, and the peers' own raw outputs.
"""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys

import cv2
import numpy as np
import pytest
from _helpers import random_configuration
from click.testing import CliRunner

from checkerpose import Camera, Pose, Target
from checkerpose.estimate._estimate import pose_covariance
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

#: Each peer estimator and the library it needs.
PEER_ESTIMATORS = {"poselib": "poselib", "poselib_ransac": "poselib", "pycolmap": "pycolmap"}
ROBUST = ("poselib_ransac", "pycolmap")
#: Each peer detector and the library it needs.
PEER_DETECTORS = {"cbdetect": "libCBDetect", "chess": "chess_corners"}


def _estimator(name: str):
    pytest.importorskip(PEER_ESTIMATORS[name])
    from checkerpose.estimate import ESTIMATORS

    return ESTIMATORS[name]


def _detector(name: str):
    pytest.importorskip(PEER_DETECTORS[name])
    from checkerpose.detect import DETECTORS

    return DETECTORS[name]


# --------------------------------------------------------------------------------------------- estimators


@pytest.mark.parametrize("name", PEER_ESTIMATORS)
def test_a_peer_estimator_recovers_an_exact_pose_on_noise_free_data(name):
    """Exact projections of random planar views (OpenCV's protocol, scipy's random rotations) and of a non-planar
    set: every peer converges to the pose to 1e-9 rad and 1e-9 of the distance. Each ends in a Newton-type
    refinement run to machine precision (PoseLib at gradient and step tolerances 1e-16, COLMAP's Ceres at
    gradient tolerance 1e-12): on exact data it stops within rounding (~1e-14) of the truth; 1e-9 leaves room
    for ill-conditioned views and is still 1e5 below the error of σ = 0.1 px of noise."""
    estimator = _estimator(name)
    rng = np.random.default_rng(20)
    for _ in range(10):
        view = random_configuration(rng, n_points=20)
        estimate = estimator(view.object_points, view.image_points, view.camera)
        assert estimate, estimate.reason
        assert attitude_error(estimate.pose.R, view.pose.R) < 1e-9
        assert np.linalg.norm(estimate.pose.t - view.pose.t) < 1e-9 * np.linalg.norm(view.pose.t)
        assert estimate.rms < 1e-8
        assert estimate.method == name
        if name in ROBUST:
            assert estimate.inliers.dtype == np.bool_ and estimate.inliers.all()
        else:
            assert estimate.inliers is None  # a method using every point
    view = random_configuration(rng, n_points=20)
    raised = view.object_points.copy()
    raised[:, 2] = rng.uniform(-0.5, 0.5, len(raised))  # a non-planar target (poselib: the 3 × 4 DLT start)
    estimate = estimator(raised, project(raised, view.pose, view.camera), view.camera)
    assert estimate, estimate.reason
    assert attitude_error(estimate.pose.R, view.pose.R) < 1e-9


def _least_squares_reference(obj, img, camera: Camera, start: Pose) -> Pose:
    """cv2.solvePnPRefineLM from ``start`` to its tightest criteria: OpenCV's least-squares pose."""
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
    rvec, tvec = cv2.solvePnPRefineLM(
        obj, img, camera.K, None, cv2.Rodrigues(start.R)[0], start.t.reshape(3, 1).copy(), criteria
    )
    return Pose(cv2.Rodrigues(rvec)[0], tvec.ravel())


@pytest.mark.parametrize("name", PEER_ESTIMATORS)
def test_a_peer_estimator_agrees_with_opencv_on_noisy_data(name):
    """σ = 0.5 px on 40 points: ``poselib`` minimises the same least-squares error as cv2.solvePnPRefineLM, so
    both reach one minimum (to 1e-6 rad, where the noise moves the pose by ~3e-3 rad). The robust peers end on
    other objectives (PoseLib's and COLMAP's Cauchy losses, over their inliers): they agree with the
    least-squares pose within its own standard deviation, σ²(JᵀJ)⁻¹ (the Cramér–Rao bound)."""
    estimator = _estimator(name)
    rng = np.random.default_rng(21)
    for _ in range(10):
        view = random_configuration(rng, n_points=40, max_tilt_deg=60.0)
        noisy = view.image_points + rng.normal(0.0, 0.5, view.image_points.shape)
        reference = _least_squares_reference(view.object_points, noisy, view.camera, view.pose)
        estimate = estimator(view.object_points, noisy, view.camera)
        assert estimate, estimate.reason
        difference = attitude_error(estimate.pose.R, reference.R)
        if name in ROBUST:
            covariance = pose_covariance(view.object_points, reference, view.camera, 0.5**2)
            assert difference < np.sqrt(np.trace(covariance[:3, :3]))
        else:
            assert difference < 1e-6
            np.testing.assert_allclose(estimate.pose.t, reference.t, rtol=1e-6)


def _grid_view(seed: int):
    """A 8 × 6 grid of 20 mm squares at 400 mm, tilted 30°, on a 1280 × 1024 camera: object points (48, 3) mm,
    exact image points (48, 2) px, the camera and the pose."""
    xs, ys = np.meshgrid(np.arange(8) * 20.0 - 70.0, np.arange(6) * 20.0 - 50.0)
    obj = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(48)])
    camera = Camera(2000.0, 2000.0, 639.5, 511.5, 1280, 1024)
    rng = np.random.default_rng(seed)
    pose = Pose(matrix_from_rotation_vector([np.radians(30.0), 0.2, rng.uniform(-np.pi, np.pi)]), [5.0, -3.0, 400.0])
    return obj, project(obj, pose, camera), camera, pose


@pytest.mark.parametrize("name", ROBUST)
def test_a_robust_peers_inliers_are_the_points_not_moved(name):
    """10 of 48 corners moved 10–50 px (seeded, a uniform direction), σ = 0.1 px on the rest: the inlier mask is
    exactly the unmoved points (threshold 2 px: 20σ above the noise, 5× below the smallest move), and the pose is
    OpenCV's least-squares pose on the true inliers within its standard deviation."""
    estimator = _estimator(name)
    for seed in range(5):
        obj, exact, camera, pose = _grid_view(seed)
        rng = np.random.default_rng(100 + seed)
        image = exact + rng.normal(0.0, 0.1, exact.shape)
        moved = rng.choice(48, size=10, replace=False)
        angle = rng.uniform(0.0, 2 * np.pi, 10)
        image[moved] += rng.uniform(10.0, 50.0, 10)[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        truly_in = np.ones(48, bool)
        truly_in[moved] = False
        estimate = estimator(obj, image, camera)
        assert estimate, estimate.reason
        assert estimate.inliers.tolist() == truly_in.tolist()
        reference = _least_squares_reference(obj[truly_in], image[truly_in], camera, pose)
        covariance = pose_covariance(obj[truly_in], reference, camera, 0.1**2)
        assert attitude_error(estimate.pose.R, reference.R) < np.sqrt(np.trace(covariance[:3, :3]))
        # the RMS is over the inliers: the noise's, not the outliers'
        assert estimate.rms < 0.3


@pytest.mark.parametrize("name", ROBUST)
def test_a_robust_peer_is_reproducible_and_takes_its_tuning(name):
    """The default seed is fixed: two calls give the same pose bit for bit; a threshold above every move makes
    every point an inlier."""
    estimator = _estimator(name)
    obj, image, camera, _ = _grid_view(7)
    image = image.copy()
    image[:5] += 8.0
    first, second = estimator(obj, image, camera), estimator(obj, image, camera)
    assert np.array_equal(first.pose.R, second.pose.R) and np.array_equal(first.inliers, second.inliers)
    assert first.inliers.sum() == 43
    assert estimator(obj, image, camera, threshold_px=20.0, seed=3).inliers.all()


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("threshold_px", -1.0),
        ("threshold_px", 0.0),
        ("threshold_px", float("nan")),
        ("threshold_px", float("inf")),
        ("confidence", 1.5),
        ("confidence", 1.0),
        ("max_iterations", 0),
        ("max_iterations", 2.5),
        ("seed", -1),
        ("seed", 2**33),
    ],
)
@pytest.mark.parametrize("name", ROBUST)
def test_a_robust_peers_bad_tuning_is_refused_naming_the_parameter(name, option, value):
    """The robust peers check their tuning as checkerpose's own ``ransac`` does: a ValueError naming the
    parameter, never a pose (PoseLib took a threshold of −1 px and kept every point) nor the peer's own error
    (COLMAP's C++ check on a threshold of 0, pybind's TypeError on a 33-bit seed)."""
    estimator = _estimator(name)
    obj, image, camera, _ = _grid_view(2)
    with pytest.raises(ValueError, match=option):
        estimator(obj, image, camera, **{option: value})


@pytest.mark.parametrize("name", PEER_ESTIMATORS)
def test_a_peer_takes_a_distorted_camera_through_its_own_lens_model(name):
    """OpenCV's model (k1 k2 p1 p2 k3, the peers' FULL_OPENCV) and the fisheye (OPENCV_FISHEYE), the image points
    cv2.projectPoints' / cv2.fisheye.projectPoints': the pose to 1e-8 rad. Thin-prism terms the peers' models lack
    are a failure saying so, never an answer on the wrong lens."""
    estimator = _estimator(name)
    obj, _, pinhole, pose = _grid_view(3)
    rvec, tvec = cv2.Rodrigues(pose.R)[0], pose.t.reshape(3, 1)
    for model, lens in (("opencv", (-0.25, 0.08, 0.001, -0.0005, 0.01)), ("fisheye", (0.05, -0.02, 0.003, 0.001))):
        camera = Camera(pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy, 1280, 1024, distortion=lens, model=model)
        project_points = cv2.fisheye.projectPoints if model == "fisheye" else cv2.projectPoints
        image = project_points(obj.reshape(-1, 1, 3), rvec, tvec, camera.K, camera.dist)[0].reshape(-1, 2)
        estimate = estimator(obj, image, camera)
        assert estimate, (model, estimate.reason)
        assert attitude_error(estimate.pose.R, pose.R) < 1e-8, model
    prism = Camera(2000.0, 2000.0, 639.5, 511.5, 1280, 1024, distortion=(-0.1, 0, 0, 0, 0, 0, 0, 0, 1e-3, 0, 0, 0))
    image = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, prism.K, prism.dist)[0].reshape(-1, 2)
    estimate = estimator(obj, image, prism)
    assert not estimate and "no thin-prism or tilt terms" in estimate.reason


@pytest.mark.parametrize("name", PEER_ESTIMATORS)
def test_a_peer_estimators_spec_states_its_counts(name):
    _estimator(name)
    from checkerpose.estimate import ESTIMATOR_SPECS

    spec = ESTIMATOR_SPECS[name]
    assert (spec.min_points, spec.exact_points, spec.planar_only, spec.several_exact_fits) == (4, None, False, False)
    obj, image, camera, _ = _grid_view(1)
    with pytest.raises(ValueError, match="expected at least 4 points, found 3"):
        spec.function(obj[:3], image[:3], camera)


def test_an_estimator_of_a_peer_not_installed_is_not_registered_and_says_what_to_install():
    """With PoseLib and pycolmap unimportable (None in sys.modules) in a fresh interpreter, neither is registered
    and the hint names the extra."""
    code = (
        "import sys; sys.modules['poselib'] = None; sys.modules['pycolmap'] = None\n"
        "from checkerpose.estimate import ESTIMATORS\n"
        "from checkerpose.estimate.peers import missing_peer_estimators\n"
        "print(sorted(set(ESTIMATORS) & {'poselib', 'poselib_ransac', 'pycolmap'}), missing_peer_estimators())\n"
        "from checkerpose.plugins import resolve\n"
        "try:\n"
        "    resolve('poselib', ESTIMATORS, 'estimator', missing_peer_estimators())\n"
        "except ValueError as error:\n"
        "    print(error)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    registered, message = done.stdout.splitlines()[0], done.stdout.splitlines()[-1]
    assert registered.startswith("[] {'poselib': 'checkerpose[peers] (PoseLib)'")
    assert message == "estimator 'poselib' is not installed here: install checkerpose[peers] (PoseLib) to use it"


# ---------------------------------------------------------------------------------------------- detectors

CAMERA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
TARGET = Target(9, 8, 20.0, 20.0)


@pytest.fixture(scope="module")
def rendered():
    """One render of a tilted, rolled board with the low-noise sensor, and its exact corners (N, 2) px."""
    from checkerpose.render import CheckerScene, RenderSettings
    from checkerpose.render.sensor import SensorModel

    pose = Pose.from_rvec([0.3, -0.2, 2.5], [5.0, -3.0, 650.0])
    scene = CheckerScene(CAMERA, TARGET, RenderSettings(spp=16))
    image = SensorModel.from_names("low", 1.0).apply(scene.render(pose, seed=2), 0)
    return image, project(TARGET.corners(), pose, CAMERA)


#: The bound every detector meets on such renders (tests/test_detect.py); the peers' own sub-pixel
#: refinements are to reach it too.
MAX_CORNER_ERROR_PX = 0.5


def test_cbdetect_finds_the_board_with_libcbdetects_own_corners(rendered):
    """Every corner found, in target order, within MAX_CORNER_ERROR_PX of the truth; each one of the corners
    libcbdetect itself reports for the image (its positions, not a refit)."""
    detector = _detector("cbdetect")
    from libCBDetect import Checkerboard

    from checkerpose.detect._detection import as_grey_float

    image, truth = rendered
    detection = detector(image, TARGET)
    assert detection.status == "ok", detection.reason
    assert detection.detector == "cbdetect"
    assert np.max(np.linalg.norm(detection.corners - truth, axis=1)) < MAX_CORNER_ERROR_PX
    board = Checkerboard()
    board.show_processing = False
    grey = as_grey_float(image)
    board.array_norm_to_image(grey, *grey.shape)
    board.find_corners()
    board.find_board_from_corners()
    u, v = np.zeros((board.rows, board.cols)), np.zeros((board.rows, board.cols))
    board.get_board_corners(u, v)
    own = np.column_stack([u.ravel(), v.ravel()])
    assert np.all(np.min(np.linalg.norm(detection.corners[:, None] - own[None], axis=2), axis=1) == 0.0)


def test_chess_finds_the_board_with_chess_corners_own_corners(rendered):
    """The grid assembled by checkerpose's grid growth, every corner one chess-corners reported (bit for bit),
    in target order, within MAX_CORNER_ERROR_PX of the truth."""
    detector = _detector("chess")
    import chess_corners

    from checkerpose.detect._detection import as_grey8

    image, truth = rendered
    detection = detector(image, TARGET)
    assert detection.status == "ok", detection.reason
    assert np.max(np.linalg.norm(detection.corners - truth, axis=1)) < MAX_CORNER_ERROR_PX
    own = np.asarray(chess_corners.Detector().detect(as_grey8(image)).xy, dtype=np.float64)
    assert np.all(np.min(np.linalg.norm(detection.corners[:, None] - own[None], axis=2), axis=1) == 0.0)


@pytest.mark.parametrize("name", PEER_DETECTORS)
def test_a_peer_detector_on_no_board_says_why(name):
    """A blank image (on which libcbdetect 1.0.5's board growth would stop the process) and noise: not found,
    with the reason."""
    detector = _detector(name)
    for image in (np.full((120, 160), 128, np.uint8), np.random.default_rng(3).integers(0, 256, (120, 160), np.uint8)):
        detection = detector(image, TARGET)
        assert detection.status == "not_found" and detection.reason
        assert not detection.found.any()


# -------------------------------------------------------------------------------------- run and provenance

TINY = """\
name = "tiny_peers"
count = 2
seed = 5
[camera]
focal_mm = 3.0
pixel_um = 7.5
width = 320
height = 240
[target]
squares_x = 7
squares_y = 6
square_mm = 20.0
margin_mm = 20.0
[poses]
distance_mm = [550.0, 600.0]
tilt_deg = [10.0, 25.0]
[render]
spp = 4
[sensor]
bits = 16
"""


def test_run_takes_the_peers_by_name_and_provenance_names_their_versions(tmp_path):
    """``checkerpose run --detector cbdetect --detector chess --estimator poselib --estimator pycolmap`` on a
    two-item dataset: every row of each pair, and the peers' versions (importlib.metadata's) in provenance."""
    for library in ("libCBDetect", "chess_corners", "poselib", "pycolmap"):
        pytest.importorskip(library)
    from checkerpose.eval.cli import main
    from checkerpose.eval.results import read_results
    from checkerpose.provenance import provenance

    config = tmp_path / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    made = CliRunner().invoke(main, ["generate", str(config), "--out", str(tmp_path / "data"), "--no-progress"])
    assert made.exit_code == 0, made.output
    arguments = ["run", str(tmp_path / "data"), "--out", str(tmp_path / "r.csv"), "--no-progress"]
    for detector in ("cbdetect", "chess"):
        arguments += ["--detector", detector]
    for estimator in ("poselib", "pycolmap"):
        arguments += ["--estimator", estimator]
    result = CliRunner().invoke(main, arguments)
    assert result.exit_code == 0, result.output
    rows = [row for row in read_results(tmp_path / "r.csv") if row["subset"] == "all"]
    pairs = {(row["detector"], row["estimator"]) for row in rows if row["ok"]}
    assert pairs == {(d, e) for d in ("cbdetect", "chess") for e in ("poselib", "pycolmap")}, result.output
    assert all(row["rot_err_deg"] < 1.0 for row in rows if row["ok"])
    versions = provenance()
    for key, distribution in (
        ("poselib", "poselib"),
        ("pycolmap", "pycolmap"),
        ("libcbdetect", "libCBDetect"),
        ("chess_corners", "chess_corners"),
    ):
        assert versions[key] == importlib.metadata.version(distribution)
    assert list(versions)[-1] == "machine"


def test_provenance_of_a_peer_not_installed_says_so(monkeypatch):
    """Asking provenance for a peer's version where the peer is not installed names the peer as not installed
    (importlib.metadata made to find no PoseLib), not a bare "expected keys among"."""
    from checkerpose import provenance as module

    real = module._installed_version
    monkeypatch.setattr(
        module, "_installed_version", lambda names: module.NOT_INSTALLED if names == ("poselib",) else real(names)
    )
    module._provenance.cache_clear()
    try:
        assert "poselib" not in module.provenance()
        with pytest.raises(ValueError, match=r"\['poselib'\] name peers that are not installed"):
            module.provenance(keys=["numpy", "poselib"])
        with pytest.raises(ValueError, match="expected provenance keys among"):
            module.provenance(keys=["nothing"])
    finally:
        monkeypatch.undo()
        module._provenance.cache_clear()
