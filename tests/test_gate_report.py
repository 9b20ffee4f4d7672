"""The gate's seed-to-seed spread, its tolerances, and its reports for people: regress --html and --summary.

One tiny suite (tests/_gate_suite.py: 2 items of 160 × 120) is rendered at its 3 seeds once for the module;
its baseline is made once with --update-baseline, and one candidate run (the 0.3 px biased detector) writes
the HTML report and the summary the tests read.
"""

from __future__ import annotations

import base64
import json
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from _gate_suite import FAIL_ONCE_VARIABLE, TINY_SCENARIOS, TINY_SUITE, TINY_TOLERANCES, module_cache, write_tiny_suite
from _helpers import html_tables
from click.testing import CliRunner

from checkerpose.eval import gate_report
from checkerpose.eval import regress as gate
from checkerpose.eval.cli import main
from checkerpose.eval.config import Tolerance, load, parse_dataset, parse_suite

EARLIER_STEP = "## An earlier step's summary\n\nkept | as it was\n"


#: One render cache for the module: each suite is rendered once.
cache = pytest.fixture(autouse=True, scope="module", name="cache")(module_cache)


def _regress(*args):
    return CliRunner().invoke(main, ["regress", *args])


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The tiny suite, its baseline (made by --update-baseline) and one biased candidate's reports."""
    folder = tmp_path_factory.mktemp("gate")
    suite = write_tiny_suite(folder)
    baseline = folder / "spread_baseline.json"
    update = _regress("--suite", str(suite), "--update-baseline")
    assert update.exit_code == 0, update.output
    html, summary, junit = folder / "gate.html", folder / "summary.md", folder / "gate.xml"
    summary.write_text(EARLIER_STEP, encoding="utf-8")
    candidate = _regress(
        "--suite",
        str(suite),
        "--detector",
        "plugins_for_tests:biased",
        *("--html", str(html), "--summary", str(summary), "--junit", str(junit)),
    )
    assert candidate.exit_code == 1, candidate.output
    return SimpleNamespace(
        folder=folder,
        suite=suite,
        baseline=json.loads(baseline.read_text()),
        update=update.output,
        output=candidate.output,
        html=html.read_text(encoding="utf-8"),
        summary=summary.read_text(encoding="utf-8"),
        junit=junit,
    )


def _expected_limit(baseline: dict, scenario: str, metric: str) -> float:
    """baseline · (1 + rtol) + atol + k · spread, from the suite's tolerances as written by hand."""
    rtol, atol, k = TINY_TOLERANCES[metric]
    value = baseline["metrics"][scenario][metric]
    return value * (1 + rtol) + atol + k * baseline["spread"][scenario][metric]


# --- the spread: the sample standard deviation of each seed's own results ------------------------------------


def _metrics_of_rows(rows: list[dict], items: list[str], subset: str) -> dict[str, float]:
    """The gate's five metrics of one scenario, from its results rows, with numpy (not the gate's code)."""
    scored = {r["item"]: r for r in rows if r["subset"] == subset and r["estimator"] == "perspective"}
    good = [r for r in scored.values() if r["ok"]]
    rms = {r["item"]: r["corner_rms_px"] for r in rows if r["corner_rms_px"] is not None}
    rot = np.array([r["rot_err_deg"] for r in good])
    return {
        "mean_rot_err_deg": float(np.mean(rot)),
        "p95_rot_err_deg": float(np.percentile(rot, 95)),
        "mean_trans_err_mm": float(np.mean([r["trans_err_mm"] for r in good])),
        "failure_rate": 1.0 - len(good) / len(items),
        "corner_rms_px": float(np.mean([rms[i] for i in items])),
    }


def test_the_spread_is_the_sample_std_of_the_metrics_of_each_seeds_own_renders(made, tmp_path):
    from checkerpose.eval.dataset import generate
    from checkerpose.eval.items import find_items
    from checkerpose.eval.run import run

    own_seed = tomllib.loads(TINY_SUITE)["dataset"]["seed"]
    derived = [int(np.random.SeedSequence([own_seed, k]).generate_state(1, dtype=np.uint32)[0]) for k in (1, 2)]
    assert made.baseline["schema"] == "checkerpose.baseline/2"
    assert made.baseline["spread_seeds"] == {s: [own_seed, *derived] for s in TINY_SCENARIOS}
    per_seed = []
    for seed in [own_seed, *derived]:  # rendered here again, scored by run(): nothing of the gate's
        raw = dict(tomllib.loads(TINY_SUITE)["dataset"], seed=seed)
        assert not generate(parse_dataset(raw), tmp_path / str(seed))
        items = find_items(tmp_path / str(seed))
        rows = run(items, ["classic"], ["perspective"])
        per_seed.append({s: _metrics_of_rows(rows, [i.name for i in items], sub) for s, sub in TINY_SCENARIOS.items()})
    for scenario in TINY_SCENARIOS:
        for metric in TINY_TOLERANCES:
            values = [measured[scenario][metric] for measured in per_seed]
            assert made.baseline["metrics"][scenario][metric] == pytest.approx(values[0], rel=1e-12, abs=1e-15)
            spread = made.baseline["spread"][scenario][metric]
            assert spread == pytest.approx(np.std(values, ddof=1), rel=1e-9, abs=1e-15), (scenario, metric)
    assert made.baseline["spread"]["all"]["mean_rot_err_deg"] > 0  # the seeds' poses differ: a spread to measure
    assert "seed-to-seed spread (sample standard deviation over 3 seeds):" in made.update


def test_each_check_states_its_limit_of_rtol_atol_and_a_multiple_of_the_spread(made):
    texts = {}
    from xml.etree import ElementTree

    for case in ElementTree.parse(made.junit).getroot().iter("testcase"):
        failure = case.find("failure")
        texts[(case.get("classname"), case.get("name"))] = (
            failure.text if failure is not None else case.find("system-out").text
        )
    for scenario in TINY_SCENARIOS:
        for metric in TINY_TOLERANCES:
            text = texts[(f"spread.{scenario}", metric)]
            limit = float(re.search(r"\(limit ([\d.e+-]+):", text)[1])
            assert limit == pytest.approx(_expected_limit(made.baseline, scenario, metric), rel=1e-5)
            spread = float(re.search(r"seed-to-seed spread ([\d.e+-]+) over 3 seeds", text)[1])
            assert spread == pytest.approx(made.baseline["spread"][scenario][metric], rel=2e-3, abs=1e-12)
    assert "3 × spread" in texts[("spread.all", "mean_rot_err_deg")]
    assert "atol 0.002, 2 × spread" in texts[("spread.all", "corner_rms_px")]


