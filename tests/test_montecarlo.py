"""The paper's Monte Carlo: the horn1999 preset against the Cramér–Rao bound."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from checkerpose.eval.config import load, parse_scenario
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.montecarlo import run_monte_carlo, run_sweep


@pytest.fixture(scope="module")
def horn():
    return load("montecarlo", "horn1999")


def test_preset_is_the_papers_setting(horn):
    assert horn.camera.fx == pytest.approx(18.0 / 8.4e-3)
    assert np.ptp(horn.object_points, axis=0).tolist() == [168.0, 168.0]
    normal = horn.pose.R[:, 2]
    assert np.degrees(np.arccos(normal @ [0, 0, 1])) == pytest.approx(60.0)
    assert np.linalg.norm(horn.pose.t) == pytest.approx(1600.0)
    assert horn.sigma_px == 0.2


def _pinhole(object_points, rotation, t, camera):
    """The test's own projection: u = fx·X/Z + cx, v = fy·Y/Z + cy of the camera-frame points, px (N, 2)."""
    points = rotation.apply(object_points) + t
    return np.column_stack(
        [camera.fx * points[:, 0] / points[:, 2] + camera.cx, camera.fy * points[:, 1] / points[:, 2] + camera.cy]
    )


def _finite_difference_jacobian(object_points, pose, camera, step_rad=1e-6, step_mm=1e-4):
    """(2N, 6) Jacobian of the projections w.r.t. (ω rad about the camera axes, t mm), central differences.

    R(ω) = exp([ω]×)·R; scipy's Rotation, not checkerpose's rotations or projection. The rotation block of the
    inverse Fisher information does not depend on how t is parametrised (any t' = t + Aω leaves it unchanged).
    """
    base = Rotation.from_matrix(pose.R)
    columns = []
    for k in range(6):
        delta = np.zeros(6)
        delta[k] = step_rad if k < 3 else step_mm
        plus = _pinhole(object_points, Rotation.from_rotvec(delta[:3]) * base, pose.t + delta[3:], camera)
        minus = _pinhole(object_points, Rotation.from_rotvec(-delta[:3]) * base, pose.t - delta[3:], camera)
        columns.append(((plus - minus) / (2 * delta[k])).ravel())
    return np.column_stack(columns)


def test_crlb_of_the_preset_is_derived_independently(horn):
    """The bound on horn1999 (four corners, σ = 0.2 px) against the test's own derivation: an 8×6 Jacobian by
    central differences of a plain pinhole projection, Fisher = JᵀJ/σ², the rotation block C_ωω of its inverse,
    and E‖ω‖ for ω ~ N(0, C_ωω) from 2 000 000 samples of the test's own generator (seed 7).

    Tolerances: the differences' truncation and rounding error is ~1e-9 relative; the two sample means have
    relative standard errors 0.42/√400 000 ≈ 6.6e-4 (the bound's) and 0.42/√2 000 000 ≈ 3e-4 (the test's),
    so 3e-3 is over 4 standard errors of their difference."""
    object_points = np.column_stack([horn.object_points, np.zeros(len(horn.object_points))])
    assert object_points.shape == (4, 3)
    jacobian = _finite_difference_jacobian(object_points, horn.pose, horn.camera)
    assert jacobian.shape == (8, 6)
    fisher = jacobian.T @ jacobian / horn.sigma_px**2
    rotation_covariance = np.linalg.inv(fisher)[:3, :3]  # rad²
    samples = np.random.default_rng(7).multivariate_normal(np.zeros(3), rotation_covariance, size=2_000_000)
    expected_mean_deg = float(np.degrees(np.mean(np.linalg.norm(samples, axis=1))))

    bound = cramer_rao_bound(horn.object_points, horn.pose, horn.camera, horn.sigma_px)
    np.testing.assert_allclose(bound.rotation_std_deg, np.degrees(np.sqrt(np.diag(rotation_covariance))), rtol=1e-6)
    assert bound.mean_attitude_error_deg == pytest.approx(expected_mean_deg, rel=3e-3)
    # the bound scales linearly with σ
    double = cramer_rao_bound(horn.object_points, horn.pose, horn.camera, 2 * horn.sigma_px)
    assert double.mean_attitude_error_deg == pytest.approx(2 * bound.mean_attitude_error_deg, rel=1e-12)


