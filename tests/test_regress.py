"""The CI gate: one-sided comparison with the baseline, JUnit XML, exit codes."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from xml.etree import ElementTree

import pytest
from _gate_suite import module_cache, write_tiny_suite
from click.testing import CliRunner

from checkerpose.eval.cli import main

#: One render cache for the module: each suite is rendered once.
cache = pytest.fixture(autouse=True, scope="module", name="cache")(module_cache)


def _regress(*args):
    return CliRunner().invoke(main, ["regress", *args])


#: The ci suite's checks: 5 scenarios × 5 metrics.
CI_CHECKS = 25
CI_SCENARIOS = ("paper-4-points", "all-corners", "lens-distortion", "bayer-demosaic", "jpeg-75")


def test_the_default_pipeline_passes_the_committed_baseline(tmp_path):
    result = _regress("--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 0, result.output
    assert f"no regression ({CI_CHECKS} checks)" in result.output
    tree = ElementTree.parse(tmp_path / "j.xml").getroot()
    assert tree.tag == "testsuite" and tree.get("tests") == str(CI_CHECKS) and tree.get("failures") == "0"
    assert {case.get("name") for case in tree.iter("testcase")} >= {"mean_rot_err_deg", "corner_rms_px"}
    assert {case.get("classname") for case in tree.iter("testcase")} == {f"ci.{s}" for s in CI_SCENARIOS}
    scenarios_in_the_table = {line.split()[0] for line in result.output.splitlines()[2 : 2 + CI_CHECKS]}
    assert scenarios_in_the_table == set(CI_SCENARIOS)


def test_a_biased_detector_plugin_fails_and_names_the_metric(tmp_path):
    result = _regress("--detector", "plugins_for_tests:biased", "--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 1, result.output
    assert "REGRESSION" in result.output and "corner_rms_px" in result.output
    tree = ElementTree.parse(tmp_path / "j.xml").getroot()
    failures = [case for case in tree.iter("testcase") if case.find("failure") is not None]
    assert failures and int(tree.get("failures")) == len(failures)
    text = failures[0].find("failure").get("message")
    assert "against baseline" in text and "limit" in text  # the numbers, as GitLab and Jenkins show them


@pytest.fixture(scope="module")
def tiny_suite(tmp_path_factory) -> Path:
    """The tiny suite of tests/_gate_suite.py (2 items of 160 × 120): the tests that write baselines render
    it at its 3 seeds, not the ci suite's 20 items at 3 seeds."""
    return write_tiny_suite(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def tiny_gate(tiny_suite) -> list[str]:
    """``--suite`` and ``--baseline`` of the tiny suite, its baseline made once (by --update-baseline): the
    cache tests render its 2 small items again, not the ci suite's 8."""
    made = _regress("--suite", str(tiny_suite), "--update-baseline")
    assert made.exit_code == 0, made.output
    return ["--suite", str(tiny_suite), "--baseline", str(tiny_suite.with_name("spread_baseline.json"))]


def test_an_improvement_passes_and_says_so(tmp_path, tiny_suite):
    worse_baseline = tmp_path / "baseline.json"
    suite = ["--suite", str(tiny_suite), "--baseline", str(worse_baseline)]
    made = _regress(*suite, "--detector", "plugins_for_tests:biased", "--update-baseline")
    assert made.exit_code == 0 and "rewritten" in made.output
    result = _regress(*suite)
    assert result.exit_code == 0, result.output
    assert "improved:" in result.output and "corner_rms_px" in result.output


def test_update_baseline_says_what_changed(tmp_path, tiny_suite):
    from checkerpose.eval.tables import format_baseline_changes

    baseline = tmp_path / "b.json"
    suite = ["--suite", str(tiny_suite), "--baseline", str(baseline)]
    _regress(*suite, "--update-baseline")
    before = json.loads(baseline.read_text())["metrics"]
    again = _regress(*suite, "--update-baseline", "--detector", "plugins_for_tests:biased")
    assert again.exit_code == 0 and "→" in again.output
    written = json.loads(baseline.read_text())
    assert written["detector"] == "plugins_for_tests:biased"
    assert again.output.splitlines() == [
        f"baseline {baseline} rewritten for plugins_for_tests:biased × perspective:",
        *format_baseline_changes(written["metrics"], before),
        "seed-to-seed spread (sample standard deviation over 3 seeds):",
        *(
            f"  {scenario:<16} " + ", ".join(f"{metric} {value:.3g}" for metric, value in spread.items())
            for scenario, spread in written["spread"].items()
        ),
    ]


# --- the gate's terminal text, against hand-written lines ---------------------------------------------


def test_the_check_table_has_a_header_and_one_line_per_check_in_order():
    from checkerpose.eval.regress import Check
    from checkerpose.eval.tables import format_checks

    checks = [
        Check("paper-4-points", "mean_rot_err_deg", 0.123456789, 0.12, 0.2332, "pass"),
        Check("all-corners", "corner_rms_px", 12345678.9, 1.5, 1.6, "regressed"),
        Check("all-corners", "failure_rate", 0.0, 0.0, 0.002, "improved"),
    ]
    assert format_checks(checks).split("\n") == [
        "scenario         metric                  value   baseline      limit  status",
        "paper-4-points   mean_rot_err_deg      0.12346       0.12     0.2332  pass",
        "all-corners      corner_rms_px      1.2346e+07        1.5        1.6  regressed",
        "all-corners      failure_rate                0          0      0.002  improved",
    ]
    assert format_checks([]) == "scenario         metric                  value   baseline      limit  status"


def test_the_check_table_marks_an_exact_check_of_a_spread_of_0():
    from checkerpose.eval.config import Tolerance
    from checkerpose.eval.regress import Check
    from checkerpose.eval.tables import format_checks

    exact = Check("all", "failure_rate", 0.0, 0.0, 0.0, "pass", Tolerance(spread=3.0), spread=0.0, seeds=3)
    margin = Check("all", "failure_rate", 0.0, 0.0, 0.01, "pass", Tolerance(atol=0.01, spread=3.0), 0.0, 3)
    assert format_checks([exact, margin]).split("\n")[1:] == [
        "all              failure_rate                0          0          0  pass (exact: spread 0)",
        "all              failure_rate                0          0       0.01  pass",
    ]


def test_every_check_whose_margin_is_0_though_a_spread_was_asked_for_is_flagged_exact(tmp_path):
    """Not only spread-only tolerances: ``{ rtol = 0.5, spread = 3 }`` against a baseline of 0 and a spread of 0
    is exact too; an explicit ``{ rtol = 0, atol = 0 }`` (ci's failure_rate) is never warned of."""
    from _gate_suite import TINY_SUITE

    from checkerpose.eval import regress as gate
    from checkerpose.eval.config import load

    text = TINY_SUITE.replace("mean_rot_err_deg = { spread = 3.0 }", "mean_rot_err_deg = { rtol = 0.5, spread = 3 }")
    text = text.replace("corner_rms_px = { atol = 0.002, spread = 2.0 }", "corner_rms_px = { spread = 2.0 }")
    (tmp_path / "exact.toml").write_text(text, encoding="utf-8")
    suite = load("suite", tmp_path / "exact.toml")
    metrics = {"mean_rot_err_deg": 0.0, "p95_rot_err_deg": 0.0, "mean_trans_err_mm": 0.0, "failure_rate": 0.0}
    baseline = {
        "metrics": {
            "all": {**metrics, "corner_rms_px": 0.05},
            "four": {**metrics, "mean_rot_err_deg": 0.2, "corner_rms_px": 0.0},
        },
        "spread": {s: dict.fromkeys([*metrics, "corner_rms_px"], 0.0) for s in ("all", "four")},
        "spread_seeds": {s: [1, 2, 3] for s in ("all", "four")},
    }
    # by hand: margin = baseline · rtol + atol + k · σ with σ = 0 everywhere
    # all mean_rot_err_deg 0 · 0.5 = 0 (exact); four mean_rot_err_deg 0.2 · 0.5 = 0.1 (not);
    # corner_rms_px { spread = 2 }: 0 at both (exact); mean_trans_err_mm has atol 0.02; failure_rate asks no spread
    expected = ["all mean_rot_err_deg", "all corner_rms_px", "four corner_rms_px"]
    assert gate.exact_by_zero_spread(baseline, suite) == expected
    checks = gate.compare({s: baseline["metrics"][s] for s in ("all", "four")}, baseline, suite)
    assert [f"{c.scenario} {c.metric}" for c in checks if c.exact_by_zero_spread] == expected
    assert "all mean_rot_err_deg, all corner_rms_px, four corner_rms_px" in gate.exact_by_zero_spread_warning(expected)
    assert gate.exact_by_zero_spread_warning([]) == ""


def test_the_baseline_changes_say_old_to_new_or_new():
    from checkerpose.eval.tables import format_baseline_changes

    measured = {
        "paper-4-points": {"mean_rot_err_deg": 0.1234567, "failure_rate": 0.0},
        "all-corners": {"mean_rot_err_deg": 0.5},
    }
    old = {"paper-4-points": {"mean_rot_err_deg": 0.12}}
    assert format_baseline_changes(measured, old) == [
        "  paper-4-points   mean_rot_err_deg   0.12 → 0.123457",
        "  paper-4-points   failure_rate       new",
        "  all-corners      mean_rot_err_deg   new",
    ]
    assert format_baseline_changes(measured, None) == [
        "  paper-4-points   mean_rot_err_deg   new",
        "  paper-4-points   failure_rate       new",
        "  all-corners      mean_rot_err_deg   new",
    ]


@pytest.mark.parametrize(
    "setup, args, message",
    [
        (lambda p: (p / "b.json").write_text("{not json"), ["--baseline", "{p}/b.json"], "malformed baseline"),
        (
            lambda p: (p / "b.json").write_bytes(b'{"schema": "\xff"}'),
            ["--baseline", "{p}/b.json"],
            "expected UTF-8 text, found undecodable bytes",
        ),
        (
            lambda p: None,
            ["--baseline", "{p}/missing.json"],
            "no baseline at {p}/missing.json: create it with --update-baseline",
        ),
        (
            lambda p: (p / "b.json").write_text('{"schema": "other"}'),
            ["--baseline", "{p}/b.json"],
            "malformed baseline",
        ),
        (
            lambda p: (p / "s.toml").write_text("name = 'x'\n[[scenarios]]\nname = 1"),
            ["--suite", "{p}/s.toml"],
            "malformed suite",
        ),
        (lambda p: (p / "s.toml").write_text("this is = not toml ["), ["--suite", "{p}/s.toml"], "malformed suite"),
        (lambda p: None, ["--suite", "nightly"], "unknown suite 'nightly'"),
        (lambda p: None, ["--detector", "no_such_module:detect"], "cannot use detector"),
        (lambda p: None, ["--estimator", "plugins_for_tests:missing"], "cannot use estimator"),
    ],
)
def test_usage_errors_exit_2_with_a_clear_message(tmp_path, setup, args, message):
    setup(tmp_path)
    result = _regress(*[a.format(p=tmp_path) for a in args])
    assert result.exit_code == 2, result.output
    assert message.format(p=tmp_path) in result.output and "Traceback" not in result.output


# --- a broken plugin is an error (exit 2), never a regression --------------------------------------


def _errors(junit):
    tree = ElementTree.parse(junit).getroot()  # expat: a strict XML parser
    cases = list(tree.iter("testcase"))
    return tree, cases, [case.find("error") for case in cases]


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--detector", "plugins_for_tests:raises"],
            "plugin error: plugins_for_tests:raises raised RuntimeError: boom from the detector plugin",
        ),
        (
            ["--detector", "plugins_for_tests:wrong_type"],
            "plugin error: plugins_for_tests:wrong_type returned ndarray, expected a checkerpose.detect.Detection",
        ),
        (
            ["--estimator", "plugins_for_tests:estimator_wrong_type"],
            "plugin error: plugins_for_tests:estimator_wrong_type returned dict, "
            "expected a checkerpose.estimate.Estimate",
        ),
        (
            ["--estimator", "plugins_for_tests:estimator_hangs", "--call-timeout", "0.5"],
            "plugin error: plugins_for_tests:estimator_hangs did not return within 0.5 s",
        ),
        # a plugin that ends its interpreter: os._exit(0) used to make the gate pass, os._exit(1) a regression
        (
            ["--detector", "plugins_for_tests:exits_0"],
            "plugin error: plugins_for_tests:exits_0 ended its worker process (exit status 0) while scoring 000000",
        ),
        (
            ["--detector", "plugins_for_tests:kills_the_process"],
            "plugin error: plugins_for_tests:kills_the_process ended its worker process (exit status 3)",
        ),
        (
            ["--detector", "plugins_for_tests:segfaults"],
            "plugin error: plugins_for_tests:segfaults ended its worker process (killed by signal SIGSEGV)",
        ),
        (
            ["--detector", "plugins_for_tests:hangs_swallowing_everything", "--call-timeout", "0.5"],
            "plugin error: plugins_for_tests:hangs_swallowing_everything did not return within 0.5 s "
            "(its worker process "
            "was killed",
        ),
        (
            ["--estimator", "plugins_for_tests:estimator_ok_is_a_string"],
            "plugin error: plugins_for_tests:estimator_ok_is_a_string returned ok='no' (str), expected True or False",
        ),
    ],
)
def test_a_broken_plugin_exits_2_with_junit_errors_carrying_its_message(tmp_path, args, message):
    start = time.monotonic()
    result = _regress(*args, "--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 2, result.output
    assert message in result.output and "not a regression" in result.output and "Traceback" not in result.output
    assert "REGRESSION" not in result.output
    assert time.monotonic() - start < 60  # a hung plugin is given up after one item, not after every call
    tree, cases, errors = _errors(tmp_path / "j.xml")
    assert len(cases) == CI_CHECKS and tree.get("errors") == str(CI_CHECKS) and tree.get("failures") == "0"
    assert all(
        e is not None and e.get("message").startswith(message) and e.get("type") == "plugin error" for e in errors
    )
    assert not any(case.find("failure") is not None for case in cases)


def test_the_per_call_timeout_is_a_suite_key(tmp_path):
    suite = tmp_path / "slow.toml"
    assert "call_timeout_s = 60.0" in _ci_text()
    suite.write_text(_ci_text().replace("call_timeout_s = 60.0", "call_timeout_s = 0.5"))
    result = _regress("--suite", str(suite), "--baseline", str(_ci_baseline()), "--detector", "plugins_for_tests:hangs")
    assert result.exit_code == 2 and "hangs did not return within 0.5 s" in result.output, result.output
    suite.write_text(_ci_text().replace("call_timeout_s = 60.0", "call_timeout_s = -1"))
    refused = _regress("--suite", str(suite), "--baseline", str(_ci_baseline()))
    assert refused.exit_code == 2 and "call_timeout_s" in refused.output


def test_update_baseline_with_a_broken_plugin_writes_nothing(tmp_path):
    result = _regress(
        "--detector", "plugins_for_tests:raises", "--baseline", str(tmp_path / "b.json"), "--update-baseline"
    )
    assert result.exit_code == 2 and not (tmp_path / "b.json").exists()


def test_update_baseline_with_inf_metrics_says_why_and_writes_nothing(tmp_path):
    baseline = tmp_path / "b.json"
    suite = _one_dataset_ci(tmp_path)[:2]  # the ci suite's [dataset] only: 8 items, not 20
    result = _regress(
        *suite, "--detector", "plugins_for_tests:finds_nothing", "--baseline", str(baseline), "--update-baseline"
    )
    assert result.exit_code == 2 and "finite numbers only" in result.output and "inf" in result.output, result.output
    assert "Traceback" not in result.output and not baseline.exists()


# --- baselines and suites that cannot be trusted ------------------------------------------------


def _ci_baseline():
    import importlib.resources

    return Path(str(importlib.resources.files("checkerpose.eval").joinpath("presets/suites/ci_baseline.json")))


def _ci_text():
    import importlib.resources

    return importlib.resources.files("checkerpose.eval").joinpath("presets/suites/ci.toml").read_text()


def _replace_first_metric(text: str, replacement: str) -> str:
    """The baseline's text with its first metric's value written as ``replacement`` (the rest untouched)."""
    first = next(iter(json.loads(text)["metrics"].values()))
    value = f": {json.dumps(next(iter(first.values())))},"
    assert text.count(value) == 1, value
    return text.replace(value, f": {replacement},")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda text: text.replace('"suite_sha256": "', '"suite_sha256": "0'), "is not from this suite"),
        (  # a baseline of the one-dataset form, from before the scenarios had datasets of their own
            lambda text: json.dumps({k: v for k, v in json.loads(text).items() if k != "scenario_sha256"}),
            "is not from this suite: it records no dataset of its own for scenario 'lens-distortion' (made when",
        ),
        (
            lambda text: text.replace('"jpeg-75": "', '"jpeg-75": "0'),
            "is not from this suite: its scenario_sha256 of 'jpeg-75' is '0",
        ),
        (
            lambda text: text.replace('"scenario_sha256": {', '"scenario_sha256": {"x": 1, '),
            "expected scenario_sha256 to be an object of scenario names to SHA-256 hashes",
        ),
        (
            lambda text: _replace_first_metric(text, "Infinity"),
            "expected finite numbers (standard JSON), found the constant Infinity",
        ),
        (
            lambda text: _replace_first_metric(text, "NaN"),
            "expected finite numbers (standard JSON), found the constant NaN",
        ),
        (lambda text: _replace_first_metric(text, "1e400"), "lacks finite numbers"),  # a float that overflows: inf
        (lambda text: _replace_first_metric(text, "1" + "0" * 400), "lacks finite numbers"),  # beyond every float
        (lambda text: _replace_first_metric(text, "true"), "lacks finite numbers"),
        (lambda text: _replace_first_metric(text, '"0.03"'), "lacks finite numbers"),
        (lambda text: _replace_first_metric(text, "-1"), "expected metrics ≥ 0, found"),
    ],
)
def test_a_baseline_that_cannot_be_trusted_is_refused(tmp_path, edit, message):
    text = _ci_baseline().read_text()
    assert edit(text) != text
    (tmp_path / "b.json").write_text(edit(text))
    result = _regress("--baseline", str(tmp_path / "b.json"), "--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output
    _, cases, errors = _errors(tmp_path / "j.xml")  # the CI still gets a report saying why
    assert len(cases) == 1 and message in errors[0].get("message")


@pytest.mark.parametrize(
    "text, message",
    [
        ("scenarios = 5\n", "expected [[scenarios]] to be a non-empty list"),
        ("tolerances = 5\n", "expected [tolerances] to be a non-empty table"),
        ("tolerances = {}\n", "expected [tolerances] to be a non-empty table"),
        ("scenarios = []\n", "expected [[scenarios]] to be a non-empty list"),
        ('name = "../../escaped"\n', "expected name to be 1–64 letters"),
        ('name = "a/b"\n', "expected name to be 1–64 letters"),
    ],
)
def test_a_malformed_suite_is_exit_2_with_a_message(tmp_path, cache, text, message):
    body = _ci_text()
    for key in ("scenarios", "tolerances", "name"):  # the edited key replaces the suite's own
        if text.startswith(key):
            body = body.replace('name = "ci"\n', "", 1) if key == "name" else _without(body, key)
    suite = tmp_path / "suites" / "s.toml"
    suite.parent.mkdir()
    suite.write_text(text + body)
    result = _regress("--suite", str(suite), "--baseline", str(tmp_path / "b.json"), "--update-baseline")
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["suites"]
    assert not list(cache.parent.glob("escaped*")) and not list(cache.glob("**/b-*"))  # nothing rendered outside


def _without(text: str, key: str) -> str:
    """The suite text without its [tolerances] table or [[scenarios]] tables (and their sub-tables, such as
    [scenarios.dataset.camera])."""
    lines, keep, out = text.splitlines(), True, []
    for line in lines:
        if line.startswith("["):
            table = line.strip("[] ")
            keep = table != key and not table.startswith(f"{key}.")
        if keep:
            out.append(line)
    return "\n".join(out) + "\n"


def test_junit_is_valid_xml_for_any_scenario_name_and_message(tmp_path):
    from checkerpose.eval.config import load
    from checkerpose.eval.regress import Check, write_junit, write_junit_error

    name = 'odd "name" <&> ]]> \x01\x1b end'
    suite = load("suite", "ci")
    write_junit(
        [
            Check(name, "mean_rot_err_deg", 2.0, 1.0, 1.1, "regressed"),
            Check(name, "failure_rate", 0.0, 0.0, 0.0, "pass"),
        ],
        tmp_path / "j.xml",
        suite,
    )
    tree = ElementTree.parse(tmp_path / "j.xml").getroot()
    classnames = [case.get("classname") for case in tree.iter("testcase")]
    assert classnames == ['ci.odd "name" <&> ]]> \\x01\\x1b end'] * 2  # printable text kept, control characters escaped
    write_junit_error(tmp_path / "e.xml", "ci", "plugin error: x raised OSError: \x00bad\ud800", cases=[(name, "m")])
    error = ElementTree.parse(tmp_path / "e.xml").getroot().find("testcase/error")
    assert error.get("message") == "plugin error: x raised OSError: \\x00bad\\ud800"


# --- the JUnit file, the render cache, Ctrl-C ------------------------------------------------------


def test_junit_never_replaces_a_file_checkerpose_did_not_write(tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    foreign = tmp_path / "other.xml"
    foreign.write_text('<?xml version="1.0"?><testsuite name="pytest" tests="1"/>')
    for path in (notes, foreign):
        result = _regress("--detector", "plugins_for_tests:raises", "--junit", str(path))
        assert result.exit_code == 2 and "is not a JUnit report written by checkerpose regress" in result.output
    assert notes.read_text() == "my notes\n" and "pytest" in foreign.read_text()
    own = tmp_path / "j.xml"
    for _ in range(2):  # checkerpose's own report is replaced
        result = _regress("--detector", "plugins_for_tests:raises", "--junit", str(own))
        assert result.exit_code == 2 and "plugin error" in result.output, result.output
        assert ElementTree.parse(own).getroot().get("name") == "checkerpose regress ci"


def _tiny_hash_record(gate_args: list[str]) -> Path:
    """The hash record of the tiny suite's renders at its own seed."""
    from checkerpose.eval.config import load
    from checkerpose.eval.regress import cache_folder

    folder = cache_folder(load("suite", gate_args[1]))
    return folder.with_name(f"{folder.name}.sha256.json")


def _one_dataset_ci(folder: Path) -> list[str]:
    """``--suite`` and ``--baseline`` of the ci suite without the scenarios that have datasets of their own,
    written in ``folder``: its [dataset] (the same renders, the same cache folder) and its first scenarios, and
    the committed baseline in the one-dataset form (no ``scenario_sha256``), as written before scenarios
    could have datasets: the cache tests render and score 8 items, not 20."""
    import tomllib

    text = _ci_text()
    own_datasets = {s["name"] for s in tomllib.loads(text)["scenarios"] if "dataset" in s}
    tables: list[list[str]] = []  # the text cut before each table header
    for line in text.splitlines(keepends=True):
        if line.startswith("[") or not tables:
            tables.append([])
        tables[-1].append(line)
    kept, dropping = [], False
    for table in tables:
        header = table[0].strip()
        if header == "[[scenarios]]":  # a scenario's table, then its [scenarios.dataset…] tables
            dropping = any(line.strip() == f"name = {json.dumps(name)}" for name in own_datasets for line in table)
        elif not header.startswith("[scenarios."):
            dropping = False
        if not dropping:
            kept.extend(table)
    baseline = json.loads(_ci_baseline().read_text())
    own = baseline.pop("scenario_sha256")
    baseline["metrics"] = {s: v for s, v in baseline["metrics"].items() if s not in own}
    (folder / "one.toml").write_text("".join(kept))
    (folder / "one_baseline.json").write_text(json.dumps(baseline, indent=2))
    assert set(own) == own_datasets and len(baseline["metrics"]) == 2
    return ["--suite", str(folder / "one.toml"), "--baseline", str(folder / "one_baseline.json")]


def test_the_one_dataset_ci_suite_is_the_ci_suite_without_its_datasets_of_their_own(tmp_path):
    from checkerpose.eval.config import load

    suite, ci = load("suite", _one_dataset_ci(tmp_path)[1]), load("suite", "ci")
    assert suite.scenarios == ci.scenarios[:2] and not suite.scenario_datasets and suite.name == ci.name
    assert suite.dataset.digest == ci.dataset.digest and suite.tolerances == ci.tolerances


def test_a_cached_render_that_changed_is_rendered_again(tiny_gate):
    one = tiny_gate
    assert _regress(*one).exit_code == 0  # the suite is in the cache, with its hash record
    record = _tiny_hash_record(one)
    hashes = json.loads(record.read_text())
    folder = record.with_name(record.name.removesuffix(".sha256.json"))
    image = folder / "000001.png"
    import hashlib

    import cv2

    assert hashes["000001.png"] == hashlib.sha256(image.read_bytes()).hexdigest()
    cv2.imwrite(str(image), cv2.GaussianBlur(cv2.imread(str(image), cv2.IMREAD_UNCHANGED), (0, 0), 6))
    result = _regress(*one)
    assert result.exit_code == 0 and "cannot be trusted" in result.output and "000001.png" in result.output
    assert hashlib.sha256(image.read_bytes()).hexdigest() == json.loads(record.read_text())["000001.png"]
    assert "cannot be trusted" not in _regress(*one).output  # verified, not rendered again


@pytest.mark.parametrize(
    "damage, problem",
    [
        (b"{not json", "cannot be read (Expecting property name enclosed in double quotes"),
        (b'{"000001.png": "\xff"}', "cannot be read (expected UTF-8 text, found undecodable bytes"),
        (b'{"000001.png": NaN}', "cannot be read (expected finite numbers (standard JSON), found the constant NaN"),
        (b"[1, 2]", "is damaged: expected an object of file names to SHA-256 hashes, found a list"),
        (
            b'{"000001.png": 5}',
            "is damaged: expected an object of file names to SHA-256 hashes, found {'000001.png': 5}",
        ),
    ],
)
def test_a_damaged_hash_record_is_a_warning_and_the_renders_are_made_again(tiny_gate, damage, problem):
    import hashlib

    one = tiny_gate
    assert _regress(*one).exit_code == 0  # the suite is in the cache, with its hash record
    record = _tiny_hash_record(one)
    folder = record.with_name(record.name.removesuffix(".sha256.json"))
    record.write_bytes(damage)
    result = _regress(*one)
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output
    assert f"cannot be trusted (its hash record {record.name} {problem}" in result.output
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    assert files and json.loads(record.read_text()) == {  # a new record of the files rendered again
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files
    }
    assert "cannot be trusted" not in _regress(*one).output  # verified, not rendered again


@pytest.mark.parametrize(
    "raised, status, kind",
    [
        (KeyboardInterrupt(), 130, "interrupted"),
        (RuntimeError("a bug"), 2, "internal error"),
    ],
)
def test_ctrl_c_and_internal_errors_are_neither_a_pass_nor_a_regression(tmp_path, monkeypatch, raised, status, kind):
    import checkerpose.eval.regress as regress_module

    def measure(*args, **kwargs):
        raise raised

    monkeypatch.setattr(regress_module, "measure", measure)
    result = _regress("--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == status and "Traceback" not in result.output, result.output
    _tree, cases, errors = _errors(tmp_path / "j.xml")
    assert len(cases) == CI_CHECKS and all(e is not None and e.get("type") == kind for e in errors)


# --- the user's image pipeline in the gate ------------------------------------------------------------------

BROKEN_PIPELINES = {
    "raises": "raised ValueError: the ISP lost its tuning file",
    "wrong_shape": "returned shape (10, 10), expected (480, 640) or (480, 640, 3)",
    "returns_nan": "returned 1 NaN or inf pixel value(s), expected finite values",
}


def test_a_broken_image_pipeline_is_a_plugin_fault_never_a_regression():
    from checkerpose.eval import regress as gate
    from checkerpose.eval.config import load

    suite = load("suite", "ci")
    for pipeline, problem in BROKEN_PIPELINES.items():
        name = f"pipelines_for_tests:{pipeline}"
        with pytest.raises(gate.PluginFault) as error:  # the CLI's exit 2, as for a broken detector
            gate.measure(suite, "classic", "perspective", pipeline=name)
        assert error.value.messages == [f"plugin error: pipeline {name} {problem}"]
        assert "not a regression" in str(error.value)
    with pytest.raises(gate.RegressError, match="cannot use pipeline 'nosuchmodule:isp'"):
        gate.measure(suite, "classic", "perspective", pipeline="nosuchmodule:isp")
    with pytest.raises(gate.PluginFault, match="pipeline pipelines_for_tests:raises raised ValueError"):  # [pipeline]
        gate.measure(dataclasses.replace(suite, pipeline="pipelines_for_tests:raises"), "classic", "perspective")


def test_an_image_pipeline_that_moves_the_corners_regresses_and_one_that_keeps_them_passes(tmp_path):
    import hashlib

    from checkerpose.eval import regress as gate
    from checkerpose.eval.config import load

    suite = load("suite", "ci")
    baseline = gate.load_baseline(_ci_baseline(), suite)
    shifted = gate.compare(
        gate.measure(suite, "classic", "perspective", pipeline="pipelines_for_tests:shift_half_pixel"), baseline, suite
    )
    regressed = {(c.scenario, c.metric) for c in shifted if c.status == "regressed"}
    assert ("all-corners", "corner_rms_px") in regressed  # every corner 0.5 px off: far past 0.012 px
    colour = gate.measure(suite, "classic", "perspective", pipeline="pipelines_for_tests:to_colour")
    assert all(c.status == "pass" for c in gate.compare(colour, baseline, suite))  # B = G = R made grey: no change
    spread = {k: v for k, v in json.loads(_ci_baseline().read_text()).items() if k in ("spread", "spread_seeds")}
    gate.write_baseline(  # with the committed spread: ci's tolerances are multiples of it
        tmp_path / "b.json",
        suite,
        colour,
        "classic",
        "perspective",
        "pipelines_for_tests:to_colour",
        spread["spread"],
        spread["spread_seeds"],
    )
    written = json.loads((tmp_path / "b.json").read_text())
    plugin_file = Path(__file__).with_name("pipelines_for_tests.py")
    assert written["pipeline"] == "pipelines_for_tests:to_colour"
    assert written["pipeline_sha256"] == hashlib.sha256(plugin_file.read_bytes()).hexdigest()
    assert gate.load_baseline(tmp_path / "b.json", suite)["metrics"] == colour


# --- an unfit detector, a subset with no rows ---------------------------------------------------------


def test_a_detector_that_takes_none_of_the_suites_target_kinds_is_exit_2_never_a_regression(tmp_path):
    from checkerpose.detect import get_detector, target_kinds

    assert "checker" not in target_kinds(get_detector("charuco"))  # the ci suite's boards are checkers
    result = _regress("--detector", "charuco", "--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 2 and "REGRESSION" not in result.output and "Traceback" not in result.output
    assert "detector 'charuco' takes charuco targets, but the suite's dataset 'ci'" in result.output, result.output
    assert "has a checker target: it would refuse every item; the detectors for a checker target: classic" in (
        result.output
    )
    # the baseline recorded another detector: said before anything is measured
    assert "warning: the baseline was measured with detector 'classic', this run uses 'charuco'" in result.output


def test_a_method_other_than_the_baselines_is_a_warning():
    from checkerpose.eval.regress import method_mismatch_warnings

    baseline = {"detector": "classic", "estimator": "perspective"}
    assert method_mismatch_warnings(baseline, "classic", "perspective") == []
    assert method_mismatch_warnings({}, "sb", "church") == []  # nothing recorded: nothing to compare
    lines = method_mismatch_warnings(baseline, "sb", "ransac")
    assert len(lines) == 2 and "detector 'classic', this run uses 'sb'" in lines[0]
    assert "estimator 'perspective', this run uses 'ransac'" in lines[1]


def test_a_visible_scenario_on_boards_wholly_in_view_says_why_it_has_no_rows(tmp_path, tiny_suite):
    suite = tmp_path / "visible.toml"  # the tiny suite's dataset (rendered once for the module), scored visible
    suite.write_text(tiny_suite.read_text().replace('subset = "outer4"', 'subset = "visible"'))
    result = _regress("--suite", str(suite), "--baseline", str(tmp_path / "b.json"), "--update-baseline")
    assert result.exit_code == 2 and "Traceback" not in result.output and not (tmp_path / "b.json").exists()
    assert "scenario 'four' scores subset 'visible', but classic × perspective on dataset 'spread'" in result.output
    assert "visible rows exist only where a detection found some of the corners" in result.output, result.output
    assert "no item was scored ok" not in result.output


def test_a_scenario_on_partial_views_says_they_are_scored_as_visible():
    from checkerpose.eval.regress import RegressError, _none_ok_note, check_baseline_values, refuse_empty_subset

    def row(subset, ok, reason=""):
        return {"detector": "charuco", "estimator": "perspective", "subset": subset, "ok": ok, "reason": reason}

    with pytest.raises(RegressError, match=r"has no row of that subset \(visible: 2 of 2 ok\): partial views are"):
        refuse_empty_subset([row("visible", True)] * 2, "partial-all", "vis", "charuco", "perspective", "all")
    refuse_empty_subset([row("all", False, "x")], "s", "d", "charuco", "perspective", "all")  # rows: no refusal
    incomplete = "subset all incomplete: corner 3 in view not found (40 of 48 found: scored as subset visible)"
    note = _none_ok_note([row("all", False, incomplete)] * 2 + [row("visible", True)] * 2, "perspective", "all")
    assert note.startswith(f"2× {incomplete}") and "partial views are scored as subset visible" in note
    assert _none_ok_note([row("all", True)], "perspective", "all") == ""
    with pytest.raises(RegressError, match=r"Why no item was scored ok: scenario partial-all: 2× subset all"):
        check_baseline_values("b.json", {"partial-all": {"mean_rot_err_deg": math.inf}}, notes={"partial-all": note})


def test_a_detector_that_finds_nothing_is_not_an_empty_subset_refusal():
    from checkerpose.eval.regress import refuse_empty_subset

    detector_only = [{"detector": "nothing", "estimator": "", "subset": "", "ok": False, "reason": "no board"}]
    refuse_empty_subset(detector_only, "s", "d", "nothing", "perspective", "visible")  # inf metrics, as before