def test_the_true_spreads_range_is_the_chi_square_interval_of_the_seeds_degrees_of_freedom():
    # 3 seeds: 2 degrees of freedom, χ²₂ is exponential of mean 2, its quantile q is −2 ln(1 − q)
    low, high = gate_report.spread_range(3)
    assert low == pytest.approx(np.sqrt(2 / (-2 * np.log(0.025))), rel=1e-9)  # 0.5207
    assert high == pytest.approx(np.sqrt(2 / (-2 * np.log(0.975))), rel=1e-9)  # 6.285
    # any number of seeds: the interval covers the true σ of normal draws 95 % of the time (a simulation)
    draws = np.random.default_rng(7).normal(0.0, 1.0, size=(200_000, 5))
    s = draws.std(axis=1, ddof=1)
    low, high = gate_report.spread_range(5)
    assert np.mean((s * low <= 1.0) & (1.0 <= s * high)) == pytest.approx(0.95, abs=0.003)
    assert np.mean(1.0 > s * high) == pytest.approx(0.025, abs=0.002)  # each tail holds 2.5 %
    three = gate_report.spread_sentence(3)
    assert "with 3 seeds the true spread may be up to 6.3 times the measured one or 0.52 times it" in three
    assert "χ² with 2 degrees of freedom" in three and "k / 6.3 true ones" in three
    assert "with 10 seeds the true spread may be up to 1.8 times the measured one or 0.69 times it" in (
        gate_report.spread_sentence(10)
    )
    assert "seeds the true spread" not in gate_report.spread_sentence(0)  # unknown (a version-1 baseline)
    with pytest.raises(ValueError, match="at least 2 seeds, found 1"):
        gate_report.spread_range(1)


def test_the_limit_and_the_verdict_follow_the_tolerance_on_either_side_of_it(tmp_path):
    suite = load("suite", write_tiny_suite(tmp_path))
    values = dict.fromkeys(TINY_TOLERANCES, 1.0)
    spreads = dict.fromkeys(TINY_TOLERANCES, 0.1)
    baseline = {
        "schema": gate.BASELINE_SCHEMA,
        "metrics": {s: dict(values) for s in TINY_SCENARIOS},
        "spread": {s: dict(spreads) for s in TINY_SCENARIOS},
        "spread_seeds": {s: [1, 2, 3] for s in TINY_SCENARIOS},
    }
    for metric, (rtol, atol, k) in TINY_TOLERANCES.items():
        margin = rtol + atol + k * 0.1  # baseline 1, spread 0.1: worked out by hand
        for value, status in ((1 + margin + 1e-9, "regressed"), (1 + margin, "pass"), (1 - margin - 1e-9, "improved")):
            if margin == 0 and status == "pass":
                continue
            measured = {s: dict(values, **{metric: value}) for s in TINY_SCENARIOS}
            check = next(c for c in gate.compare(measured, baseline, suite) if c.metric == metric)
            assert check.limit == pytest.approx(1 + margin, abs=1e-12) and check.status == status, (metric, value)
            assert check.tolerance == Tolerance(rtol, atol, k) and check.spread == 0.1 and check.seeds == 3


def _version_1(made, folder: Path) -> Path:
    """The module's baseline as a ``checkerpose.baseline/1`` file (no spread, no spread seeds) in ``folder``."""
    old = {k: v for k, v in made.baseline.items() if k not in ("spread", "spread_seeds")}
    (folder / "old.json").write_text(json.dumps(dict(old, schema="checkerpose.baseline/1")))
    return folder / "old.json"


def test_a_version_1_baseline_with_explicit_margins_is_read_and_its_checks_say_the_spread_is_unknown(made, tmp_path):
    explicit = {metric: (rtol, atol, 0.0) for metric, (rtol, atol, _) in TINY_TOLERANCES.items()}
    text = TINY_SUITE
    for metric, (rtol, atol, _) in explicit.items():  # every spread term taken off, by hand
        text = re.sub(rf"^{metric} = .*$", f"{metric} = {{ rtol = {rtol}, atol = {atol} }}", text, flags=re.M)
    suite = parse_suite(tomllib.loads(text), "explicit.toml")
    assert all(t.spread == 0 for t in suite.tolerances.values())
    loaded = gate.load_baseline(_version_1(made, tmp_path), suite)
    checks = gate.compare(made.baseline["metrics"], loaded, suite)
    assert len(checks) == len(TINY_SCENARIOS) * len(TINY_TOLERANCES)
    for check in checks:
        rtol, atol, _ = explicit[check.metric]
        assert check.spread is None and check.seeds == 0 and check.status == "pass"
        assert check.limit == pytest.approx(check.baseline * (1 + rtol) + atol, rel=1e-12, abs=1e-15)
        assert "seed-to-seed spread unknown (a checkerpose.baseline/1 baseline records none)" in check.text
    broken = dict(made.baseline, spread={"all": made.baseline["spread"]["all"]})  # a /2 without one scenario's
    (tmp_path / "broken.json").write_text(json.dumps(broken))
    with pytest.raises(gate.RegressError, match="scenario 'four' lacks a spread"):
        gate.load_baseline(tmp_path / "broken.json", suite)


def test_a_version_1_baseline_is_refused_where_a_tolerance_is_a_multiple_of_the_spread(made, tmp_path):
    old = _version_1(made, tmp_path)
    suite = load("suite", made.suite)
    for refused in (
        lambda: gate.load_baseline(old, suite),
        lambda: gate.compare({}, json.loads(old.read_text()), suite),
    ):
        with pytest.raises(gate.RegressError) as error:  # never a spread term silently counted 0
            refused()
        assert "records no seed-to-seed spread (schema checkerpose.baseline/1)" in str(error.value)
        assert "all mean_rot_err_deg (3 × spread)" in str(error.value)
        assert "all p95_rot_err_deg" not in str(error.value)  # rtol and atol only: that one could be checked
    result = _regress("--suite", str(made.suite), "--baseline", str(old))
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert "update the baseline with --update-baseline so that it records the spread, or give those metrics rtol" in (
        result.output
    )
    update = _regress("--suite", str(made.suite), "--baseline", str(old), "--update-baseline")  # renders cached
    assert update.exit_code == 0 and "the old baseline was replaced without comparison" in update.output, update.output
    assert json.loads(old.read_text())["spread"] == made.baseline["spread"]


