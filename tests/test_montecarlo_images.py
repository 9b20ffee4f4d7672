"""The Monte Carlo on pixels (checkerpose.eval.montecarlo_images, ``checkerpose montecarlo --images``): the
maximum-likelihood fit reaches the photometric bound, the figures are the same at any worker count, the
efficiency decomposition multiplies out, a detector's failed trial is a counted failure, and the command's
refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from checkerpose.detect import Detection, classic
from checkerpose.eval.cli import main
from checkerpose.eval.config import load
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.montecarlo_images import ML_ESTIMATOR, detector_image, run_image_monte_carlo
from checkerpose.projection import project
from checkerpose.render import RenderSettings
from checkerpose.render.image_jacobian import ImageModel

#: The maximum-likelihood test's trials: the relative standard error of a mean of ‖δω‖ is CV/√n, CV the coefficient
#: of variation of ‖δω‖ for ω ~ N(0, the bound's rotation block): 0.42 were it isotropic, 0.472 for this
#: bound's (sampled, 10⁶ draws), so at 144 trials the 10 % tolerance is 2.5 standard errors.
ML_TRIALS = 144


@pytest.fixture(scope="module")
def horn():
    """The horn1999 preset and the exact box-filtered image of its board at its pose (no render error)."""
    scenario = load("montecarlo", "horn1999")
    camera = scenario.camera
    model = ImageModel.from_settings(camera, scenario.board, scenario.pose, RenderSettings())
    return scenario, model.image((0, 0, camera.width, camera.height))


def _trial_images(scenario, radiance, seed, trials):
    """The trials' sensor images as the module documents them: noise from SeedSequence(seed, spawn_key=(1, i))."""
    sensor = scenario.images.sensor()
    return [
        sensor.develop(
            np.asarray(radiance, np.float32), np.random.SeedSequence(seed, spawn_key=(1, i)), scenario.camera
        )
        for i in range(trials)
    ]


def test_the_maximum_likelihood_fit_reaches_the_photometric_bound(horn):
    """The issue's done-when: the idealised estimator (the fit of the expected raw image to the noisy pixels)
    has a mean δθ within 10 % of the photometric bound on the horn1999 scene."""
    scenario, radiance = horn
    result = run_image_monte_carlo(scenario, ML_TRIALS, seed=11, methods=(), detectors=(), radiance=radiance)
    (row,) = result.results
    print(f"maximum-likelihood efficiency {row.pipeline_efficiency:.4f} {row.pipeline_efficiency_interval}")
    assert row.estimator == ML_ESTIMATOR and row.failures == 0
    assert row.starts == {"truth": ML_TRIALS}  # no detector: every fit starts at the truth
    assert row.photometric_bound_deg == result.bound.mean_attitude_error_deg
    assert 0.9 < row.pipeline_efficiency < 1.1, row
    low, high = row.pipeline_efficiency_interval
    assert low < row.pipeline_efficiency < high


@pytest.fixture(scope="module")
def small(horn):
    """Three trials of one detector and two estimators (without the maximum-likelihood fit: a function of the
    same raw images), at one and at two workers."""
    scenario, radiance = horn
    methods = (("perspective", "all"), ("church", "three"))
    settings = dict(methods=methods, detectors=("classic",), radiance=radiance, ml=False)
    return [run_image_monte_carlo(scenario, 3, seed=5, workers=workers, **settings) for workers in (1, 2)]


def test_the_figures_are_the_same_at_any_worker_count(small):
    one, two = small
    assert json.dumps(one.to_dict()) == json.dumps(two.to_dict())


