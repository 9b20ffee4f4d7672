"""A suite's scenarios on datasets of their own: the override merged over [dataset], each distinct dataset
rendered once, every scenario compared on its own dataset, and the baseline's record of those datasets."""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from xml.etree import ElementTree

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from checkerpose.eval import regress as gate
from checkerpose.eval.cli import main
from checkerpose.eval.config import ConfigError, Tolerance, parse_dataset, parse_suite

#: A small suite: 2 items of 320 × 240 at 4 spp, two scenarios on [dataset], two on one lens (the same
#: override twice: one dataset) and one whose override changes nothing.
SUITE = """\
name = "tiny"
[tolerances]
mean_rot_err_deg = { rtol = 0.10, atol = 0.002 }
p95_rot_err_deg = { rtol = 0.15, atol = 0.004 }
mean_trans_err_mm = { rtol = 0.10, atol = 0.02 }
failure_rate = { rtol = 0.0, atol = 0.0 }
corner_rms_px = { rtol = 0.10, atol = 0.002 }

[[scenarios]]
name = "plain"
subset = "all"

[[scenarios]]
name = "plain-4"
subset = "outer4"

[[scenarios]]
name = "lens"
subset = "all"
[scenarios.dataset.camera]
distortion = [-0.25, 0.08, 0.0, 0.0, 0.0]

[[scenarios]]
name = "lens-4"
subset = "outer4"
[scenarios.dataset.camera]
distortion = [-0.25, 0.08, 0.0, 0.0, 0.0]

[[scenarios]]
name = "same"
subset = "all"
[scenarios.dataset]
count = 2

[dataset]
name = "tiny"
count = 2
seed = 5

[dataset.camera]
focal_mm = 6.0
pixel_um = 15.0
width = 320
height = 240

[dataset.target]
squares_x = 9
squares_y = 8
square_mm = 20.0
margin_mm = 20.0

[dataset.poses]
distance_mm = [500.0, 600.0]
tilt_deg = [20.0, 40.0]

[dataset.render]
spp = 4

[dataset.sensor]
noise = "low"
blur_sigma_px = 1.0
bits = 8
"""

#: The [dataset.camera] above with the lens's distortion merged in, written out by hand.
LENS_CAMERA = {
    "focal_mm": 6.0,
    "pixel_um": 15.0,
    "width": 320,
    "height": 240,
    "distortion": [-0.25, 0.08, 0.0, 0.0, 0.0],
}

#: How far :func:`shift_when_distorted` moves every corner (px, in u).
SHIFT_PX = 0.5