def test_a_spread_only_tolerance_against_a_spread_of_0_is_said_to_be_exact_and_warned_of(made, tmp_path):
    assert all(made.baseline["spread"][s]["failure_rate"] == 0 for s in TINY_SCENARIOS)  # no failure at any seed
    text = TINY_SUITE.replace("failure_rate = { rtol = 0.0, atol = 0.0 }", "failure_rate = { spread = 3.0 }")
    suite = tmp_path / "spread.toml"
    suite.write_text(text, encoding="utf-8")  # the same datasets: the module's cached renders
    update = _regress("--suite", str(suite), "--update-baseline")
    assert update.exit_code == 0, update.output
    warning = "the baseline's seed-to-seed spread is 0 for all failure_rate, four failure_rate, whose tolerance"
    assert warning in update.output and "give it an atol" in update.output
    summary = tmp_path / "s.md"
    result = _regress("--suite", str(suite), "--summary", str(summary), "--junit", str(tmp_path / "j.xml"))
    assert result.exit_code == 0 and warning in result.output, result.output
    junit = (tmp_path / "j.xml").read_text(encoding="utf-8")
    assert junit.count("failure_rate: 0 against baseline 0 (limit 0: 3 × spread = exact (spread 0);") == 2
    assert junit.count("exact (spread 0)") == 2  # not the metrics with a spread > 0
    rows = _summary_table(summary.read_text(encoding="utf-8"))
    assert {row[4] for row in rows if row[1] == "`failure_rate`"} == {"0 (exact: spread 0)"}
    assert not any("exact" in row[4] for row in rows if row[1] != "`failure_rate`")
    loaded = load("suite", suite)
    baseline = json.loads((tmp_path / "spread_baseline.json").read_text())
    measured = {s: dict(baseline["metrics"][s], failure_rate=1e-12) for s in TINY_SCENARIOS}
    checks = [c for c in gate.compare(measured, baseline, loaded) if c.metric == "failure_rate"]
    assert [(c.limit, c.status, c.exact_by_zero_spread) for c in checks] == [(0.0, "regressed", True)] * 2
    html = gate_report.render_html(gate_report.GateOutcome("spread", "regressed", checks), provenance={})
    (table,) = [t for t in html_tables(html) if t.section == "checks"]
    assert {row[7] for row in table.rows} == {"0 (exact: spread 0)"}


def test_a_scenarios_own_tolerance_replaces_the_suites_spread_multiple_too():
    raw = tomllib.loads(TINY_SUITE)
    raw["scenarios"][1]["tolerances"] = {"corner_rms_px": {"rtol": 0.5, "atol": 0.0}}
    raw["scenarios"][0]["tolerances"] = {"mean_rot_err_deg": {"spread": 1.5}}
    suite = parse_suite(raw, "spread.toml")
    assert suite.tolerances_of("four")["corner_rms_px"] == Tolerance(0.5, 0.0, 0.0)
    assert suite.tolerances_of("all")["corner_rms_px"] == Tolerance(0.0, 0.002, 2.0)
    assert suite.tolerances_of("all")["mean_rot_err_deg"] == Tolerance(0.0, 0.0, 1.5)


# --- the HTML report -----------------------------------------------------------------------------------------


def _junit_values(junit: Path) -> dict[tuple[str, str], float]:
    from xml.etree import ElementTree

    values = {}
    for case in ElementTree.parse(junit).getroot().iter("testcase"):
        node = case.find("failure") if case.find("failure") is not None else case.find("system-out")
        scenario = case.get("classname").removeprefix("spread.")
        values[(scenario, case.get("name"))] = float(re.search(r": ([\d.e+-]+) against baseline", node.text)[1])
    return values


def test_the_html_report_has_the_verdict_first_and_every_checks_numbers_in_cells(made):
    assert re.search(r'<p id="verdict" class="verdict regressed"><strong>(\d+) regressions</strong>', made.html)
    first_heading = made.html.index("<h2")
    assert made.html.index('id="verdict"') < first_heading  # the verdict before any table
    (table,) = [t for t in html_tables(made.html) if t.section == "checks"]
    assert table.header == [
        "scenario",
        "metric",
        "baseline",
        "candidate",
        "rtol",
        "atol",
        "k (× spread)",
        "limit",
        "spread",
        "seeds",
        "verdict",
    ]
    candidate = _junit_values(made.junit)
    assert len(table.rows) == len(TINY_SCENARIOS) * len(TINY_TOLERANCES) == len(candidate)
    for row in table.rows:
        cells = dict(zip(table.header, row, strict=True))
        scenario, metric = cells["scenario"], cells["metric"]
        rtol, atol, k = TINY_TOLERANCES[metric]
        assert float(cells["baseline"]) == pytest.approx(made.baseline["metrics"][scenario][metric], rel=5e-4)
        assert float(cells["candidate"]) == pytest.approx(candidate[(scenario, metric)], rel=5e-4, abs=1e-12)
        assert (float(cells["rtol"]), float(cells["atol"]), float(cells["k (× spread)"])) == (rtol, atol, k)
        assert float(cells["limit"]) == pytest.approx(_expected_limit(made.baseline, scenario, metric), rel=5e-4)
        assert float(cells["spread"]) == pytest.approx(made.baseline["spread"][scenario][metric], rel=5e-4, abs=1e-12)
        assert cells["seeds"] == "3"
        value, reference = candidate[(scenario, metric)], made.baseline["metrics"][scenario][metric]
        margin = _expected_limit(made.baseline, scenario, metric) - reference
        expected = "regressed" if value > reference + margin else "improved" if value < reference - margin else "pass"
        assert cells["verdict"] == expected, (scenario, metric)
    verdicts = {(r[0], r[1]): r[-1] for r in table.rows}
    assert verdicts[("all", "corner_rms_px")] == verdicts[("four", "corner_rms_px")] == "regressed"  # 0.3 px
    note = re.sub(r"\s+", " ", made.html[made.html.index('id="spread-note"') :].split("</p>")[0])
    for words in (
        "seed-to-seed spread",
        "not run-to-run noise",
        "k · σ is a chosen effect size",
        "with 3 seeds the true spread may be up to 6.3 times the measured one or 0.52 times it",  # the baseline's 3
    ):
        assert words in note and " ".join(words.split()) in " ".join(made.summary.split()), words
    assert "factor of 2" not in made.html + made.summary and "conservative" not in made.html + made.summary
    assert "content=\"default-src 'none'; img-src data:; style-src 'unsafe-inline'\"" in made.html
    assert "<script" not in made.html and "http://" not in made.html and "https://" not in made.html
    (provenance,) = [t for t in html_tables(made.html) if t.section == "provenance"]
    named = {row[0]: row[1] for row in provenance.rows}
    assert named["candidate detector"] == "plugins_for_tests:biased" and named["baseline detector"] == "classic"
    assert named["candidate estimator"] == "perspective" and named["suite"] == "spread" and "checkerpose" in named


