"""Outlier injection (checkerpose.eval.outliers) and the inlier columns of the Monte Carlo and `run`.

References: the injection's statistics against hand-derived values (counts, the uniform law of the distance
and direction, E[Δu²] = (a² + ab + b²)/6 for a distance uniform in [a, b]); the inlier scores against
estimators that return a known mask (tests/_outlier_plugins.py: an oracle that knows the exact image from
cv2.projectPoints, one that keeps every point) and OpenCV's cv2.solvePnPRansac.
"""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest
from _outlier_plugins import cv_ransac_ippe, keeps_every_point, oracle
from click.testing import CliRunner
from scipy import stats

from checkerpose import Camera, Pose, Target
from checkerpose.detect import Detection
from checkerpose.estimate import ESTIMATORS
from checkerpose.eval.cli import main
from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import Item, find_items
from checkerpose.eval.montecarlo import SWEEPS, run_monte_carlo
from checkerpose.eval.outliers import OutlierSettings, inject_outliers, inlier_scores, outlier_count
from checkerpose.eval.results import corners_path, outliers_path, read_corners, read_results
from checkerpose.eval.run import run, score_item

# --- the injection ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fraction, n, expected",
    [(10 / 48, 48, 10), (0.2, 56, 11), (0.25, 10, 3), (0.05, 10, 1), (0.04, 10, 0), (0.0, 48, 0), (0.99, 4, 4)],
)
def test_exactly_round_half_up_of_fraction_times_n_points_are_moved(fraction, n, expected):
    points = np.random.default_rng(1).uniform(0, 1000, (n, 2))
    moved, mask = inject_outliers(points, fraction, (5.0, 50.0), np.random.default_rng(2))
    assert outlier_count(fraction, n) == expected and mask.sum() == expected and mask.dtype == bool
    assert np.array_equal(moved[~mask], points[~mask])  # the others bit for bit
    assert np.all(np.linalg.norm(moved[mask] - points[mask], axis=1) > 0)


def test_a_move_of_min_equal_max_is_exactly_that_distance_and_the_input_is_not_changed():
    points = np.zeros((48, 2))
    moved, mask = inject_outliers(points, 0.5, (7.5, 7.5), np.random.default_rng(3))
    assert np.allclose(np.linalg.norm(moved[mask], axis=1), 7.5, atol=1e-12, rtol=0) and not points.any()


def test_distances_are_uniform_in_the_range_and_directions_uniform_on_the_circle():
    """Pooled over 4000 draws of 10 of 48 points: the distance's and the direction's laws (Kolmogorov–Smirnov),
    and E[Δu²] = E[Δv²] = E[d²]/2 = (a² + ab + b²)/6, E[Δu] = E[Δv] = E[Δu Δv] = 0 within 5 standard errors."""
    a, b = 5.0, 50.0
    rng = np.random.default_rng(4)
    points = rng.uniform(0, 1000, (48, 2))
    steps = []
    for _ in range(4000):
        moved, mask = inject_outliers(points, 10 / 48, (a, b), rng)
        steps.append(moved[mask] - points[mask])
    step = np.concatenate(steps)
    distance, direction = np.linalg.norm(step, axis=1), np.arctan2(step[:, 1], step[:, 0])
    assert distance.min() >= a - 1e-9 and distance.max() <= b + 1e-9
    assert stats.kstest(distance, stats.uniform(a, b - a).cdf).pvalue > 1e-3
    assert stats.kstest(direction, stats.uniform(-math.pi, 2 * math.pi).cdf).pvalue > 1e-3
    expected_square = (a * a + a * b + b * b) / 6  # 462.5 px²
    for values, mean in [
        (step[:, 0] ** 2, expected_square),
        (step[:, 1] ** 2, expected_square),
        (step[:, 0], 0.0),
        (step[:, 1], 0.0),
        (step[:, 0] * step[:, 1], 0.0),
    ]:
        assert abs(values.mean() - mean) < 5 * values.std() / math.sqrt(len(values))


def test_every_point_is_equally_likely_to_be_moved():
    rng = np.random.default_rng(5)
    points = np.zeros((12, 2))
    counts = sum(inject_outliers(points, 0.25, (5.0, 50.0), rng)[1].astype(int) for _ in range(6000))
    assert counts.sum() == 6000 * 3
    assert stats.chisquare(counts).pvalue > 1e-3  # each point 1500 times expected