def test_crlb_mean_matches_an_independent_maxwell_oracle():
    """For an isotropic covariance s²I the mean of ‖ω‖ is the Maxwell mean 2s·sqrt(2/π)."""
    from checkerpose.eval.crlb import expected_norm

    s = 0.01
    assert expected_norm(np.eye(3) * s * s, seed=0) == pytest.approx(2 * s * np.sqrt(2 / np.pi), rel=3e-3)


def test_horn1999_headline_at_10000_trials(horn):
    result = run_monte_carlo(horn, trials=10_000, seed=1, methods=[("projective", "all"), ("perspective", "all")])
    projective, perspective = result.results
    assert projective.failures == 0 and perspective.failures == 0
    assert perspective.efficiency <= 1.05
    assert projective.mean_attitude_error_deg >= 5 * perspective.mean_attitude_error_deg
    assert perspective.paper_mean_attitude_error_deg == 0.18


def test_monte_carlo_speaks_the_one_subset_vocabulary(horn):
    """``outer4`` as in run, report and the gate; the old Monte Carlo name ``four`` is refused, naming the names."""
    result = run_monte_carlo(horn, trials=20, seed=1, methods=[("church4", "outer4")])
    assert result.to_dict()["results"][0]["subset"] == "outer4" and result.results[0].n_points == 4
    with pytest.raises(ValueError, match=r"expected a subset in \('all', 'visible', 'outer4', 'three'\), found 'four'"):
        run_monte_carlo(horn, trials=20, seed=1, methods=[("church4", "four")])


def test_church_on_three_points_is_near_its_own_bound(horn):
    result = run_monte_carlo(horn, trials=2000, seed=2, methods=[("church", "three"), ("church4", "outer4")])
    church, church4 = result.results
    assert church.n_points == 3 and church4.n_points == 4
    assert church.efficiency <= 1.1  # against the 3-point bound
    assert church.crlb_mean_attitude_error_deg > result.crlb[4].mean_attitude_error_deg


def test_same_seed_same_figures_and_different_seed_different(horn):
    a = run_monte_carlo(horn, trials=300, seed=5, methods=[("perspective", "all"), ("cv_ippe", "all")])
    b = run_monte_carlo(horn, trials=300, seed=5, methods=[("perspective", "all"), ("cv_ippe", "all")])
    c = run_monte_carlo(horn, trials=300, seed=6, methods=[("perspective", "all"), ("cv_ippe", "all")])
    assert a.to_dict() == b.to_dict()
    assert a.results[0].mean_attitude_error_deg != c.results[0].mean_attitude_error_deg


def test_sweep_sigma_tracks_the_bound(horn):
    sweep = run_sweep(horn, "sigma", values=[0.1, 0.4], trials=1000, seed=3, methods=[("perspective", "all")])
    assert sweep["schema"] == "checkerpose.montecarlo.sweep/1"
    means = [p["results"][0]["mean_attitude_error_deg"] for p in sweep["curve"]]
    bounds = [p["crlb"]["4"]["mean_attitude_error_deg"] for p in sweep["curve"]]
    assert bounds[1] == pytest.approx(4 * bounds[0], rel=1e-9)
    for mean, bound in zip(means, bounds):
        assert mean == pytest.approx(bound, rel=0.08)