def shift_when_distorted(image, metadata):
    """A pipeline (``test_suite_datasets:shift_when_distorted``) broken on distorted cameras only: their image
    moved by :data:`SHIFT_PX` in u (bilinear), every other image unchanged."""
    if not any(metadata["camera"]["dist"]):
        return image
    height, width = image.shape[:2]
    moved = np.float32([[1, 0, SHIFT_PX], [0, 1, 0]])
    return cv2.warpAffine(image, moved, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A render cache of the test's own: it starts empty, whichever tests ran before."""
    monkeypatch.setenv("CHECKERPOSE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _raw() -> dict:
    return tomllib.loads(SUITE)


def _suite(raw: dict | None = None):
    return parse_suite(_raw() if raw is None else raw, "tiny.toml")


# --- the override: only its scenario's dataset changes ----------------------------------------------------


def test_an_override_is_merged_key_by_key_and_changes_only_its_scenarios_dataset():
    raw = _raw()
    suite = _suite(raw)
    alone = parse_dataset(raw["dataset"])  # the suite's [dataset] on its own
    assert suite.dataset.digest == alone.digest
    for scenario in ("plain", "plain-4", "same"):  # no override, or one that changes nothing: [dataset]
        assert suite.dataset_of(scenario).digest == alone.digest
    lens = suite.dataset_of("lens")
    expected = copy.deepcopy(raw["dataset"]) | {"camera": LENS_CAMERA}  # written out, not merged by the code
    assert lens.raw == expected and lens.digest != alone.digest
    assert lens.camera.distortion == (-0.25, 0.08, 0.0, 0.0, 0.0) and lens.camera.fx == pytest.approx(400.0)
    assert (lens.count, lens.seed, lens.target, lens.sensor) == (2, 5, alone.target, alone.sensor)
    assert suite.dataset_of("lens-4").digest == lens.digest
    assert [(dataset.digest, names) for dataset, names in suite.datasets] == [
        (alone.digest, ("plain", "plain-4", "same")),
        (lens.digest, ("lens", "lens-4")),
    ]
    without = _raw()
    without["scenarios"] = [s for s in without["scenarios"] if "dataset" not in s]
    assert _suite(without).dataset.digest == suite.dataset.digest  # adding the scenarios changed no other digest
    assert raw == _raw()  # the merge changed nothing it was given


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "dataset = 5",
            "tiny.toml: expected [[scenarios]] bad dataset to be a table (merged key by key over "
            "[dataset]), found 5 (an integer)",
        ),
        ('dataset = "lens.toml"', "expected [[scenarios]] bad dataset to be a table"),
        (
            "[scenarios.dataset.camera]\nfocal = 6.0",
            "tiny.toml: [[scenarios]] bad dataset: unknown key(s) ['focal'] in [scenarios.dataset.camera]",
        ),
        (
            "[scenarios.dataset]\nlens = 1",
            "[[scenarios]] bad dataset: unknown key(s) ['lens'] in [scenarios.dataset]; expected some of",
        ),
        (
            "[scenarios.dataset]\ncamera = 5",
            "[[scenarios]] bad dataset: expected [scenarios.dataset].camera to be a table, found 5 (an integer)",
        ),
        (
            "[scenarios.dataset]\ncount = 0",
            "[[scenarios]] bad dataset: expected [scenarios.dataset].count in [1, 10000000], found 0",
        ),
        # a lens whose inverse does not converge over the image: checkerpose.distortion.check_invertible
        (
            "[scenarios.dataset.camera]\ndistortion = [-3.0, 0.0, 0.0, 0.0, 0.0]",
            "[[scenarios]] bad dataset: [scenarios.dataset.camera].distortion = [-3.0, 0.0, 0.0, 0.0, 0.0]",
        ),
        (
            "[scenarios.dataset.sensor]\njpeg_quality = 75\nbits = 12",
            "[[scenarios]] bad dataset: in "
            "[scenarios.dataset.sensor]: expected jpeg_quality 0 with a 12-bit sensor image",
        ),
        (
            "[scenarios.dataset.sensor]\nbayer = 'RGBG'",
            "[[scenarios]] bad dataset: expected [scenarios.dataset.sensor].bayer to be one of",
        ),
        (
            "colour = 1",
            "tiny.toml: unknown key(s) ['colour'] in [[scenarios]] bad; expected some of ['name', "
            "'subset', 'dataset', 'tolerances']",
        ),
        ("tolerances = 1", "expected [[scenarios]] bad tolerances to be a table of metric = { rtol, atol }"),
        (
            "[scenarios.tolerances]\nspeed = { rtol = 0.1, atol = 0.0 }",
            "[[scenarios]] bad: expected tolerance 'speed' to be a metric in",
        ),
        (
            "[scenarios.tolerances]\nmedian_rot_err_deg = { rtol = 0.1, atol = 0.0 }",
            "expected tolerance 'median_rot_err_deg' to be a metric in",
        ),
    ],
)
def test_a_bad_override_is_a_config_error_naming_the_scenario(override, message):
    text = SUITE.replace("[dataset]\n", f'[[scenarios]]\nname = "bad"\nsubset = "all"\n{override}\n\n[dataset]\n', 1)
    with pytest.raises(ConfigError) as error:
        parse_suite(tomllib.loads(text), "tiny.toml")
    assert message in str(error.value)


def test_a_scenario_tolerance_for_a_metric_the_suite_does_not_check_is_refused():
    text = SUITE.replace("corner_rms_px = { rtol = 0.10, atol = 0.002 }\n", "")
    text = text.replace('name = "plain"\n', 'name = "plain"\ntolerances = { corner_rms_px = { rtol = 0, atol = 0 } }\n')
    with pytest.raises(
        ConfigError, match=re.escape("[[scenarios]] plain tolerances: ['corner_rms_px'] are not checked")
    ):
        parse_suite(tomllib.loads(text), "tiny.toml")