def test_the_stream_is_named_by_the_seed_and_the_keys():
    points = np.random.default_rng(6).uniform(0, 1000, (56, 2))
    settings = OutlierSettings(0.2, (5.0, 50.0), seed=7)
    one, mask = settings.inject(points, "000001", "classic")
    again, same = OutlierSettings(0.2, (5, 50), seed=7).inject(points, "000001", "classic")
    assert np.array_equal(one, again) and np.array_equal(mask, same)
    for other in (settings.inject(points, "000002", "classic"), OutlierSettings(0.2, seed=8).inject(points, "000001")):
        assert not np.array_equal(one, other[0])


@pytest.mark.parametrize(
    "fraction, px_range, image_points, rng, message",
    [
        (1.0, (5, 50), None, None, r"expected fraction .* in \[0, 1\), found 1.0"),
        (-0.1, (5, 50), None, None, r"expected fraction .* found -0.1"),
        (math.nan, (5, 50), None, None, r"expected fraction .* found nan"),
        (True, (5, 50), None, None, r"expected fraction .* found True"),
        ("0.2", (5, 50), None, None, r"expected fraction .* found '0.2'"),
        (0.2, (50, 5), None, None, r"expected px_range \(min, max\) with 0 < min ≤ max pixels, found \(50.0, 5.0\)"),
        (0.2, (-1, 5), None, None, r"0 < min ≤ max pixels, found \(-1.0, 5.0\)"),
        (0.2, (0, 0), None, None, r"0 < min ≤ max pixels, found \(0.0, 0.0\)"),
        (0.2, (5, math.inf), None, None, r"expected px_range's max to be a finite number of pixels, found inf"),
        (0.2, (5,), None, None, r"expected px_range to be two numbers \(min, max\) in pixels, found \(5,\)"),
        (0.2, (5, 50), np.zeros((4, 3)), None, r"expected image_points of shape \(N, 2\) pixels, found shape \(4, 3\)"),
        (0.2, (5, 50), np.full((4, 2), np.nan), None, "expected image_points to be finite"),
        (0.2, (5, 50), None, 42, "expected rng to be a numpy.random.Generator, found int"),
    ],
)
def test_bad_settings_are_refused_naming_the_parameter(fraction, px_range, image_points, rng, message):
    points = np.zeros((4, 2)) if image_points is None else image_points
    with pytest.raises(ValueError, match=message):
        inject_outliers(points, fraction, px_range, np.random.default_rng(0) if rng is None else rng)


def test_inlier_scores_count_kept_true_inliers_and_rejected_outliers():
    moved = np.array([True, True, False, False, False])
    scores = inlier_scores(np.array([True, False, True, True, False]), moved)
    assert (scores.n_inliers, scores.true_inliers_kept, scores.true_inliers) == (3, 2, 3)
    assert (scores.outliers_rejected, scores.outliers) == (1, 2)
    assert scores.precision == pytest.approx(2 / 3, abs=1e-15) and scores.recall == pytest.approx(2 / 3, abs=1e-15)
    assert inlier_scores(np.zeros(5, bool), moved).precision is None  # nothing kept: no precision, not NaN


# --- the Monte Carlo --------------------------------------------------------------------------------------------

TRIALS = 100


@pytest.fixture(scope="module")
def grid48():
    """The horn1999 setting with an 8 × 6 grid of 48 points over its 168 mm square (the issue's 48-point case)."""
    scenario = load("montecarlo", "horn1999")
    xx, yy = np.meshgrid(np.linspace(-84, 84, 8), np.linspace(-84, 84, 6))
    return scenario.replace(object_points=np.column_stack([xx.ravel(), yy.ravel()]))


def _exact_image(scenario) -> np.ndarray:
    """The scenario's exact image by OpenCV (an independent projection)."""
    obj = np.column_stack([scenario.object_points, np.zeros(len(scenario.object_points))])
    rvec, _ = cv2.Rodrigues(scenario.pose.R)
    image, _ = cv2.projectPoints(obj, rvec, scenario.pose.t, scenario.camera.K, None)
    return image.reshape(-1, 2)