def test_sweep_points_uses_grids(horn):
    sweep = run_sweep(
        horn, "points", values=[3], trials=200, seed=3, methods=[("perspective", "all"), ("church", "three")]
    )
    assert sweep["curve"][0]["n_points"] == 9
    assert {r["n_points"] for r in sweep["curve"][0]["results"]} == {9, 3}


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda c: c["pose"].update(tilt=3), r"unknown key\(s\) \['tilt'\] in \[pose\]"),
        (lambda c: c.update(extra=1), r"unknown key\(s\) \['extra'\] in the top level"),
        (lambda c: c["pose"].update(tilt_deg=120.0), r"\[pose\].tilt_deg in \[0, 89\], found 120.0"),
        (lambda c: c["noise"].update(sigma_px=-1.0), r"\[noise\].sigma_px"),
        (lambda c: c.pop("camera"), r"missing section \[camera\]"),
    ],
)
def test_config_errors_name_the_key(mutate, message):
    import importlib.resources
    import tomllib

    config = tomllib.loads(importlib.resources.files("checkerpose.eval").joinpath("presets/horn1999.toml").read_text())
    mutate(config)
    with pytest.raises(ValueError, match=message):
        parse_scenario(config)


# --- broken estimator plugins: failed trials with reasons, never a traceback or a NaN mean ---------------


@pytest.mark.parametrize(
    "plugin, reason",
    [
        ("estimator_raises", "the estimator raised ZeroDivisionError: boom from the estimator plugin"),
        ("estimator_returns_none", "the estimator returned NoneType, expected a checkerpose.estimate.Estimate"),
        ("estimator_wrong_type", "the estimator returned dict, expected a checkerpose.estimate.Estimate"),
        ("estimator_ok_without_pose", "the estimator returned ok=True without a pose (expected poses=(Pose(R, t), …))"),
        ("estimator_nan_pose", "the estimator returned ok=True with a non-finite pose (NaN or inf)"),
    ],
)
def test_a_plugin_that_fails_every_trial_is_a_row_of_failures_without_figures(horn, plugin, reason):
    import json

    from checkerpose.eval.tables import format_monte_carlo

    result = run_monte_carlo(
        horn, trials=20, seed=7, methods=[(f"plugins_for_tests:{plugin}", "all"), ("perspective", "all")]
    )
    broken, good = result.results
    assert broken.failures == 20 and broken.all_failed
    assert broken.failure_reasons == {reason: 20} and broken.first_failure_reason == reason
    for figure in (
        "mean_attitude_error_deg",
        "median_attitude_error_deg",
        "p95_attitude_error_deg",
        "mean_translation_error_mm",
        "mean_translation_error_percent",
        "efficiency",
    ):
        assert getattr(broken, figure) is None
    assert good.failures == 0 and good.mean_attitude_error_deg > 0  # one broken method spoils nothing else
    json.dumps(result.to_dict(), allow_nan=False)  # null, never NaN
    table = format_monte_carlo(result)
    assert f"plugins_for_tests:{plugin}" in table and reason in table
    assert f"plugins_for_tests:{plugin} 4 20 all 20 trials failed: no figures" in " ".join(table.split())
    assert "nan" not in table.lower().split()  # no NaN figure anywhere


def test_a_pose_behind_the_camera_fails_its_trial_and_no_later_pose_is_scored_in_its_place(horn):
    """The rule of run (eval.metrics.scored_pose): an estimator that ranks its poses is refused when its first is
    behind the camera; of several exact fits on three points those behind are dropped, the nearest scored."""
    result = run_monte_carlo(
        horn,
        trials=20,
        seed=7,
        methods=[
            ("plugins_for_tests:estimator_first_pose_behind_the_camera", "all"),
            ("plugins_for_tests:p3p_first_pose_behind_the_camera", "three"),
            ("church", "three"),
        ],
    )
    ranked, several, church = result.results
    reason = (
        "plugins_for_tests:estimator_first_pose_behind_the_camera's pose puts 4 of 4 target points behind the "
        "camera (z ≤ 0): not a solution, not scored"
    )
    assert ranked.failures == 20 and ranked.failure_reasons == {reason: 20} and ranked.mean_attitude_error_deg is None
    # the mirrored pose has the attitude of church's first: scored, it would add ~2‖t‖ = 3200 mm of translation error
    assert several.failures == 0 and church.failures == 0
    assert several.mean_attitude_error_deg == church.mean_attitude_error_deg
    assert several.mean_translation_error_mm == church.mean_translation_error_mm < 100.0