def test_the_html_report_shows_each_scenarios_worst_items_with_their_corners(made):
    sections = made.html.split('<h3 class="scenario">')[1:]
    assert [s.split("<", 1)[0] for s in sections] == list(TINY_SCENARIOS)
    for section in sections:
        images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', section)
        captions = re.findall(r"<figcaption>([^<]*)</figcaption>", section)
        assert len(images) == len(captions) == 2  # both items, the worse first
        errors = [float(re.search(r"δθ ([\d.]+)°", c)[1]) for c in captions]
        assert errors == sorted(errors, reverse=True)
        thumb = cv2.imdecode(np.frombuffer(base64.b64decode(images[0]), np.uint8), cv2.IMREAD_COLOR)
        assert thumb is not None and max(thumb.shape[:2]) <= gate_report.THUMBNAIL_SIDE
        blue, green, red = (thumb[..., c].astype(int) for c in range(3))
        assert ((green - red > 60) & (green - blue > 30)).any()  # the true corners' rings (green)
        assert ((red - green > 60) | (blue - green > 60)).any()  # the detected corners' dots


def test_an_item_whose_detection_failed_is_the_first_thumbnail_of_each_scenario(made, tmp_path, monkeypatch):
    monkeypatch.setenv(FAIL_ONCE_VARIABLE, str(tmp_path / "failed-once"))
    html = tmp_path / "failed.html"
    result = _regress("--suite", str(made.suite), "--detector", "_gate_suite:fails_first_call", "--html", str(html))
    assert result.exit_code == 1 and "failure_rate" in result.output, result.output  # 1 of 2 items failed
    sections = html.read_text(encoding="utf-8").split('<h3 class="scenario">')[1:]
    assert len(sections) == len(TINY_SCENARIOS)
    for section in sections:
        images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', section)
        captions = re.findall(r"<figcaption>([^<]*)</figcaption>", section)
        assert len(images) == len(captions) == 2, captions  # the failed item and the other one, once each
        assert captions[0].endswith(": failed: failed on purpose") and "δθ" in captions[1]
        assert captions[0].split(" — ")[0] != captions[1].split(" — ")[0]
        thumb = cv2.imdecode(np.frombuffer(base64.b64decode(images[0]), np.uint8), cv2.IMREAD_COLOR)
        blue, green, red = (thumb[..., c].astype(int) for c in range(3))
        assert ((green - red > 60) & (green - blue > 30)).any()  # its true corners, and no detected ones:
        assert not ((red - green > 60) | (blue - green > 60)).any()


def test_the_html_report_escapes_every_name():
    hostile = '<script>alert(1)</script>"><img src=x onerror=alert(2)>'
    check = gate.Check(hostile, "corner_rms_px", 0.5, 0.01, 0.02, "regressed", Tolerance(0.1, 0.002, 3.0), 0.001, 3)
    outcome = gate_report.GateOutcome(
        hostile,
        "regressed",
        [check],
        methods={"detector": hostile, "estimator": "perspective", "pipeline": hostile},
        baseline_file=hostile,
        baseline_methods={"detector": hostile},
    )
    html = gate_report.render_html(outcome, provenance={"checkerpose": hostile})
    assert "<script" not in html and "<img src=x" not in html and "onerror=alert(2)>" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    (table,) = [t for t in html_tables(html) if t.section == "checks"]
    assert table.rows[0][:4] == [hostile, "corner_rms_px", "0.01", "0.5"]  # the name, read back as text


# --- the Markdown summary ------------------------------------------------------------------------------------


def _summary_table(text: str) -> list[list[str]]:
    lines = [line for line in text.splitlines() if line.startswith("|")]
    assert lines[1].startswith("|---")
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]


def test_the_summary_is_appended_with_a_verdict_and_a_table_regressions_first(made):
    assert made.summary.startswith(EARLIER_STEP)  # the earlier step's summary kept, ours after it
    ours = made.summary[len(EARLIER_STEP) :]
    heading = next(line for line in ours.splitlines() if line.strip())
    assert re.fullmatch(r"### ❌ checkerpose regress spread: \d+ regressions", heading)
    rows = _summary_table(ours)
    assert len(rows) == len(TINY_SCENARIOS) * len(TINY_TOLERANCES)
    verdicts = [row[-1].strip("*") for row in rows]
    first_not_regressed = verdicts.index(next(v for v in verdicts if v != "regressed"))
    assert set(verdicts[:first_not_regressed]) == {"regressed"} and "regressed" not in verdicts[first_not_regressed:]
    candidate = _junit_values(made.junit)
    for scenario_cell, metric_cell, baseline, value, limit, spread, _ in rows:
        scenario, metric = scenario_cell.strip("`"), metric_cell.strip("`")
        assert float(baseline) == pytest.approx(made.baseline["metrics"][scenario][metric], rel=5e-4)
        assert float(value) == pytest.approx(candidate[(scenario, metric)], rel=5e-4, abs=1e-12)
        assert float(limit) == pytest.approx(_expected_limit(made.baseline, scenario, metric), rel=5e-4)
        assert float(spread) == pytest.approx(made.baseline["spread"][scenario][metric], rel=5e-4, abs=1e-12)