def _by_name(result):
    return {r.estimator: r for r in result.results}


def test_known_inlier_masks_give_their_hand_derived_precision_and_recall(grid48):
    exact = _exact_image(grid48)
    methods = [
        (oracle(exact, "oracle"), "all"),
        (oracle(exact, "oracle_drops_one", drop_first_inlier=True), "all"),
        (keeps_every_point, "all"),
    ]
    result = run_monte_carlo(grid48, TRIALS, seed=3, methods=methods, outliers=OutlierSettings(10 / 48, (5, 50), 3))
    by_name = _by_name(result)
    true_inliers, outliers = 38 * TRIALS, 10 * TRIALS
    perfect, drops, keeps = by_name["oracle"], by_name["oracle_drops_one"], by_name["keeps_every_point"]
    for r in (perfect, drops, keeps):
        assert r.failures == 0 and r.inlier_trials == TRIALS and r.outliers_injected == outliers
        assert (r.true_inliers_total, r.outliers_total) == (true_inliers, outliers)
    # the oracle finds the injected points trial by trial: the masks are the trials' own
    assert (perfect.mean_inlier_precision, perfect.mean_inlier_recall) == (1.0, 1.0)
    assert (perfect.true_inliers_kept, perfect.outliers_rejected) == (true_inliers, outliers)
    assert drops.mean_inlier_precision == 1.0 and drops.mean_inlier_recall == pytest.approx(37 / 38, abs=1e-12)
    assert drops.true_inliers_kept == 37 * TRIALS
    assert keeps.mean_inlier_precision == pytest.approx(38 / 48, abs=1e-12) and keeps.mean_inlier_recall == 1.0
    assert keeps.outliers_rejected == 0
    # the oracle fits on the 38 clean points: within 1.5× the 48-point bound (√(48/38) ≈ 1.12 expected)
    assert perfect.efficiency < 1.5


def test_no_injection_and_a_fraction_of_zero_score_the_same_noise(grid48):
    methods = [("perspective", "all"), ("church4", "outer4")]
    plain = _by_name(run_monte_carlo(grid48, 50, seed=4, methods=methods))
    zero = _by_name(run_monte_carlo(grid48, 50, 4, methods, outliers=OutlierSettings(0.0)))
    for name in plain:
        assert plain[name].mean_attitude_error_deg == zero[name].mean_attitude_error_deg
        assert plain[name].outliers_injected is None and zero[name].outliers_injected == 0
        assert zero[name].inlier_trials == 0 and zero[name].mean_inlier_precision is None


def test_a_non_robust_estimator_on_outliers_is_scored_honestly_never_hidden(grid48):
    result = run_monte_carlo(
        grid48, TRIALS, seed=5, methods=[("perspective", "all")], outliers=OutlierSettings(10 / 48, (5, 50), 5)
    )
    r = result.results[0]
    assert r.outliers_injected == 10 * TRIALS and r.inlier_trials == 0 and r.mean_inlier_recall is None
    assert r.failures > 0 and all(
        "exceeds the plausibility limit" in reason for reason in r.failure_reasons if reason != "other reasons"
    )
    if not r.all_failed:  # the trials it passed are far off, beside the bound
        assert r.mean_attitude_error_deg > 5 * r.crlb_mean_attitude_error_deg


def test_opencv_ransac_rejects_every_outlier_and_lands_near_the_bound(grid48):
    """Moves of at least 5 px against a 2 px threshold and σ = 0.2 px: a right pose keeps no outlier."""
    outliers = OutlierSettings(10 / 48, (5, 50), 6)
    r = run_monte_carlo(grid48, TRIALS, seed=6, methods=[(cv_ransac_ippe, "all")], outliers=outliers).results[0]
    assert r.failures == 0 and r.mean_inlier_precision == 1.0 and r.outliers_rejected == r.outliers_total
    assert r.mean_inlier_recall > 0.9 and r.efficiency < 1.5