def test_the_efficiencies_multiply_out_and_match_an_independent_crlb(horn, small):
    """pipeline = detector × estimator efficiency; the detector's σ is the spread of each corner's error about
    its mean over the trials' images (developed here from the documented seeds, detected here), and the CRLB at
    σ is cramer_rao_bound's of the board's corners (its own sampling: ~0.2 %)."""
    scenario, radiance = horn
    result = small[0]
    truth = project(scenario.board.corners(), scenario.pose, scenario.camera)
    errors = np.array(
        [
            classic(detector_image(images), scenario.board).corners - truth
            for images in _trial_images(scenario, radiance, 5, 3)
        ]
    )  # (trials, corners, 2)
    sigma = np.sqrt(np.sum((errors - errors.mean(axis=0)) ** 2) / (errors[0].size * (len(errors) - 1)))
    (detector,) = result.detectors
    assert detector.corner_sigma_px == pytest.approx(sigma, rel=1e-12)
    assert detector.corner_rms_sigma_px == pytest.approx(np.sqrt(np.mean(np.sum(errors**2, axis=2)) / 2), rel=1e-12)
    assert detector.corner_bias_rms_px == pytest.approx(
        np.sqrt(np.mean(np.sum(errors.mean(axis=0) ** 2, axis=1)) / 2), rel=1e-12
    )  # per coordinate, like its neighbours
    # the fixed error's own effect: OpenCV's iterative PnP (Levenberg–Marquardt of the reprojection error, the
    # perspective method's criterion) on the mean corners
    import cv2

    from checkerpose.eval.metrics import attitude_error_deg

    K = np.array([[scenario.camera.fx, 0, scenario.camera.cx], [0, scenario.camera.fy, scenario.camera.cy], [0, 0, 1]])
    _, rvec, _ = cv2.solvePnP(
        scenario.board.corners().astype(np.float64),
        (truth + errors.mean(axis=0)).astype(np.float64),
        K,
        None,
        cv2.Rodrigues(scenario.pose.R)[0],
        scenario.pose.t.reshape(3, 1).astype(np.float64),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    fixed = attitude_error_deg(scenario.pose.R, cv2.Rodrigues(rvec)[0])
    assert detector.fixed_error_attitude_deg == pytest.approx(fixed, rel=1e-3, abs=1e-7)
    assert detector.fixed_error_efficiency == pytest.approx(fixed / result.bound.mean_attitude_error_deg, rel=1e-3)
    crlb = cramer_rao_bound(scenario.board.corners(), scenario.pose, scenario.camera, sigma)
    assert detector.crlb_mean_attitude_error_deg == pytest.approx(crlb.mean_attitude_error_deg, rel=0.01)
    bound = result.bound.mean_attitude_error_deg
    assert len(result.results) == 2
    for row in result.results:
        assert row.detector == "classic" and row.failures == 0
        assert row.pipeline_efficiency == pytest.approx(row.mean_attitude_error_deg / bound, rel=1e-12)
        assert row.detector_efficiency * row.estimator_efficiency == pytest.approx(row.pipeline_efficiency, rel=1e-12)
        assert row.detector_efficiency == pytest.approx(crlb.mean_attitude_error_deg / bound, rel=0.01)


def half_blind(image, target):
    """A detector that finds nothing in an image whose pixel sum is odd, else the classic detector's corners."""
    if int(np.sum(image, dtype=np.int64)) // 16 % 2:
        return Detection.not_found(len(target.corners()), "half_blind: odd image", "half_blind")
    return classic(image, target)


def test_a_detector_failing_in_a_trial_is_a_counted_failure(horn):
    """The trials where a detector finds nothing are that detector's failures (with its reason), left out of its
    figures; the maximum-likelihood fit then starts from the next detector's corners."""
    scenario, radiance = horn
    name = "test_montecarlo_images:half_blind"
    trials = 4
    odd = [
        bool(int(np.sum(detector_image(images), dtype=np.int64)) // 16 % 2)
        for images in _trial_images(scenario, radiance, 2, trials)
    ]
    assert 0 < sum(odd) < trials  # this seed gives both kinds of trial
    result = run_image_monte_carlo(
        scenario, trials, seed=2, methods=(("perspective", "all"),), detectors=(name, "classic"), radiance=radiance
    )
    blind, seeing = result.detectors
    assert blind.detected == trials - sum(odd) and blind.failure_reasons == {"half_blind: odd image": sum(odd)}
    assert seeing.detected == trials
    rows = {row.detector: row for row in result.results}
    assert rows[name].failures == sum(odd) and rows[name].failure_reasons == {"half_blind: odd image": sum(odd)}
    assert rows["classic"].failures == 0
    # the same corners where it saw: its mean over its trials is classic's over the same trials
    assert rows[None].starts == {f"perspective of {name}": trials - sum(odd), "perspective of classic": sum(odd)}


def _run(*arguments):
    return CliRunner().invoke(main, ["montecarlo", *arguments])


@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        (["--images", "--sigma", "0.3"], "--sigma"),
        (["--images", "--sweep", "tilt"], "--sweep"),
        (["--images", "--outliers", "0.1"], "--outliers"),
        (["--noise", "high"], "--noise"),
        (["--workers", "2", "--trials", "5"], "--workers"),
        (["--images", "--radiance", "mitsuba", "--spp", "0"], "--spp"),
        (["--images", "--blur", "nan"], "--blur"),
        (["--images", "--estimator", "no_such_estimator"], "--estimator"),
        (["--images", "--detector", "no_such_detector"], "--detector"),
    ],
)
def test_the_command_refuses_what_makes_no_sense(arguments, named):
    """A usage error (exit 2) naming the option, before anything is rendered."""
    result = _run(*arguments)
    assert result.exit_code == 2, result.output
    assert named in result.output