def test_a_new_summary_file_is_created_and_a_name_cannot_break_its_table(tmp_path):
    hostile = "a|b`<b>x</b>\nnext"
    check = gate.Check(hostile, "failure_rate", 0.0, 0.0, 0.0, "pass")
    outcome = gate_report.GateOutcome("s", "passed", [check], methods={"detector": "d", "estimator": "e"})
    gate_report.write_summary(tmp_path / "new.md", outcome)
    text = (tmp_path / "new.md").read_text(encoding="utf-8")
    assert text.splitlines()[0] == "### ✅ checkerpose regress s: passed"
    (row,) = [line for line in text.splitlines() if line.startswith("| `")]
    assert row == r"| `a\|b'<b>x</b> next` | `failure_rate` | 0 | 0 | 0 | unknown | pass |"  # a code span
    assert [p for p in tmp_path.iterdir()] == [tmp_path / "new.md"]  # no temporary file left


# --- on an error, and the paths ------------------------------------------------------------------------------


def test_an_error_writes_both_reports_saying_what_failed(made, tmp_path):
    (tmp_path / "b.json").write_text("{not json")
    html, summary = tmp_path / "gate.html", tmp_path / "summary.md"
    result = _regress(
        "--suite",
        str(made.suite),
        "--baseline",
        str(tmp_path / "b.json"),
        "--html",
        str(html),
        "--summary",
        str(summary),
    )
    assert result.exit_code == 2 and "malformed baseline" in result.output, result.output
    page, text = html.read_text(encoding="utf-8"), summary.read_text(encoding="utf-8")
    assert '<p id="verdict" class="verdict error"><strong>error</strong>' in page and "malformed baseline" in page
    assert text.startswith("### ❌ checkerpose regress spread: error") and "malformed baseline" in text
    assert "passed" not in page.split("<body>")[1] and "passed" not in text


def test_a_broken_plugin_writes_every_check_as_an_error(made, tmp_path):
    summary = tmp_path / "summary.md"
    result = _regress("--suite", str(made.suite), "--detector", "plugins_for_tests:raises", "--summary", str(summary))
    assert result.exit_code == 2, result.output
    rows = _summary_table(summary.read_text(encoding="utf-8"))
    assert len(rows) == 10 and {row[-1] for row in rows} == {"**error**"}
    assert {row[3] for row in rows} == {"—"}  # nothing measured
    assert "boom from the detector plugin" in summary.read_text(encoding="utf-8")


def test_an_html_path_holding_another_file_is_refused_before_anything_is_measured(made, tmp_path, monkeypatch):
    mine = tmp_path / "mine.html"
    mine.write_text("<html><body>my own page</body></html>")

    def measure(*args, **kwargs):
        raise AssertionError("measured")

    monkeypatch.setattr(gate, "measure", measure)
    result = _regress("--suite", str(made.suite), "--html", str(mine), "--summary", str(tmp_path / "s.md"))
    assert result.exit_code == 2 and "measured" not in result.output, result.output
    assert f"--html {mine} exists and is not an HTML report written by checkerpose regress" in result.output
    assert mine.read_text() == "<html><body>my own page</body></html>"
    summary = (tmp_path / "s.md").read_text(encoding="utf-8")  # the summary is safe: written, with the error
    assert summary.startswith("### ❌ checkerpose regress spread: error")
    assert "is not an HTML report written by checkerpose regress" in summary and "passed" not in summary
    missing = _regress("--suite", str(made.suite), "--summary", str(tmp_path / "no" / "s.md"))
    assert missing.exit_code == 2 and "cannot write --summary" in missing.output and "does not exist" in missing.output
    gate_report.check_html_path(made.folder / "gate.html")  # the gate's own report is replaced


def _passed_page(path: Path) -> None:
    """A report of an earlier run that passed, as the gate writes it."""
    gate_report.write_html(path, gate_report.GateOutcome("spread", "passed", methods={"detector": "classic"}))
    assert '<p id="verdict" class="verdict passed">' in path.read_text(encoding="utf-8")


def test_a_refused_summary_still_replaces_an_earlier_passed_html_report(made, tmp_path):
    html = tmp_path / "g.html"
    _passed_page(html)
    result = _regress("--suite", str(made.suite), "--html", str(html), "--summary", str(made.suite))
    assert result.exit_code == 2 and f"--summary {made.suite} is the suite file too" in result.output, result.output
    page = html.read_text(encoding="utf-8")
    assert '<p id="verdict" class="verdict error"><strong>error</strong>' in page and "the suite file too" in page
    assert "passed" not in page.split("<body>")[1]
    assert made.suite.read_text(encoding="utf-8") == TINY_SUITE  # the suite file untouched


def test_an_earlier_html_report_that_cannot_be_replaced_is_said_not_to_be_this_runs(made, tmp_path):
    html = tmp_path / "g.html"
    _passed_page(html)
    before = html.read_bytes()
    result = _regress("--suite", str(made.suite), "--html", str(html), "--summary", str(html))
    assert result.exit_code == 2 and f"--html {html} is --summary too" in result.output, result.output
    assert f"warning: {html} holds an earlier run's report, not this run's" in result.output
    assert html.read_bytes() == before  # the path is --summary's too: neither written


def test_an_html_report_that_cannot_be_written_leaves_no_earlier_verdict(made, tmp_path, monkeypatch):
    html = tmp_path / "g.html"
    _passed_page(html)
    render = gate_report.render_html

    def fails_but_in_progress(outcome, provenance=None):
        if outcome.verdict != "running":
            raise RuntimeError("no room left")
        return render(outcome, provenance)

    (tmp_path / "b.json").write_text("{not json")
    arguments = ("--suite", str(made.suite), "--baseline", str(tmp_path / "b.json"), "--html", str(html))
    monkeypatch.setattr(gate_report, "render_html", fails_but_in_progress)
    result = _regress(*arguments)
    assert result.exit_code == 2 and "cannot write" in result.output and "no room left" in result.output
    assert f"removed {html}: it did not hold this run's verdict" in result.output and not html.exists()
    monkeypatch.setattr(gate_report, "render_html", render)
    _passed_page(html)
    monkeypatch.setattr(gate_report, "render_html", lambda *args, **kwargs: 1 / 0)  # not even "in progress"
    result = _regress(*arguments)
    assert result.exit_code == 2 and f"removed {html}: it did not hold this run's verdict" in result.output
    assert not html.exists()