@pytest.mark.parametrize("name", ["ransac", "cv_ransac"])
def test_the_registered_robust_estimators_report_their_inliers(grid48, name):
    assert name in ESTIMATORS  # built-ins: a missing one is a failure, never a skip
    outliers = OutlierSettings(10 / 48, (5, 50), 7)
    r = run_monte_carlo(grid48, TRIALS, seed=7, methods=[(name, "all")], outliers=outliers).results[0]
    assert r.inlier_trials == TRIALS - r.failures > 0
    assert r.true_inliers_total == 38 * r.inlier_trials and r.outliers_total == 10 * r.inlier_trials
    assert 0 <= r.outliers_rejected <= r.outliers_total and 0 <= r.true_inliers_kept <= r.true_inliers_total
    assert r.efficiency < 2.0


# --- the command line ---------------------------------------------------------------------------------------


def _cli(*args):
    return CliRunner().invoke(main, [*map(str, args)])


def test_montecarlo_json_records_the_settings_and_the_inlier_figures(tmp_path):
    out = tmp_path / "mc.json"
    result = _cli(
        "montecarlo", "--trials", 20, "--seed", 2, "--outliers", 0.25, "--outlier-px", 6, 9,
        "--estimator", "perspective", "--estimator", "_outlier_plugins:keeps_every_point",
        "--json", out, "--no-progress",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "outliers: 1 of 4 points (fraction 0.25) of every trial moved 6–9 px (seed 2)" in result.output
    document = json.loads(out.read_text())
    assert document["outliers"] == {"fraction": 0.25, "px_min": 6.0, "px_max": 9.0, "seed": 2}
    rows = {r["estimator"]: r for r in document["results"]}
    assert rows["perspective"]["outliers_injected"] == 20 and rows["perspective"]["inlier_trials"] == 0
    kept = rows["_outlier_plugins:keeps_every_point"]
    assert kept["mean_inlier_precision"] == 0.75 and kept["outliers_rejected"] == 0  # 3 of 4 kept points true


@pytest.mark.parametrize("command", ["montecarlo", "run"])
@pytest.mark.parametrize(
    "options, message",
    [
        (["--outliers", "1"], "expected a share to be a number in [0, 1), found 1.0"),
        (["--outliers", "-0.1"], "found -0.1"),
        (["--outliers", "nan"], "found nan"),
        (["--outliers", "many"], "'many' is not a valid float"),
        (["--outliers", "0.2", "--outlier-px", "50", "5"], "0 < min ≤ max pixels, found (50.0, 5.0)"),
        (["--outliers", "0.2", "--outlier-px", "0", "0"], "0 < min ≤ max pixels, found (0.0, 0.0)"),
        (["--outliers", "0.2", "--outlier-px", "-1", "5"], "found (-1.0, 5.0)"),
        (["--outliers", "0.2", "--outlier-px", "5", "inf"], "expected max to be a finite number of pixels, found inf"),
        (["--outlier-px", "5", "50"], "--outlier-px needs --outliers FRACTION"),
    ],
)
def test_bad_outlier_options_exit_2_with_a_clear_message_and_no_traceback(tmp_path, command, options, message):
    where = (
        ["montecarlo", "--trials", "2"] if command == "montecarlo" else ["run", tmp_path, "--out", tmp_path / "r.csv"]
    )
    result = _cli(*where, *options)
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output
    if "--outlier-px needs" not in message and "--outliers" in options and "float" not in message:
        assert ("'--outliers'" if len(options) == 2 else "'--outlier-px'") in result.output
    assert not (tmp_path / "r.csv").exists()


# --- run -----------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Two items of the shipped `small` preset (640 × 480, 9 × 8 board: 56 inner corners)."""
    out = tmp_path_factory.mktemp("small")
    assert generate(load("dataset", "small").replace_count(2), out) == {}
    return out


SETTINGS = OutlierSettings(0.2, (5.0, 50.0), seed=11)  # round(0.2 · 56) = 11 of each detection's corners


def test_run_is_the_same_at_one_and_two_workers_and_keeps_the_detectors_own_residuals(small):
    items = find_items(small)
    corners_1, corners_2, plain_corners = [], [], []
    one = run(items, ["classic"], ["perspective"], outliers=SETTINGS, corners=corners_1)
    two = run(items, ["classic"], ["perspective"], outliers=SETTINGS, corners=corners_2, workers=2)
    plain = run(items, ["classic"], ["perspective"], corners=plain_corners)
    assert one == two and corners_1 == corners_2
    flags = {(c["item"], c["detector"]): [] for c in corners_1}
    for c in corners_1:
        flags[(c["item"], c["detector"])].append(c["outlier"])
    assert len(flags) == 2 and all(sum(f) == 11 for f in flags.values())
    assert len({tuple(f) for f in flags.values()}) == 2  # each item × detector its own draw
    assert [
        {k: v for k, v in c.items() if k != "outlier"} for c in corners_1
    ] == plain_corners  # du, dv: the detector's
    rows = {(r["item"], r["detector"], r["subset"]): r for r in one}
    for (item, detector, subset), row in rows.items():
        if subset == "all":  # the perspective method on 11 moved corners: honestly failed or far off
            assert row["n_outliers"] == 11 and row["n_inliers"] is None and row["inlier_precision"] is None
            assert (not row["ok"] and "exceeds the plausibility limit" in row["reason"]) or row["rot_err_deg"] > 1.0
        if subset == "outer4":
            moved = [flags[(item, detector)][k] for k in (0, 7, 55, 48)]  # the 8 × 7 grid's four extreme corners
            assert row["n_outliers"] == sum(moved)
    assert all(r["n_outliers"] is None for r in plain)


def test_run_scores_the_kept_points_of_a_robust_estimator_against_the_injected_ones(small):
    item = find_items(small)[0]
    estimators = [
        "_outlier_plugins:cv_ransac_ippe",
        "_outlier_plugins:keeps_every_point",
        "_outlier_plugins:wrong_inlier_shape",
    ]
    rows = {
        r["estimator"]: r for r in score_item(item, ["classic"], estimators, outliers=SETTINGS) if r["subset"] == "all"
    }
    ransac, keeps, wrong = (rows[name] for name in estimators)
    assert ransac["ok"] and (ransac["n_inliers"], ransac["inlier_precision"], ransac["inlier_recall"]) == (45, 1.0, 1.0)
    assert ransac["rot_err_deg"] < 0.1  # on the 45 clean corners
    assert ransac["reproj_rms_px"] < 0.5 < keeps["reproj_rms_px"]  # on the kept corners: 45 clean ones, all 56
    assert keeps["ok"] and keeps["n_inliers"] == 56 and keeps["inlier_precision"] == pytest.approx(45 / 56, abs=1e-12)
    assert keeps["inlier_recall"] == 1.0 and keeps["rot_err_deg"] > ransac["rot_err_deg"]
    assert (
        not wrong["ok"] and "returned inliers of shape (55,) (bool), expected (56,) booleans or None" in wrong["reason"]
    )


def test_the_command_records_the_outlier_flags_and_settings_and_photographs_work_too(small, tmp_path):
    out = tmp_path / "r.csv"
    args = ["--detector", "classic", "--estimator", "perspective", "--estimator", "_outlier_plugins:cv_ransac_ippe"]
    result = _cli("run", small, "--out", out, *args, "--outliers", 0.2, "--seed", 11, "--no-progress")
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and outliers_path(out).name in result.output
    table = [line.split() for line in result.output.splitlines() if line.startswith("classic   all")]
    assert ["classic", "all", "_outlier_plugins:cv_ransac_ippe", "2", "22", "1.0000", "1.0000"] in table
    assert ["classic", "all", "perspective", "2", "22", "–", "–"] in table  # uses every point: no inlier figures
    rows, corners = read_results(out), read_corners(corners_path(out))
    assert corners["outlier"].dtype == bool and corners["outlier"].sum() == 22
    document = json.loads(outliers_path(out).read_text())
    assert (document["fraction"], document["px_min"], document["px_max"], document["seed"]) == (0.2, 5.0, 50.0, 11)
    assert document["run_id"] == rows[0]["run_id"] == corners["run_id"][0]
    ransac = [r for r in rows if r["estimator"].endswith("cv_ransac_ippe") and r["subset"] == "all"]
    assert [(r["n_outliers"], r["inlier_precision"], r["inlier_recall"]) for r in ransac] == [(11, 1.0, 1.0)] * 2
    builtin = ["--detector", "classic", "--estimator", "perspective"]
    again = _cli("run", small, "--out", tmp_path / "other.csv", *builtin, "--outliers", 0.2, "--no-progress")
    assert again.exit_code == 0 and (tmp_path / "other_outliers.json").is_file()
    (tmp_path / "other.csv").unlink()
    corners_path(tmp_path / "other.csv").unlink()
    refused = _cli("run", small, "--out", tmp_path / "other.csv", *builtin, "--outliers", 0.2, "--no-progress")
    assert refused.exit_code == 1 and "other_outliers.json exist(s); pass --force" in refused.output
    # a run without injection writes no outlier column, and its corner file reads (outlier: none)
    plain = tmp_path / "plain.csv"
    assert _cli("run", small, "--out", plain, *builtin, "--no-progress").exit_code == 0
    assert "outlier" not in corners_path(plain).read_text().splitlines()[0]
    assert "outlier" not in read_corners(corners_path(plain))
    assert not outliers_path(plain).exists()
    # photographs without truth: the inlier columns need only the injected mask
    photos = tmp_path / "photos"
    photos.mkdir()
    shutil.copy(small / "000000.png", photos / "photo.png")
    truth = json.loads((small / "000000.json").read_text())
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"K": truth["K"], "width": 640, "height": 480, "target": truth["target"]}))
    photo = find_items(photos, camera)[0]
    photo_rows = score_item(photo, ["classic"], ["_outlier_plugins:cv_ransac_ippe"], outliers=SETTINGS)
    row = next(r for r in photo_rows if r["subset"] == "all")
    assert row["ok"] and row["rot_err_deg"] is None
    assert (row["n_outliers"], row["inlier_precision"], row["inlier_recall"]) == (11, 1.0, 1.0)


