"""The CI gate: one-sided comparison with the baseline, JUnit XML, exit codes."""

from __future__ import annotations

import json
from xml.etree import ElementTree

import pytest
from click.testing import CliRunner

from checkerpose.eval.cli import main


@pytest.fixture(autouse=True, scope="module")
def cache(tmp_path_factory):
    """One render cache for the module: the suite is rendered once."""
    folder = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("CHECKERPOSE_CACHE", str(folder))
        yield folder


def _regress(*args):
    return CliRunner().invoke(main, ["regress", *args])


def test_the_default_pipeline_passes_the_committed_baseline(tmp_path):
    result = _regress("--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 0, result.output
    assert "no regression (10 checks)" in result.output
    tree = ElementTree.parse(tmp_path / "j.xml").getroot()
    assert tree.tag == "testsuite" and tree.get("tests") == "10" and tree.get("failures") == "0"
    assert {case.get("name") for case in tree.iter("testcase")} >= {"mean_rot_err_deg", "corner_rms_px"}


def test_a_biased_detector_plugin_fails_and_names_the_metric(tmp_path):
    result = _regress("--detector", "plugins_for_tests:biased", "--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 1, result.output
    assert "REGRESSION" in result.output and "corner_rms_px" in result.output
    tree = ElementTree.parse(tmp_path / "j.xml").getroot()
    failures = [case for case in tree.iter("testcase") if case.find("failure") is not None]
    assert failures and int(tree.get("failures")) == len(failures)
    text = failures[0].find("failure").get("message")
    assert "against baseline" in text and "limit" in text  # the numbers, as GitLab and Jenkins show them


def test_an_improvement_passes_and_says_so(tmp_path):
    worse_baseline = tmp_path / "baseline.json"
    made = _regress("--detector", "plugins_for_tests:biased", "--baseline", str(worse_baseline), "--update-baseline")
    assert made.exit_code == 0 and "rewritten" in made.output
    result = _regress("--baseline", str(worse_baseline))
    assert result.exit_code == 0, result.output
    assert "improved:" in result.output and "corner_rms_px" in result.output


def test_update_baseline_says_what_changed(tmp_path):
    baseline = tmp_path / "b.json"
    _regress("--baseline", str(baseline), "--update-baseline")
    again = _regress("--baseline", str(baseline), "--update-baseline", "--detector", "plugins_for_tests:biased")
    assert again.exit_code == 0 and "→" in again.output
    assert json.loads(baseline.read_text())["detector"] == "plugins_for_tests:biased"


@pytest.mark.parametrize("setup, args, message", [
    (lambda p: (p / "b.json").write_text("{not json"), ["--baseline", "{p}/b.json"], "malformed baseline"),
    (lambda p: (p / "b.json").write_text('{"schema": "other"}'), ["--baseline", "{p}/b.json"], "malformed baseline"),
    (lambda p: (p / "s.toml").write_text("name = 'x'\n[[scenarios]]\nname = 1"), ["--suite", "{p}/s.toml"],
     "malformed suite"),
    (lambda p: (p / "s.toml").write_text("this is = not toml ["), ["--suite", "{p}/s.toml"], "malformed suite"),
    (lambda p: None, ["--suite", "nightly"], "unknown suite 'nightly'"),
    (lambda p: None, ["--detector", "no_such_module:detect"], "cannot use detector"),
    (lambda p: None, ["--estimator", "plugins_for_tests:missing"], "cannot use estimator"),
])
def test_usage_errors_exit_2_with_a_clear_message(tmp_path, setup, args, message):
    setup(tmp_path)
    result = _regress(*[a.format(p=tmp_path) for a in args])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