def test_on_three_points_an_estimator_with_a_batched_form_runs_single_under_the_rule_for_exact_fits(horn):
    """The batched forms need four points; on three, perspective runs trial by trial and, like every estimator
    with several exact fits, scores the P3P solution nearest the truth: OpenCV's AP3P figures on the same trials
    (both exact fits of the same points: they agree to the solvers' precision, ~1e-13 relative here)."""
    three = horn.replace(object_points=horn.object_points[:3])
    result = run_monte_carlo(three, trials=50, seed=3, methods=[("perspective", "all"), ("cv_ap3p", "all")])
    perspective, ap3p = result.results
    assert perspective.failures == 0 and ap3p.failures == 0 and perspective.n_points == 3
    assert perspective.mean_attitude_error_deg == pytest.approx(ap3p.mean_attitude_error_deg, rel=1e-9)
    assert perspective.mean_translation_error_mm == pytest.approx(ap3p.mean_translation_error_mm, rel=1e-9)


def test_a_plugin_that_fails_some_trials_counts_exactly_those(horn):
    from checkerpose.eval.sampling import noisy_images
    from checkerpose.eval.tables import format_monte_carlo

    trials = 200
    result = run_monte_carlo(
        horn,
        trials=trials,
        seed=8,
        methods=[("plugins_for_tests:estimator_nan_pose_when_u0_fraction_below_half", "all")],
    )
    (row,) = result.results
    _, images = noisy_images(horn, trials, 8)  # the trials' images; the plugin breaks where u0 % 1 < 0.5
    expected = int(np.sum(images[:, 0, 0] % 1.0 < 0.5))
    assert 0 < expected < trials
    assert row.failures == expected and sum(row.failure_reasons.values()) == expected
    # the figures are those of the perspective estimates on the other trials: finite and near the bound
    assert np.isfinite(row.mean_attitude_error_deg) and row.efficiency < 1.3
    assert f"{expected} of {trials} trials failed" in format_monte_carlo(result)


SPELLED = "checkerpose.estimate.perspective:perspective"


def test_a_builtin_named_by_its_module_function_keeps_that_name_and_its_paper_figure(horn):
    result = run_monte_carlo(horn, trials=5, seed=1, methods=[(SPELLED, "all"), ("perspective", "outer4")])
    assert [(r.estimator, r.subset) for r in result.results] == [(SPELLED, "all"), ("perspective", "outer4")]
    assert result.results[0].paper_mean_attitude_error_deg == horn.paper["perspective"] == 0.18


@pytest.mark.parametrize(
    "methods, message",
    [
        (
            ["perspective", SPELLED],
            f"estimators 'perspective' and '{SPELLED}' are the same function on subset 'all': expected each "
            "estimator once",
        ),
        (
            ["church4@outer4", "church4"],
            "estimator 'church4' is named twice on subset 'outer4': expected each estimator once",
        ),
    ],
)
def test_one_function_named_twice_on_a_subset_is_refused_before_the_first_trial(tmp_path, methods, message):
    from click.testing import CliRunner

    from checkerpose.eval.cli import main
    from checkerpose.eval.montecarlo import parse_method

    with pytest.raises(ValueError) as error:
        run_monte_carlo(load("montecarlo", "horn1999"), trials=1, methods=[parse_method(m) for m in methods])
    assert str(error.value) == message
    options = [word for m in methods for word in ("--estimator", m)]
    result = CliRunner().invoke(main, ["montecarlo", "--trials", "1", *options, "--json", str(tmp_path / "mc.json")])
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output
    assert not (tmp_path / "mc.json").exists()