def test_through_a_lens_the_moved_corners_are_undistorted_again_for_a_users_estimator(tmp_path, monkeypatch):
    """A stub detector returns the exact distorted corners (cv2.projectPoints); a built-in gets them moved in
    distorted pixels, a user's estimator the same rays as pinhole pixels (checked by projecting them back
    through the lens with OpenCV)."""
    import checkerpose.eval.scoring as scoring

    camera = Camera(800.0, 800.0, 319.5, 239.5, 640, 480, (-0.1, 0.01, 0.0, 0.0))
    target = Target(9, 8, 20.0, 20.0)
    pose = Pose(np.eye(3), np.array([0.0, 0.0, 400.0]) - target.corners().mean(axis=0))
    exact = cv2.projectPoints(target.corners(), pose.rvec, pose.t, camera.K, camera.dist)[0].reshape(-1, 2)
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.zeros((480, 640), np.uint8))
    item = Item("a", str(image), camera, target, pose, exact, source="a.json")
    monkeypatch.setattr(scoring, "get_detector", lambda name: None)
    given: dict[str, tuple] = {}

    def call(name, function, args):
        if name == "stub":
            return Detection(exact.copy(), "ok", "", np.ones(56, bool), "stub")
        given.setdefault(name, args)
        return function(*args)

    estimators = ["perspective", "_outlier_plugins:keeps_every_point"]
    scored = scoring.score_item(item, ["stub"], estimators, call, outliers=SETTINGS)
    moved = np.array([c["outlier"] for c in scored.corners])
    assert moved.sum() == 11 and all(c["du"] == 0 and c["dv"] == 0 for c in scored.corners)
    distorted = given["perspective"][1]
    step = np.linalg.norm(distorted - exact, axis=1)
    assert np.all(step[~moved] == 0) and np.all((step[moved] >= 5 - 1e-9) & (step[moved] <= 50 + 1e-9))
    pinhole, plugin_camera = given["_outlier_plugins:keeps_every_point"][1:]
    assert plugin_camera == camera.pinhole
    rays = np.column_stack([(pinhole - camera.K[:2, 2]) / [camera.fx, camera.fy], np.ones(56)])
    back = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera.K, camera.dist)[0].reshape(-1, 2)
    assert np.max(np.abs(back - distorted)) < 1e-6
    row = next(r for r in scored.rows if r["estimator"].endswith("keeps_every_point") and r["subset"] == "all")
    assert row["n_outliers"] == 11 and row["inlier_precision"] == pytest.approx(45 / 56, abs=1e-12)