def test_the_page_written_before_measuring_says_in_progress_never_passed(made, tmp_path, monkeypatch):
    html = tmp_path / "g.html"
    _passed_page(html)
    seen = []

    def measure(*args, **kwargs):
        seen.append(html.read_text(encoding="utf-8"))
        raise KeyboardInterrupt

    monkeypatch.setattr(gate, "measure", measure)
    result = _regress("--suite", str(made.suite), "--html", str(html))
    assert result.exit_code == 130 and len(seen) == 1, result.output
    assert '<p id="verdict" class="verdict running"><strong>in progress</strong>' in seen[0]
    assert "passed" not in seen[0].split("<body>")[1]
    page = html.read_text(encoding="utf-8")
    assert '<p id="verdict" class="verdict error">' in page and "interrupted: interrupted" not in page


def test_an_error_check_shows_the_baselines_spread_and_the_kind_once(made, tmp_path):
    summary = tmp_path / "summary.md"
    result = _regress("--suite", str(made.suite), "--detector", "plugins_for_tests:raises", "--summary", str(summary))
    assert result.exit_code == 2, result.output
    text = summary.read_text(encoding="utf-8")
    assert "plugin error: plugin error" not in text and "plugin error: " in text
    for scenario_cell, metric_cell, baseline, value, limit, spread, verdict in _summary_table(text):
        scenario, metric = scenario_cell.strip("`"), metric_cell.strip("`")
        assert verdict == "**error**" and value == limit == "—"
        assert float(baseline) == pytest.approx(made.baseline["metrics"][scenario][metric], rel=5e-4)
        assert float(spread) == pytest.approx(made.baseline["spread"][scenario][metric], rel=5e-4, abs=1e-12)


def test_the_gates_html_report_loads_offline_without_console_errors(made):
    from _helpers import offline_chromium

    page_file = made.folder / "gate.html"
    with offline_chromium() as browser:
        page = browser.new_page()
        messages = []
        page.on("console", lambda message: messages.append(message.text))
        page.on("pageerror", lambda error: messages.append(str(error)))
        page.goto(page_file.resolve().as_uri())
        assert (
            page.locator("#verdict")
            .inner_text()
            .startswith(f"{len(re.findall('regressed</td>', made.html))} regressions")
        )
        images = page.eval_on_selector_all("img", "nodes => nodes.map(n => n.naturalWidth > 0)")
    assert images and all(images) and messages == []


@pytest.mark.parametrize(
    "outputs, message",
    [
        (["--junit", "{f}/same", "--html", "{f}/same"], "--html {f}/same is --junit too"),
        (["--summary", "{f}/spread_baseline.json"], "--summary {f}/spread_baseline.json is the baseline too"),
        (["--html", "{f}/spread.toml"], "is not an HTML report written by checkerpose regress"),
    ],
)
def test_an_output_at_another_outputs_or_an_inputs_path_is_refused_and_nothing_is_written(made, outputs, message):
    before = {p: p.read_bytes() for p in made.folder.iterdir() if p.is_file()}
    result = _regress("--suite", str(made.suite), *[o.format(f=made.folder) for o in outputs])
    assert result.exit_code == 2 and message.format(f=made.folder) in result.output, result.output
    assert {p: p.read_bytes() for p in made.folder.iterdir() if p.is_file()} == before


@pytest.mark.parametrize("suite_text", [None, "name = [\n"], ids=["unknown suite", "malformed suite"])
def test_a_summary_at_an_input_is_refused_even_where_the_suite_does_not_load(made, tmp_path, suite_text):
    """Before the suite loads, the inputs already known: --baseline, and --suite where it is a file."""
    baseline = tmp_path / "victim.json"
    baseline.write_text(json.dumps(made.baseline), encoding="utf-8")
    if suite_text is None:  # no such suite: the summary is checked against the baseline given
        suite, victim, what = tmp_path / "nosuch.toml", baseline, "the baseline"
    else:  # a malformed suite file: against the suite file itself
        suite, victim, what = tmp_path / "bad.toml", tmp_path / "bad.toml", "the suite file"
        suite.write_text(suite_text, encoding="utf-8")
    before = victim.read_bytes()
    html = tmp_path / "g.html"
    result = _regress(
        *("--suite", str(suite), "--baseline", str(baseline), "--summary", str(victim), "--html", str(html))
    )
    assert result.exit_code == 2 and f"--summary {victim} is {what} too" in result.output, result.output
    assert victim.read_bytes() == before and "Traceback" not in result.output
    assert f"--summary {victim} is {what} too" in html.read_text(encoding="utf-8")  # the safe output says why


# --- outputs that cannot be written: refused before measuring, or exit 2 naming the option when late ---------