def test_cli_montecarlo_with_a_raising_plugin_prints_the_failures_not_a_traceback(tmp_path):
    import json

    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    out = tmp_path / "mc.json"
    result = CliRunner().invoke(
        main,
        [
            "montecarlo",
            "--trials",
            "10",
            "--estimator",
            "perspective",
            "--estimator",
            "plugins_for_tests:estimator_raises",
            "--json",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert result.exception is None and "Traceback" not in result.output
    assert "all 10 trials failed" in result.output and "ZeroDivisionError: boom" in result.output
    row = json.loads(out.read_text())["results"][1]
    assert row["failures"] == 10 and row["mean_attitude_error_deg"] is None
    assert row["failure_reasons"] == {"the estimator raised ZeroDivisionError: boom from the estimator plugin": 10}


def test_sweep_with_a_failing_plugin_shows_no_figure_for_it(horn):
    from checkerpose.eval.tables import format_sweep

    sweep = run_sweep(
        horn,
        "sigma",
        values=[0.2],
        trials=10,
        seed=3,
        methods=[("perspective", "all"), ("plugins_for_tests:estimator_returns_none", "all")],
    )
    text = format_sweep(sweep)
    assert "nan" not in text.lower().split() and "–" in text.split() and "failed 10 of 10 trials" in text


# --- σ is bounded everywhere, and the bound never divides by zero or overflows within it -----------------------
@pytest.mark.parametrize("sigma", ["1e-300", "1e300", "1e-20", "0", "-0.2", "1000.5", "nan", "inf"])
def test_the_sigma_option_is_bounded_like_the_config(sigma):
    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    result = CliRunner().invoke(main, ["montecarlo", "--sigma", sigma, "--trials", "10"])
    assert result.exit_code == 2 and "Invalid value for '--sigma'" in result.output, result.output
    assert "Traceback" not in result.output


@pytest.mark.parametrize("sigma", [1e-300, 1e300, 0.0, float("nan"), 1e-10, 1000.001])
def test_the_bound_refuses_a_sigma_outside_its_range(horn, sigma):
    with pytest.raises(ValueError, match=r"expected sigma_px in \[1e-09, 1000\] px"):
        cramer_rao_bound(horn.object_points, horn.pose, horn.camera, sigma)


@pytest.mark.parametrize("sigma", [1e-9, 1e3])
def test_the_bound_at_the_ends_of_the_range_is_the_analytic_one(horn, sigma):
    from checkerpose.projection import pose_jacobian

    bound = cramer_rao_bound(horn.object_points, horn.pose, horn.camera, sigma, samples=20_000)
    J = pose_jacobian(horn.object_points, horn.pose, horn.camera)
    covariance = sigma**2 * np.linalg.inv(J.T @ J)  # C = σ²(JᵀJ)⁻¹, in the test's own arithmetic
    np.testing.assert_allclose(bound.covariance, covariance, rtol=1e-9)
    np.testing.assert_allclose(bound.rotation_std_deg, np.degrees(np.sqrt(np.diag(covariance)[:3])), rtol=1e-9)
    # E‖ω‖ of a 3-D Gaussian lies between √(2/π)·√(max eigenvalue) (one axis) and √(trace) (Jensen)
    eigen = np.linalg.eigvalsh(covariance[:3, :3])
    mean = np.radians(bound.mean_attitude_error_deg)
    assert np.sqrt(2 / np.pi) * np.sqrt(eigen.max()) < mean < np.sqrt(eigen.sum())
    assert np.isfinite(bound.efficiency(2 * bound.mean_attitude_error_deg))


@pytest.mark.parametrize("sigma", [1e-9, 1e3])
def test_monte_carlo_at_the_ends_of_the_sigma_range_gives_finite_figures(horn, sigma):
    result = run_monte_carlo(
        horn.replace(sigma_px=sigma), trials=20, seed=3, methods=[("perspective", "all"), ("church", "three")]
    )
    for method in result.results:  # a finite figure, or none with every trial a failure with its reason
        assert np.isfinite(method.crlb_mean_attitude_error_deg) and method.crlb_mean_attitude_error_deg > 0
        if method.failures < method.trials:
            assert np.isfinite(method.efficiency) and method.efficiency > 0
        else:
            assert method.efficiency is None and sum(method.failure_reasons.values()) == method.trials
    if sigma == 1e-9:  # noise a billionth of a pixel: perspective within 1e-6° of the truth
        assert result.results[0].mean_attitude_error_deg < 1e-6


# --- a config of the wrong kind names the key or the file -----------------------------------------------------
def _config(**changes):
    import importlib.resources
    import tomllib

    config = tomllib.loads(importlib.resources.files("checkerpose.eval").joinpath("presets/horn1999.toml").read_text())
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        config[section][key] = value
    return config


@pytest.mark.parametrize(
    "change, message",
    [
        ({"camera__width": 1280.5}, "expected [camera].width to be an integer, found 1280.5 (a float)"),
        ({"camera__height": "1024"}, "expected [camera].height to be an integer, found '1024' (a string)"),
        ({"camera__width": True}, "expected [camera].width to be an integer"),
        # the camera section is the dataset's, the stricter: a side past 16384 px, a principal point of one number
        ({"camera__width": 16_385}, "expected [camera].width in [1, 16384] px, found 16385"),
        ({"camera__principal_point": 640.0}, "expected [camera].principal_point to be [cx, cy], two finite numbers"),
        ({"camera__focal_mm": 0.0}, "expected [camera].focal_mm in [0.001, 10000] mm, found 0.0"),
        (
            {"target__points": "square"},
            "expected [target].points to be a list of at least 4 [x, y] pairs of finite numbers (mm), found 'square'",
        ),
        ({"target__points": [[0, 0], [1, 0], [1, "a"], [0, 1]]}, "expected [target].points to be a list"),
        ({"target__points": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]}, "[x, y] pairs"),
        ({"target__points": [[0, 0], [1, 0], [1, 1]]}, "at least 4"),
    ],
)
def test_a_monte_carlo_config_of_the_wrong_kind_names_the_key(change, message):
    with pytest.raises(ValueError) as error:
        parse_scenario(_config(**change))
    assert message in str(error.value)


@pytest.mark.parametrize(
    "content, message",
    [
        ('name = "caméra"\n'.encode("latin-1"), "expected a UTF-8 TOML config, found undecodable bytes"),
        (b"name = \n", "cannot parse"),
    ],
)
def test_a_monte_carlo_config_that_is_not_toml_names_the_file(tmp_path, content, message):
    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    (tmp_path / "bad.toml").write_bytes(content)
    result = CliRunner().invoke(main, ["montecarlo", "--config", str(tmp_path / "bad.toml"), "--trials", "10"])
    assert result.exit_code == 1 and str(tmp_path / "bad.toml") in result.output and message in result.output
    assert "Traceback" not in result.output


# --- the terminal text (eval/tables.py), against hand-written lines ------------------------------------------


def test_the_monte_carlo_table_has_one_row_per_method_then_the_bounds_then_the_failures(horn):
    from checkerpose.eval.crlb import CramerRaoBound
    from checkerpose.eval.montecarlo import MethodResult, MonteCarloResult
    from checkerpose.eval.tables import format_monte_carlo

    def method(estimator, subset, n_points, failures, figures, paper, reasons):
        mean, median, p95, trans, efficiency = figures
        return MethodResult(
            estimator, subset, n_points, 10, failures, mean, median, p95, trans, None, 0.125, 1.5, efficiency,
            paper, next(iter(reasons), ""), reasons,
        )  # fmt: skip

    bound = CramerRaoBound(np.eye(6), np.array([0.25, 0.5, 0.125]), np.array([1.0, 2.0, 3.5]), 0.125, 1.5, 0.2)
    result = MonteCarloResult(
        horn,
        10,
        1,
        {4: bound},
        [
            method("perspective", "all", 4, 0, (0.1, 0.09, 0.2, 1.25, 0.8), 0.18, {}),
            method("mine", "all", 4, 10, (None,) * 5, None, {"it raised": 10}),
            method("church4", "outer4", 4, 3, (0.5, 0.5, 0.75, 2.0, None), None, {"no fit": 2, "degenerate": 1}),
        ],
    )
    # widths: estimator 15, points 6, fail 5, the δθ figures 8 (4 decimals), trans 9 (3), CRLB 8, effic. 7, paper 7
    header = "estimator       points  fail    mean°  median°     p95°  trans mm  CRLB mm    CRLB°  effic.  paper°"
    assert format_monte_carlo(result).split("\n") == [
        header,
        "-" * len(header),
        "perspective          4     0   0.1000   0.0900   0.2000     1.250    1.500   0.1250   0.800    0.18",
        "mine                 4    10 all 10 trials failed: no figures (reasons below)",
        "church4              4     3   0.5000   0.5000   0.7500     2.000    1.500   0.1250       –        ",
        "CRLB, 4 points, σ = 0.2 px: mean δθ 0.1250°, σ(ω) = [0.25  0.5   0.125]°, σ(t) = [1.  2.  3.5] mm",
        "mine (all): 10 of 10 trials failed:",
        "        10 × it raised",
        "church4 (outer4): 3 of 10 trials failed:",
        "         2 × no fit",
        "         1 × degenerate",
    ]


def test_the_sweep_text_has_a_title_a_header_a_line_per_value_then_the_failures():
    from checkerpose.eval.tables import format_sweep

    def result(estimator, mean, failures):
        return {
            "estimator": estimator,
            "n_points": 4,
            "trials": 5,
            "failures": failures,
            "mean_attitude_error_deg": mean,
            "first_failure_reason": "no fit" if failures else "",
        }

    document = {
        "parameter": "sigma",
        "trials": 5,
        "curve": [
            {
                "value": value,
                "n_points": 4,
                "crlb": {"4": {"mean_attitude_error_deg": crlb}},
                "results": [result("perspective", mean, 0), result("mine", None, 5)],
            }
            for value, crlb, mean in ((0.5, 0.25, 0.375), (2.0, 1.0, 1.5))
        ],
    }
    assert format_sweep(document).split("\n") == [
        "mean attitude error (deg) against sigma, 5 trials each",
        "    sigma    CRLB°    perspective/4           mine/4",
        "      0.5   0.2500           0.3750                –",
        "        2   1.0000           1.5000                –",
        "0.5: mine failed 5 of 5 trials, e.g. no fit",
        "2: mine failed 5 of 5 trials, e.g. no fit",
    ]


def test_the_failed_items_line_names_the_most_common_reasons_then_counts_the_rest():
    from checkerpose.eval.tables import format_failed_items

    failures = {0: "behind", 1: "tiny", 2: "behind", 3: "blur", 4: "odd", 5: "tiny", 6: "behind"}
    assert format_failed_items(failures) == "3× behind; 2× tiny; 1× blur; 1 more with other reasons"
    assert format_failed_items(failures, shown=1) == "3× behind; 4 more with other reasons"
    assert format_failed_items({7: "behind"}) == "1× behind"
    assert format_failed_items({}) == ""


def test_reasons_that_differ_only_in_a_measured_figure_are_counted_as_one():
    from checkerpose.eval.montecarlo import _reason_counts

    reasons = [f"reprojection RMS {rms} px exceeds the plausibility limit 10 px" for rms in (13.47, 15.19, 13.47)]
    reasons += ["points behind the camera", "no fit: 1.5e-07 residual"]
    assert _reason_counts(reasons) == {
        "reprojection RMS … px exceeds the plausibility limit 10 px": 3,
        "points behind the camera": 1,
        "no fit: … residual": 1,
    }