def test_the_command_refuses_a_config_without_a_board_and_an_existing_json(tmp_path):
    result = _run("--images", "--preset", "grid48")
    assert result.exit_code == 1 and "no [render] section" in result.output
    existing = tmp_path / "out.json"
    existing.write_text("{}")
    result = _run("--images", "--json", str(existing))
    assert result.exit_code == 1 and "exist" in result.output
    assert existing.read_text() == "{}"


def test_the_command_renders_once_and_writes_the_document(tmp_path):
    """A Mitsuba render at few samples per pixel, two trials: the table, the render's own error (measured through
    the maximum-likelihood fit, and at 4 spp far over a tenth of the bound: a warning naming the remedies), the
    JSON."""
    out = tmp_path / "images.json"
    result = _run(
        "--images", "--radiance", "mitsuba", "--trials", "2", "--spp", "4", "--detector", "classic",
        "--estimator", "perspective", "--json", str(out), "--no-progress",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "photometric bound: mean δθ" in result.output
    assert "measured through the maximum-likelihood fit" in result.output
    (warning,) = [line for line in result.output.splitlines() if line.startswith("warning:")]
    assert "--spp" in warning and "--radiance oracle" in warning
    document = json.loads(out.read_text())
    assert document["schema"] == "checkerpose.montecarlo.images/1"
    assert document["render"]["source"] == "mitsuba" and document["render"]["spp"] == 4 and document["trials"] == 2
    assert document["images"]["radiance"] == "mitsuba" and document["images"]["spp"] == 4
    assert [(r["detector"], r["estimator"]) for r in document["results"]] == [
        ("classic", "perspective"),
        (None, ML_ESTIMATOR),
    ]


@pytest.mark.parametrize(
    ("images", "named"),
    [
        ({"noise": "none"}, "[images].noise to be one of ['low', 'high']"),
        ({"bits": 10}, "[images].bits to be one of [8, 12, 16], found 10"),
        ({"blur_sigma_px": -1.0}, "[images].blur_sigma_px ≥ 0"),
        ({"spp": 0}, "[images].spp in [1, 65536]"),
        ({"sigma": 0.2}, "unknown key(s) ['sigma'] in [images]"),
    ],
)
def test_a_config_s_images_section_is_checked_by_name(images, named):
    from checkerpose.eval.config import ConfigError, parse_scenario, read_toml

    raw, _ = read_toml("montecarlo", "horn1999")
    raw = dict(raw) | {"images": dict(raw["images"]) | images}
    with pytest.raises(ConfigError) as error:
        parse_scenario(raw, "x.toml")
    assert named in str(error.value) and str(error.value).startswith("x.toml: ")


def test_an_images_section_needs_a_board():
    from checkerpose.eval.config import ConfigError, parse_scenario, read_toml

    raw, _ = read_toml("montecarlo", "horn1999")
    raw = {key: value for key, value in raw.items() if key != "render"}
    with pytest.raises(ConfigError, match=r"expected a \[render\] section .* with \[images\]"):
        parse_scenario(raw, "x.toml")


def constant(image, target):
    """A detector whose output does not depend on the image: the exact projections, moved by a fixed 0.01 px."""
    from checkerpose.eval.config import load as load_config

    scenario = load_config("montecarlo", "horn1999")
    corners = project(target.corners(), scenario.pose, scenario.camera) + 0.01
    return Detection(corners, "ok", found=np.ones(len(corners), dtype=bool), detector="constant")


def test_a_detector_that_does_not_vary_with_the_noise_has_no_efficiency(horn):
    """Its random σ is 0, so CRLB(σ) / bound is 0 < 1: not an efficiency (None and a note, table and JSON); its
    fixed error's own effect is the perspective pose of the shifted corners; no interval under 20 trials."""
    from checkerpose.eval.montecarlo_images import BELOW_ONE_NOTE
    from checkerpose.eval.tables import format_image_monte_carlo

    scenario, radiance = horn
    name = "test_montecarlo_images:constant"
    result = run_image_monte_carlo(
        scenario, 3, seed=1, methods=(("perspective", "all"),), detectors=(name,), radiance=radiance, ml=False
    )
    (detector,) = result.detectors
    assert detector.corner_sigma_px == 0.0 and detector.corner_bias_rms_px == pytest.approx(0.01, rel=1e-9)
    assert detector.detector_efficiency is None and detector.detector_efficiency_note == BELOW_ONE_NOTE
    (row,) = result.results
    assert row.estimator_efficiency is None and row.efficiency_note == BELOW_ONE_NOTE
    assert row.mean_attitude_error_deg == pytest.approx(detector.fixed_error_attitude_deg, rel=1e-9)
    assert row.mean_attitude_error_interval is None and row.pipeline_efficiency_interval is None  # 3 trials
    document = json.loads(json.dumps(result.to_dict()))
    assert document["detectors"][0]["detector_efficiency_note"] == BELOW_ONE_NOTE
    assert document["detectors"][0]["detector_efficiency"] is None
    text = format_image_monte_carlo(document)
    assert BELOW_ONE_NOTE in text and "[" not in text.split("pipeline eff.")[1].split("\n")[2]
    # a long detector name keeps the columns aligned: the two tables' rows start their figures at one column
    header, _, line = text.split("\n\n")[1].split("\n")[:3]
    assert line.startswith(name + " ") and line[: header.index("found") + len("found")].split() == [name, "3/3"]
    assert line.index("0.01") + len("0.01") == header.index("RMS σ px") + len("RMS σ px")


def test_the_document_records_what_was_photographed(horn, small):
    document = small[0].to_dict()
    scenario, _ = horn
    assert document["board"] == scenario.board.to_dict()
    assert document["images"] == {
        "noise": "low",
        "blur_sigma_px": 1.0,
        "bits": 12,
        "spp": None,
        "radiance": "given radiance image (not rendered)",
    }
    assert "sigma_px" not in document["scenario"] and "object_points" not in document["scenario"]


def test_the_table_of_a_bound_without_a_corner_equivalent_sigma(small):
    from checkerpose.eval.tables import format_image_monte_carlo

    document = json.loads(json.dumps(small[0].to_dict()))
    document["photometric_bound"]["corner_equivalent_sigma_px"] = None
    text = format_image_monte_carlo(document)
    assert "perfect corner detector's σ: –" in text


@pytest.mark.parametrize(
    ("arguments", "named"),
    [
        (["--images", "--spp", "16"], "--spp"),
        (["--images", "--radiance", "oracle", "--spp", "16"], "--radiance oracle"),
        (["--images", "--detector", "charuco"], "--detector"),
    ],
)
def test_the_command_refuses_options_of_another_image(arguments, named):
    result = _run(*arguments)
    assert result.exit_code == 2, result.output
    assert named in result.output


def test_the_command_refuses_a_json_in_a_file_before_running(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = _run("--images", "--trials", "1", "--json", str(blocker / "out.json"), "--no-progress")
    assert result.exit_code == 1 and "is not a folder" in result.output
    assert "photometric bound" not in result.output  # refused before the run