def _deny_writing(monkeypatch, *denied: Path) -> None:
    """``os.access`` says no to writing in (or to) each of ``denied``: a read-only folder or file, as the gate
    checks it, for any user (root included, whom chmod does not stop)."""
    import os

    access = os.access
    refused = {str(Path(p).resolve()) for p in denied}

    def fake(path, mode, *args, **kwargs):
        if mode & os.W_OK and str(Path(path).resolve()) in refused:
            return False
        return access(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", fake)


def _never_measured(monkeypatch) -> None:
    def measure(*args, **kwargs):
        raise AssertionError("measured")

    monkeypatch.setattr(gate, "measure", measure)


@pytest.mark.parametrize("option", ["--junit", "--html", "--summary"])
def test_an_output_in_a_read_only_folder_is_refused_naming_it_before_measuring(made, tmp_path, monkeypatch, option):
    locked = tmp_path / "ro"
    locked.mkdir()
    target = locked / "out.file"
    others = {"--junit": tmp_path / "j.xml", "--html": tmp_path / "g.html", "--summary": tmp_path / "s.md"}
    others[option] = target
    _deny_writing(monkeypatch, locked)
    _never_measured(monkeypatch)
    result = _regress("--suite", str(made.suite), *[w for o, p in others.items() for w in (o, str(p))])
    assert result.exit_code == 2 and "measured" not in result.output, result.output
    assert f"cannot write {option} {target}: the folder {locked} is not writable (permission denied)" in result.output
    assert "Traceback" not in result.output and ".tmp" not in result.output and not target.exists()
    for other, path in others.items():  # the others are written, saying why the gate stopped
        if other != option:
            assert "not writable" in path.read_text(encoding="utf-8")


def _junit_root(path: Path):
    from xml.etree import ElementTree

    return ElementTree.parse(path).getroot()


def test_a_read_only_summary_file_is_refused_as_it_would_be_appended_to(made, tmp_path, monkeypatch):
    summary = tmp_path / "s.md"
    summary.write_text(EARLIER_STEP, encoding="utf-8")
    _deny_writing(monkeypatch, summary)
    _never_measured(monkeypatch)
    result = _regress("--suite", str(made.suite), "--summary", str(summary))
    assert result.exit_code == 2, result.output
    assert f"cannot write --summary {summary}: the file is read-only (permission denied)" in result.output
    assert summary.read_text(encoding="utf-8") == EARLIER_STEP


def test_a_junit_folder_read_only_for_the_process_is_refused_in_a_real_run(made, tmp_path):
    """The same refusal without a monkeypatch: a folder of mode 555, and, for root, the capabilities that
    ignore it dropped (setpriv), as the CLI fuzzer ran it."""
    import os
    import shutil
    import subprocess
    import sys

    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o555)
    command = [sys.executable, "-c", "from checkerpose.eval.cli import main; main()", "regress"]
    command += ["--suite", str(made.suite), "--junit", str(locked / "j.xml"), "--summary", str(tmp_path / "s.md")]
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:  # root without setpriv: the monkeypatched tests above stand
            return
        drop = "-dac_override,-fowner"
        command = ["setpriv", f"--bounding-set={drop}", f"--inh-caps={drop}", *command]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    finally:
        locked.chmod(0o755)
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"cannot write --junit {locked / 'j.xml'}: the folder {locked} is not writable" in done.stderr
    assert "Traceback" not in done.stderr and list(locked.iterdir()) == []
    assert "not writable" in (tmp_path / "s.md").read_text(encoding="utf-8")


def test_a_junit_file_that_fails_late_is_exit_2_naming_it_and_the_other_reports_are_written(
    made, tmp_path, monkeypatch
):
    def fails(checks, path, suite, force=True):
        raise PermissionError(13, "Permission denied", str(Path(path).with_name(".j.82i0mkl4.tmp.xml")))

    monkeypatch.setattr(gate, "write_junit", fails)
    junit, html, summary = tmp_path / "j.xml", tmp_path / "g.html", tmp_path / "s.md"
    result = _regress(
        "--suite", str(made.suite), *("--junit", str(junit), "--html", str(html), "--summary", str(summary))
    )
    assert result.exit_code == 2, result.output  # never 1 (a regression) nor a traceback
    assert f"cannot write --junit {junit}: Permission denied" in result.output
    assert "Traceback" not in result.output and ".tmp" not in result.output and not junit.exists()
    assert "no regression" not in result.output
    text, page = summary.read_text(encoding="utf-8"), html.read_text(encoding="utf-8")
    # exit 2 is an error: no report reads as a pass, each says the checks passed and which output was lost
    assert text.startswith("### ❌ checkerpose regress spread: error\n") and "✅" not in text
    lost = f"the gate passed its checks but could not write --junit {junit}: Permission denied"
    assert gate_report._md(lost) in text  # its _ escaped
    assert "<title>checkerpose regress spread — error</title>" in page and "passed</title>" not in page
    assert f'<p id="verdict" class="verdict error"><strong>error</strong> — {lost}; this is neither' in page
    rows = _summary_table(text)  # the measured checks kept, not turned into errors
    assert len(rows) == len(TINY_SCENARIOS) * len(TINY_TOLERANCES) and {row[-1] for row in rows} == {"pass"}


def test_a_summary_that_fails_late_turns_the_html_report_written_before_it_into_an_error(made, tmp_path, monkeypatch):
    def fails(path, outcome):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(gate_report, "write_summary", fails)
    html, summary = tmp_path / "g.html", tmp_path / "s.md"
    result = _regress("--suite", str(made.suite), "--html", str(html), "--summary", str(summary))
    assert result.exit_code == 2 and f"cannot write --summary {summary}: Permission denied" in result.output
    page = html.read_text(encoding="utf-8")
    assert "<title>checkerpose regress spread — error</title>" in page
    assert f"the gate passed its checks but could not write --summary {summary}: Permission denied" in page


def test_an_output_lost_after_a_regression_or_an_error_keeps_that_verdict():
    check = gate.Check("all", "failure_rate", 0.5, 0.0, 0.0, "regressed", Tolerance())
    regressed = gate_report.GateOutcome("s", "regressed", [check])
    kept = gate_report.with_outputs_lost(regressed, ["cannot write --junit j.xml: full"])
    assert (kept.verdict, kept.headline, kept.notes) == (
        "regressed",
        "1 regression",
        ["cannot write --junit j.xml: full"],
    )
    assert gate_report.with_outputs_lost(regressed, []) is regressed
    rewritten = gate_report.GateOutcome("s", "rewritten", [], baseline_file="b.json")
    error = gate_report.with_outputs_lost(rewritten, ["cannot write --html g.html: full"])
    assert error.verdict == "error" and error.measured
    assert error.sentence.startswith("the gate rewrote the baseline b.json but could not write --html g.html: full")


# --- --update-baseline: the reports say old → new, never the new baseline against itself --------------------