# --- the counts: every point moved, none moved, the fraction a run takes --------------------------------------


def test_a_fraction_that_moves_every_point_is_refused_and_one_that_moves_none_says_so():
    from checkerpose.eval.outliers import RUN_MAX_FRACTION, check_leaves_inliers, check_run_fraction, count_caption

    # round-half-up by hand: 0.9·4 = 3.6 → 4 (every point); 0.6·4 = 2.4 → 2; 0.1·4 = 0.4 → 0
    with pytest.raises(ValueError, match=r"leave at least one of the 4 points unmoved, found 0.9, .* = 4 of 4"):
        check_leaves_inliers(0.9, 4)
    assert check_leaves_inliers(0.6, 4) == 2 and check_leaves_inliers(0.99, 100) == 99
    assert count_caption(0.25, 4) == "1 of 4 points (fraction 0.25)"
    assert count_caption(0.1, 4) == "0 of 4 points (fraction 0.1: round(0.1·4) = 0, no outliers)"
    # a run's detections vary: below 0.875 every N ≥ 4 keeps a point (0.875·4 = 3.5 → 4; 0.874·4 = 3.496 → 3)
    assert RUN_MAX_FRACTION == 0.875 and check_run_fraction(0.874) == 0.874
    for n in range(4, 200):
        assert check_leaves_inliers(0.874, n) < n
    with pytest.raises(ValueError, match=r"below 0\.875"):
        check_run_fraction(0.875)