def test_a_scenarios_tolerances_replace_the_suites_in_that_scenario_only():
    text = SUITE.replace('name = "lens"\n', 'name = "lens"\ntolerances = { failure_rate = { rtol = 0, atol = 0.5 } }\n')
    suite = parse_suite(tomllib.loads(text), "tiny.toml")
    assert suite.tolerances_of("lens")["failure_rate"] == Tolerance(0.0, 0.5, 0.0)
    assert (
        suite.tolerances_of("lens")["corner_rms_px"]
        == Tolerance(0.10, 0.002, 0.0)
        == suite.tolerances_of("plain")["corner_rms_px"]
    )
    values = {"mean_rot_err_deg": 0.01, "p95_rot_err_deg": 0.02, "mean_trans_err_mm": 0.03, "corner_rms_px": 0.01}
    baseline = {"metrics": {s: values | {"failure_rate": 0.0} for s, _ in suite.scenarios}}
    measured = {s: values | {"failure_rate": 0.25} for s, _ in suite.scenarios}  # 1 item in 4 failed
    status = {(c.scenario, c.metric): c.status for c in gate.compare(measured, baseline, suite)}
    assert status[("lens", "failure_rate")] == "pass"  # 0.25 ≤ 0 · (1 + 0) + 0.5
    assert {s for (s, m), v in status.items() if v == "regressed"} == {"plain", "plain-4", "lens-4", "same"}


# --- renders: one per distinct dataset, shared by its scenarios --------------------------------------------


def test_each_distinct_dataset_is_rendered_once_and_its_scenarios_share_it(monkeypatch, cache):
    suite = _suite()
    rendered = []

    def counting_generate(dataset, folder, **kwargs):
        rendered.append(dataset.digest)
        return generate(dataset, folder, **kwargs)

    generate = gate.generate
    monkeypatch.setattr(gate, "generate", counting_generate)
    measured = gate.measure(suite, "classic", "perspective")
    assert sorted(rendered) == sorted(d.digest for d, _ in suite.datasets) and len(rendered) == 2
    folders = {gate.cache_folder(suite, d) for d, _ in suite.datasets}
    assert {p for p in (cache / "suites").iterdir() if p.is_dir()} == folders
    assert gate.cache_folder(suite) == gate.cache_folder(suite, suite.dataset)  # [dataset]: today's folder
    assert list(measured) == [s for s, _ in suite.scenarios]
    assert measured["same"] == measured["plain"]  # one dataset, one subset: the same rows
    # the lens's two scenarios: one detection per item, so one corner RMS
    assert measured["lens-4"]["corner_rms_px"] == measured["lens"]["corner_rms_px"]
    assert measured["lens"]["corner_rms_px"] != measured["plain"]["corner_rms_px"]  # not [dataset]'s renders
    again = gate.measure(suite, "classic", "perspective")
    assert len(rendered) == 2 and again == measured  # verified from the cache, not rendered again


@pytest.mark.usefixtures("cache")
def test_a_candidate_broken_on_the_lens_fails_the_lens_scenarios_and_only_those(tmp_path):
    suite_file = tmp_path / "tiny.toml"
    suite_file.write_text(SUITE)
    suite = parse_suite(_raw(), str(suite_file), suite_file, "tiny")
    gate.write_baseline(
        tmp_path / "b.json", suite, gate.measure(suite, "classic", "perspective"), "classic", "perspective"
    )
    runner = CliRunner()
    args = [
        "regress",
        "--suite",
        str(suite_file),
        "--baseline",
        str(tmp_path / "b.json"),
        "--junit",
        str(tmp_path / "j.xml"),
    ]
    result = runner.invoke(main, [*args, "--pipeline", "test_suite_datasets:shift_when_distorted"])
    assert result.exit_code == 1, result.output
    tree = ElementTree.parse(tmp_path / "j.xml").getroot()
    cases = {(case.get("classname"), case.get("name")): case for case in tree.iter("testcase")}
    assert len(cases) == 5 * 5 and tree.get("tests") == "25"
    failed = {key for key, case in cases.items() if case.find("failure") is not None}
    assert {name for name, _ in failed} <= {"tiny.lens", "tiny.lens-4"}  # the JUnit case names the scenario
    assert {("tiny.lens", "corner_rms_px"), ("tiny.lens-4", "corner_rms_px")} <= failed
    lines = [line.split() for line in result.output.splitlines()]
    table = {(w[0], w[1]): w[-1] for w in lines if len(w) == 6 and w[1] in suite.tolerances}
    assert {s for (s, _), status in table.items() if status == "regressed"} == {"lens", "lens-4"}  # the summary
    text = cases[("tiny.lens", "corner_rms_px")].find("failure").text
    value, reference = (float(v) for v in re.findall(r"([\d.e+-]+) against baseline ([\d.e+-]+)", text)[0])
    # every corner moved SHIFT_PX in u over a detection of RMS `reference`: RMS ≈ √(reference² + SHIFT_PX²)
    assert value == pytest.approx(math.hypot(reference, SHIFT_PX), abs=0.05)
    unchanged = runner.invoke(main, args)  # the same candidate without the broken pipeline passes everywhere
    assert unchanged.exit_code == 0 and "no regression (25 checks)" in unchanged.output, unchanged.output