def test_update_baseline_reports_say_old_to_new_and_the_junit_says_rewritten(made, tmp_path):
    baseline = tmp_path / "b.json"
    baseline.write_text(json.dumps(made.baseline), encoding="utf-8")
    junit, html, summary = tmp_path / "j.xml", tmp_path / "g.html", tmp_path / "s.md"
    result = _regress(
        *("--suite", str(made.suite), "--baseline", str(baseline), "--detector", "plugins_for_tests:biased"),
        *("--update-baseline", "--junit", str(junit), "--html", str(html), "--summary", str(summary)),
    )
    assert result.exit_code == 0, result.output
    new = json.loads(baseline.read_text())
    text = summary.read_text(encoding="utf-8")
    assert text.startswith("### 📝 checkerpose regress spread: baseline rewritten")
    assert "| scenario | metric | old baseline | new baseline | new limit | new spread | verdict |" in text
    rows = _summary_table(text)
    assert len(rows) == 10 and {row[-1] for row in rows} == {"rewritten"}
    for scenario_cell, metric_cell, old, value, limit, spread, _ in rows:
        scenario, metric = scenario_cell.strip("`"), metric_cell.strip("`")
        assert float(old) == pytest.approx(made.baseline["metrics"][scenario][metric], rel=5e-4, abs=1e-12)
        assert float(value) == pytest.approx(new["metrics"][scenario][metric], rel=5e-4, abs=1e-12)
        assert float(limit) == pytest.approx(_expected_limit(new, scenario, metric), rel=5e-4, abs=1e-12)
        assert float(spread) == pytest.approx(new["spread"][scenario][metric], rel=5e-4, abs=1e-12)
    moved = [r for r in rows if r[1] == "`corner_rms_px`"]
    assert all(float(r[3]) > float(r[2]) + 0.1 for r in moved)  # 0.3 px of bias: the old value is not the new
    page = html.read_text(encoding="utf-8")
    assert '<p id="verdict" class="verdict rewritten"><strong>baseline rewritten</strong>' in page
    assert "<th>old baseline</th><th>new baseline</th>" in page and 'class="status">pass<' not in page
    root = _junit_root(junit)
    cases = list(root.iter("testcase"))
    assert root.get("name") == "checkerpose regress spread" and len(cases) == 10 and root.get("failures") == "0"
    for case in cases:
        out = case.find("system-out").text
        scenario, metric = case.get("classname").split(".", 1)[1], case.get("name")
        old, value = made.baseline["metrics"][scenario][metric], new["metrics"][scenario][metric]
        assert out.startswith(f"rewritten: {scenario} {metric}: baseline rewritten, {old:.6g} → {value:.6g}")


# --- worded messages ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda b: b["spread"]["all"].update(corner_rms_px=-0.1),
            "scenario 'all': expected the spread of each metric to be a finite number ≥ 0, found corner_rms_px = -0.1",
        ),
        (
            lambda b: b.update(spread_seeds=1),
            "expected spread_seeds to be an object of scenario names to the 2 or more integer seeds each spread "
            "was measured at, found 1 (a number)",
        ),
        (lambda b: b["spread_seeds"].update(all=[11]), "found 1 seed(s), [11]"),
    ],
)
def test_a_malformed_spread_names_the_scenario_the_metric_and_the_value(made, tmp_path, edit, message):
    document = json.loads(json.dumps(made.baseline))
    edit(document)
    (tmp_path / "b.json").write_text(json.dumps(document), encoding="utf-8")
    result = _regress("--suite", str(made.suite), "--baseline", str(tmp_path / "b.json"))
    assert result.exit_code == 2 and message in result.output, result.output


def test_a_nan_call_timeout_is_refused_naming_the_option(made):
    result = _regress("--suite", str(made.suite), "--call-timeout", "nan")
    assert result.exit_code == 2 and "--call-timeout" in result.output and "'nan'" in result.output, result.output
    assert "call_timeout_s" not in result.output


def test_update_baseline_onto_a_read_only_baseline_is_refused_before_measuring(made, tmp_path, monkeypatch):
    baseline = tmp_path / "b.json"
    baseline.write_text(json.dumps(made.baseline), encoding="utf-8")
    _deny_writing(monkeypatch, baseline)
    _never_measured(monkeypatch)
    result = _regress("--suite", str(made.suite), "--baseline", str(baseline), "--update-baseline")
    assert result.exit_code == 2, result.output
    assert f"cannot write the baseline {baseline}: the file is read-only (permission denied)" in result.output
    _deny_writing(monkeypatch, tmp_path)
    result = _regress("--suite", str(made.suite), "--baseline", str(tmp_path / "new.json"), "--update-baseline")
    assert result.exit_code == 2 and f"the folder {tmp_path} is not writable" in result.output, result.output


def test_a_baseline_that_fails_late_says_the_gate_measured_then_failed(made, tmp_path, monkeypatch):
    def fails(path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(Path(path).with_name(".b.x1y2.tmp.json")))

    monkeypatch.setattr(gate, "write_baseline", fails)
    baseline, summary = tmp_path / "b.json", tmp_path / "s.md"
    result = _regress(
        "--suite", str(made.suite), "--baseline", str(baseline), "--update-baseline", "--summary", str(summary)
    )
    assert result.exit_code == 2, result.output
    assert f"cannot write the baseline {baseline}: Permission denied; it is unchanged" in result.output
    assert ".tmp" not in result.output and not baseline.exists()
    text = summary.read_text(encoding="utf-8")
    assert "the gate measured, then failed: cannot write the baseline" in text
    assert "could not measure" not in text and "usage error" not in text


def test_a_plugins_error_is_not_said_twice_in_the_reports(made, tmp_path):
    summary, html = tmp_path / "s.md", tmp_path / "g.html"
    result = _regress(
        *("--suite", str(made.suite), "--detector", "plugins_for_tests:raises"),
        *("--summary", str(summary), "--html", str(html)),
    )
    assert result.exit_code == 2, result.output
    for text in (summary.read_text(encoding="utf-8"), html.read_text(encoding="utf-8")):
        assert "plugin error: plugin error" not in text and "neither a pass nor a regression" not in text
        assert "not a regression" in text


def test_a_summary_hard_linked_to_the_baseline_is_refused(made, tmp_path):
    import os

    baseline = tmp_path / "b.json"
    baseline.write_text(json.dumps(made.baseline), encoding="utf-8")
    link = tmp_path / "other" / "hard_base.md"
    link.parent.mkdir()
    os.link(baseline, link)
    before = baseline.read_bytes()
    result = _regress("--suite", str(made.suite), "--baseline", str(baseline), "--summary", str(link))
    assert result.exit_code == 2 and f"--summary {link} is the baseline too" in result.output, result.output
    assert baseline.read_bytes() == before