@pytest.mark.parametrize(
    "options, message",
    [
        (["--outliers", "0.9"], "leave at least one of the 4 points unmoved"),  # horn1999: 4 points
        # grid48: 43 of 48 moved, but its sweep's first grid, 2 × 2, would have 4 of 4
        (["--preset", "grid48", "--outliers", "0.9", "--sweep", "points"], "leave at least one of the 4 points"),
    ],
)
def test_montecarlo_refuses_every_point_moved_before_the_first_trial(tmp_path, options, message):
    result = _cli("montecarlo", "--trials", 2, "--json", tmp_path / "mc.json", "--estimator", "perspective", *options)
    assert result.exit_code == 2 and message in result.output and "'--outliers'" in result.output, result.output
    assert "Traceback" not in result.output and not (tmp_path / "mc.json").exists()


def test_montecarlo_caption_gives_the_count_and_says_when_nothing_moved():
    result = _cli("montecarlo", "--trials", 2, "--outliers", 0.1, "--estimator", "perspective", "--no-progress")
    assert result.exit_code == 0, result.output
    assert "outliers: 0 of 4 points (fraction 0.1: round(0.1·4) = 0, no outliers)" in result.output


@pytest.mark.parametrize(
    "options, message",
    [
        (["--outliers", "0.875"], "Invalid value for '--outliers': expected a share below 0.875"),
        (["--seed", "5"], "--seed needs --outliers FRACTION (it seeds only the outlier injection)"),
        (["--outliers", "0.2", "--outlier-px", "0", "0"], "0 < min ≤ max pixels, found (0.0, 0.0)"),
    ],
)
def test_run_usage_errors_on_the_outlier_options_exit_2(tmp_path, options, message):
    result = _cli("run", tmp_path, "--out", tmp_path / "r.csv", *options)
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output


def test_a_run_without_outliers_leaves_no_stale_settings_file(small, tmp_path):
    out, builtin = tmp_path / "r.csv", ["--detector", "classic", "--estimator", "perspective", "--no-progress"]
    assert _cli("run", small, "--out", out, *builtin, "--outliers", 0.2).exit_code == 0 and outliers_path(out).exists()
    out.unlink()
    corners_path(out).unlink()
    refused = _cli("run", small, "--out", out, *builtin)  # only the old r_outliers.json is left
    assert refused.exit_code == 1, refused.output
    assert f"{outliers_path(out)} exist(s); pass --force to overwrite" in refused.output
    assert "(it replaces r.csv, r_corners.csv and r_outliers.json, nothing else)" in refused.output
    assert not out.exists()
    forced = _cli("run", small, "--out", out, *builtin, "--force")
    assert forced.exit_code == 0 and out.exists() and not outliers_path(out).exists(), forced.output