# --- the baseline's record of each scenario's dataset ------------------------------------------------------


def _metrics(suite) -> dict:
    values = dict.fromkeys(suite.tolerances, 0.01)
    return {scenario: dict(values) for scenario, _ in suite.scenarios}


def test_the_baseline_records_the_datasets_of_their_own_and_refuses_another_suites(tmp_path):
    suite = _suite()
    gate.write_baseline(tmp_path / "b.json", suite, _metrics(suite), "classic", "perspective")
    written = json.loads((tmp_path / "b.json").read_text())
    lens = suite.dataset_of("lens").digest
    assert written["suite_sha256"] == parse_dataset(_raw()["dataset"]).digest
    assert written["scenario_sha256"] == {"lens": lens, "lens-4": lens}  # not "same": it uses [dataset]
    assert gate.load_baseline(tmp_path / "b.json", suite)["metrics"] == _metrics(suite)

    other = _raw()
    other["scenarios"][2]["dataset"]["camera"]["distortion"] = [-0.2, 0.08, 0.0, 0.0, 0.0]
    with pytest.raises(gate.RegressError, match=r"not from this suite: its scenario_sha256 of 'lens' is "):
        gate.load_baseline(tmp_path / "b.json", _suite(other))
    other = _raw()
    del other["scenarios"][3]["dataset"]
    with pytest.raises(gate.RegressError, match=r"records a dataset of its own for scenario 'lens-4' .*none now"):
        gate.load_baseline(tmp_path / "b.json", _suite(other))
    for damaged in (["lens"], {"lens": 5}):
        (tmp_path / "d.json").write_text(json.dumps(written | {"scenario_sha256": damaged}))
        with pytest.raises(gate.RegressError, match=r"malformed baseline .*expected scenario_sha256 to be an object"):
            gate.load_baseline(tmp_path / "d.json", suite)


def test_a_one_dataset_baseline_loads_for_a_one_dataset_suite_and_is_refused_with_a_reason_otherwise(tmp_path):
    raw = _raw()
    raw["scenarios"] = [s for s in raw["scenarios"] if "dataset" not in s or s["name"] == "same"]
    one = _suite(raw)
    gate.write_baseline(tmp_path / "old.json", one, _metrics(one), "classic", "perspective")
    written = json.loads((tmp_path / "old.json").read_text())
    assert "scenario_sha256" not in written  # the one-dataset form, as before scenarios had datasets
    assert gate.load_baseline(tmp_path / "old.json", one)["metrics"] == _metrics(one)
    old = written | {"metrics": written["metrics"] | {"lens": _metrics(one)["plain"]}}
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(gate.RegressError) as error:  # a scenario with a dataset of its own, then
        gate.load_baseline(tmp_path / "old.json", _suite())
    assert "is not from this suite: it records no dataset of its own for scenario 'lens'" in str(error.value)
    assert "update_baseline" in str(error.value) or "write_baseline()" in str(error.value)


def test_the_shipped_ci_suite_has_its_realism_scenarios_on_datasets_of_their_own():
    from checkerpose.eval.config import load

    ci = load("suite", "ci")
    assert [s for s, _ in ci.scenarios][:2] == ["paper-4-points", "all-corners"]
    lens, bayer, jpeg = (ci.dataset_of(s) for s in ("lens-distortion", "bayer-demosaic", "jpeg-75"))
    assert lens.camera.distortion[0] == -0.25 and lens.camera.model == "opencv" and lens.count == 4
    assert (bayer.sensor.bayer, bayer.sensor.tone, bayer.count) == ("RGGB", "srgb", 4)
    assert bayer.sensor.demosaic in ("edge_aware", "bilinear")
    assert (jpeg.sensor.jpeg_quality, jpeg.count) == (75, 4)
    assert len(ci.datasets) == 4 and ci.dataset_of("all-corners") is ci.dataset
    baseline = gate.load_baseline(ci.default_baseline, ci)  # the committed baseline is this suite's
    assert set(baseline["scenario_sha256"]) == {"lens-distortion", "bayer-demosaic", "jpeg-75"}