@pytest.fixture(scope="module")
def montecarlo_json(tmp_path_factory):
    """A real `montecarlo --outliers --json` file (2 trials of horn1999)."""
    out = tmp_path_factory.mktemp("mc") / "mc.json"
    result = _cli("montecarlo", "--trials", 2, "--outliers", 0.25, "--estimator", "perspective", "--json", out)
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())


@pytest.mark.parametrize(
    "outliers, message",
    [
        ({"fraction": 1.5}, r"outliers.fraction: expected a share of the points in \[0, 1\), found 1.5"),
        ({"fraction": -0.1}, r"outliers.fraction: expected a finite number ≥ 0, found -0.1"),
        ({"fraction": "x"}, r"outliers.fraction: expected a finite number ≥ 0, found 'x'"),
        ({"px_min": 0.0, "px_max": 0.0}, r"outliers: expected 0 < px_min ≤ px_max pixels, found px_min 0.0, px_max"),
        ({"px_min": 60.0}, r"outliers: expected 0 < px_min ≤ px_max pixels, found px_min 60.0, px_max 50.0"),
        ({"px_max": None}, r"outliers.px_max: expected a finite number ≥ 0, found None"),
        ({"seed": 1.5}, r"outliers.seed: expected an integer ≥ 0, found 1.5"),
        ("many", r"outliers: expected an object \(fraction, px_min, px_max, seed\) or null, found 'many'"),
    ],
)
def test_the_report_refuses_bad_outlier_settings_in_a_montecarlo_file(montecarlo_json, tmp_path, outliers, message):
    from checkerpose.eval.report import ReportError, load_montecarlo

    assert load_montecarlo_ok(montecarlo_json, tmp_path)["outliers"]["fraction"] == 0.25
    document = dict(montecarlo_json)
    document["outliers"] = outliers if isinstance(outliers, str) else {**montecarlo_json["outliers"], **outliers}
    (tmp_path / "bad.json").write_text(json.dumps(document))
    with pytest.raises(ReportError, match=message):
        load_montecarlo(tmp_path / "bad.json")


def load_montecarlo_ok(document: dict, tmp_path) -> dict:
    from checkerpose.eval.report import load_montecarlo

    (tmp_path / "good.json").write_text(json.dumps(document))
    return load_montecarlo(tmp_path / "good.json")


def test_with_outliers_the_papers_figure_is_left_empty_and_the_sweep_prints_the_inlier_figures(tmp_path):
    # horn1999's [paper] perspective = 0.18 (the preset file): kept when nothing moved, empty when points moved
    base = ["montecarlo", "--trials", 2, "--estimator", "perspective", "--no-progress"]
    none_moved = _cli(*base, "--outliers", 0.1, "--json", tmp_path / "none.json")
    moved = _cli(*base, "--outliers", 0.25, "--json", tmp_path / "moved.json")
    assert none_moved.exit_code == 0 and moved.exit_code == 0, moved.output
    assert json.loads((tmp_path / "none.json").read_text())["results"][0]["paper_mean_attitude_error_deg"] == 0.18
    assert json.loads((tmp_path / "moved.json").read_text())["results"][0]["paper_mean_attitude_error_deg"] is None
    perspective_line = next(line for line in moved.output.splitlines() if line.startswith("perspective    "))
    assert "0.18" not in perspective_line and "paper° left empty: the paper's figures had no outliers" in moved.output
    # the sweep: per value the points moved and the mean precision / recall of a method that keeps points
    sweep = _cli(
        "montecarlo", "--preset", "grid48", "--trials", 2, "--sweep", "tilt", "--outliers", 0.25, "--outlier-px", 6, 9,
        "--estimator", "_outlier_plugins:keeps_every_point", "--estimator", "perspective", "--no-progress",
    )  # fmt: skip
    assert sweep.exit_code == 0, sweep.output
    lines = sweep.output.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("outliers: fraction 0.25"))
    rows = [line.split() for line in lines[start + 2 : start + 2 + len(SWEEPS["tilt"])]]
    # keeps every point: 36 of 48 kept are true → precision 0.75, recall 1 (by hand); perspective keeps none
    assert all(row[1:4] == ["12", "of", "48"] and row[4:7] == ["0.7500", "/", "1.0000"] for row in rows), rows
    assert all(row[7] == "–" for row in rows)
