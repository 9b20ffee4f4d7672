"""The photometric bound in ``checkerpose run``, the results, the report and the verdict.

Plumbing against the bound itself (:func:`checkerpose.eval.photometric.photometric_bound` evaluated again on each
truth JSON as written), the pipeline efficiency against a hand computation from the CSV cells, a noise-free
dataset (no bound, the reason said in the rows, the report and the verdict) and the worker count. Datasets are
the ``small`` preset and the ``horn1999`` preset at a reduced count (and spp: the bound does not depend on it).
"""

from __future__ import annotations

import csv
import html
import json
import math
import re
from collections import defaultdict
from pathlib import Path

import pytest
from _helpers import html_tables
from click.testing import CliRunner

from checkerpose.eval import scoring
from checkerpose.eval.cli import main
from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.photometric import photometric_bound
from checkerpose.eval.results import COLUMNS, photometric_coverage, read_results, summarise, write_results
from checkerpose.eval.verdict import find_verdict

#: One detector and the paper's two estimators: enough rows for every figure, at little cost.
METHODS = ["--detector", "sb", "--estimator", "perspective", "--estimator", "projective"]


def _dataset(preset: str, count: int, **changes: dict) -> object:
    raw = {key: dict(value) if isinstance(value, dict) else value for key, value in load("dataset", preset).raw.items()}
    for section, values in changes.items():
        raw[section].update(values)
    return parse_dataset(raw).replace_count(count)


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    """Generated datasets: ``small`` (2 items), ``horn1999`` (1 item, 16 spp) and ``quiet`` (the small preset
    without sensor noise, 2 items)."""
    configs = {
        "small": _dataset("small", 2),
        "horn1999": _dataset("horn1999", 1, render={"spp": 16}),
        "quiet": _dataset("small", 2, sensor={"noise": "none"}),
    }
    out = {}
    for name, config in configs.items():
        out[name] = tmp_path_factory.mktemp(name)
        assert generate(config, out[name]) == {}
    return out


def _run(folder: Path, out: Path, *options: str) -> str:
    result = CliRunner().invoke(main, ["run", str(folder), "--out", str(out), *METHODS, *options])
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def results(folders, tmp_path_factory) -> dict[str, tuple[Path, str]]:
    """Each dataset's RESULTS.csv from ``checkerpose run`` (one worker) and what the command printed."""
    out = tmp_path_factory.mktemp("results")
    return {name: (out / f"{name}.csv", _run(folder, out / f"{name}.csv")) for name, folder in folders.items()}


def _cells(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def _report(results_path: Path) -> str:
    out = results_path.with_suffix(".html")
    result = CliRunner().invoke(main, ["report", str(results_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out.read_text(encoding="utf-8")


def _verdict_text(page: str) -> str:
    return " ".join(html.unescape(re.search(r'id="verdict-text">(.*?)</p>', page, re.S).group(1)).split())


# ----------------------------------------------------------------------------------------------- the column


@pytest.mark.parametrize("name", ["small", "horn1999"])
def test_the_column_is_the_bound_of_each_items_truth_json_on_every_row(folders, results, name):
    path, printed = results[name]
    cells = _cells(path)
    header = next(csv.reader(open(path)))
    assert header.index("photometric_crlb_rot_deg") == header.index("crlb_rot_deg") + 1
    assert header.index("photometric_reason") == header.index("crlb_rot_deg") + 2 and header[-1] == "run_id"
    by_item = defaultdict(list)
    for row in cells:
        by_item[row["item"]].append(row)
    assert len(by_item) == {"small": 2, "horn1999": 1}[name]
    for item, rows in by_item.items():
        document = json.loads((folders[name] / f"{item}.json").read_text())
        expected = photometric_bound(document).mean_attitude_error_deg  # the truth as written, parsed anew
        assert 0 < expected < 0.01  # degrees: far below the corner-based CRLB of these images
        for row in rows:  # every row of the item (each detector × estimator × subset) carries the item's bound
            assert float(row["photometric_crlb_rot_deg"]) == expected and row["photometric_reason"] == ""
    assert f"photometric bound: {len(by_item)} of {len(by_item)} items" in printed


def test_pipeline_efficiency_is_the_mean_error_over_the_mean_bound_of_the_same_rows(results):
    path, _ = results["small"]
    groups = defaultdict(lambda: ([], []))
    for row in _cells(path):  # by hand, from the CSV's text
        if row["estimator"] and row["ok"] == "true" and row["rot_err_deg"] and row["photometric_crlb_rot_deg"]:
            errors, bounds = groups[(row["detector"], row["estimator"], row["subset"])]
            errors.append(float(row["rot_err_deg"]))
            bounds.append(float(row["photometric_crlb_rot_deg"]))
    summaries = {(s.detector, s.estimator, s.subset): s for s in summarise(read_results(path))}
    assert set(groups) == set(summaries) and len(groups) == 5  # all, outer4 of both; three of perspective
    for key, (errors, bounds) in groups.items():
        s = summaries[key]
        mean_error, mean_bound = sum(errors) / len(errors), sum(bounds) / len(bounds)
        assert s.n_photometric == len(errors) == 2
        assert s.mean_photometric_crlb_rot_deg == pytest.approx(mean_bound, rel=1e-12)
        assert s.pipeline_efficiency == pytest.approx(mean_error / mean_bound, rel=1e-12)
        assert s.pipeline_efficiency > 1  # no pipeline beats the information in the pixels


def test_the_report_shows_the_bound_and_the_pipeline_efficiency_beside_the_corner_based_one(results):
    path, _ = results["small"]
    page = _report(path)
    (summary,) = [t for t in html_tables(page) if "pipeline efficiency" in t.header]
    header = summary.header
    assert header.index("photometric bound°") == header.index("efficiency") + 1
    assert header.index("pipeline efficiency") == header.index("efficiency") + 2
    rows = read_results(path)
    for s in summarise(rows):
        key = (s.detector, s.estimator, s.subset)
        (cells,) = [r for r in summary.rows if tuple(r[:3]) == key]
        shown = dict(zip(header, cells))
        mine = [r for r in rows if (r["detector"], r["estimator"], r["subset"]) == key and r["ok"]]
        errors, bounds = [r["rot_err_deg"] for r in mine], [r["photometric_crlb_rot_deg"] for r in mine]
        assert shown["pipeline efficiency"] == f"{(sum(errors) / len(errors)) / (sum(bounds) / len(bounds)):.2f}"
        assert shown["photometric bound°"] == f"{sum(bounds) / len(bounds):.6f}"
    assert "Every one of the 2 items has a photometric bound." in page
    assert "pipeline efficiency is the mean error over the mean photometric bound" in page
    # the verdict names the best pipeline's efficiency against the bound, beside its corner-based efficiency
    verdict = find_verdict(rows)
    best = verdict.best
    assert (best.detector, best.subset) == ("sb", "all") and best.n_photometric == best.n == 2
    mine = [r for r in rows if (r["detector"], r["estimator"], r["subset"]) == ("sb", best.estimator, "all")]
    efficiency = sum(r["rot_err_deg"] for r in mine) / sum(r["photometric_crlb_rot_deg"] for r in mine)
    corner = sum(r["rot_err_deg"] for r in mine) / sum(r["crlb_rot_deg"] for r in mine)
    assert best.pipeline_efficiency == pytest.approx(efficiency, rel=1e-12)
    assert (
        f"Best pipeline: sb × {best.estimator} at {efficiency:.3g}× the photometric bound "
        f"(corner-based efficiency {corner:.3g})."
    ) in _verdict_text(page)


# ----------------------------------------------------------------------------------------------- no bound


def test_a_noise_free_dataset_has_no_bound_and_the_rows_report_and_verdict_say_why(results):
    path, printed = results["quiet"]
    cells = _cells(path)
    assert cells and all(row["photometric_crlb_rot_deg"] == "" for row in cells)
    assert all("the sensor has no noise" in row["photometric_reason"] for row in cells)
    reason = cells[0]["photometric_reason"]
    assert f"photometric bound: 0 of 2 items; without ×2: {reason}" in printed
    rows = read_results(path)
    assert all(s.pipeline_efficiency is None and s.mean_photometric_crlb_rot_deg is None for s in summarise(rows))
    page = _report(path)
    assert "None of the 2 items has a photometric bound, so no pipeline efficiency; why:" in page
    assert f'<li data-items="2">2 items: {html.escape(reason)}</li>' in page
    text = _verdict_text(page)
    assert f"The photometric bound is absent: no item has one (2 items: {reason})." in text
    assert "Best pipeline:" not in text


def test_without_the_bound_every_row_says_it_was_turned_off(folders, tmp_path):
    printed = _run(folders["quiet"], tmp_path / "off.csv", "--no-photometric")
    cells = _cells(tmp_path / "off.csv")
    assert {(row["photometric_crlb_rot_deg"], row["photometric_reason"]) for row in cells} == {
        ("", scoring.PHOTOMETRIC_OFF)
    }
    assert "photometric bound:" not in printed


def test_an_error_of_the_bound_other_than_its_refusal_is_a_reason_never_a_number(folders, monkeypatch):
    import checkerpose.eval.photometric as photometric

    (item, *_) = find_items(folders["small"])

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(photometric, "photometric_bound_from_records", broken)
    assert scoring.photometric_columns(item) == {
        "photometric_crlb_rot_deg": None,
        "photometric_reason": "internal error computing the photometric bound: ZeroDivisionError: a bug",
    }

    class NotANumber:
        mean_attitude_error_deg = math.nan

    monkeypatch.setattr(photometric, "photometric_bound_from_records", lambda *a, **k: NotANumber())
    columns = scoring.photometric_columns(item)
    assert columns["photometric_crlb_rot_deg"] is None and "not a finite number" in columns["photometric_reason"]


def test_items_the_bound_cannot_model_say_why_and_results_without_the_columns_still_read(folders, tmp_path):
    import dataclasses

    (item, *_) = find_items(folders["small"])
    cases = {
        "no ground truth": dataclasses.replace(item, pose=None),
        "no render settings": dataclasses.replace(item, render=None),
        "render record is not an object (found str)": dataclasses.replace(item, render="spp 16"),
        "motion record is not an object (found list)": dataclasses.replace(item, motion=[1, 2]),
        "motion blur": dataclasses.replace(item, motion={"velocity_mm_s": [1.0, 0.0, 0.0], "angular_deg_s": [0, 0, 0]}),
    }
    for words, changed in cases.items():
        columns = scoring.photometric_columns(changed)
        assert columns["photometric_crlb_rot_deg"] is None and words in columns["photometric_reason"], words
    # an item not scored (its truth cannot be read) says so on its failed rows
    (row,) = scoring.failed_rows(dataclasses.replace(item, problem="broken"), ["sb"], "broken")
    assert (row["photometric_crlb_rot_deg"], row["photometric_reason"]) == (None, scoring.PHOTOMETRIC_NOT_SCORED)
    # a results file written before the columns existed: read, and said to carry no bound
    old = [dict.fromkeys(COLUMNS) | {"item": "a", "detector": "sb", "estimator": "perspective", "subset": "all"}]
    old[0] |= {"n_points": 4, "ok": True, "rot_err_deg": 0.1, "crlb_rot_deg": 0.1, "trans_err_mm": 1.0}
    write_results(old, tmp_path / "new.csv")
    earlier = [name for name in COLUMNS if not name.startswith("photometric_")]
    with open(tmp_path / "old.csv", "w", newline="") as stream:
        writer = csv.DictWriter(stream, earlier, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(_cells(tmp_path / "new.csv"))
    rows = read_results(tmp_path / "old.csv")
    assert rows[0]["photometric_crlb_rot_deg"] is None and rows[0]["photometric_reason"] == ""
    assert not photometric_coverage(rows).recorded
    assert summarise(rows)[0].pipeline_efficiency is None
    assert any("carry no photometric bound" in d for d in find_verdict(rows).details)


# ----------------------------------------------------------------------------------------------- workers


def test_the_bound_does_not_depend_on_the_worker_count(folders, results, tmp_path):
    path, _ = results["small"]
    _run(folders["small"], tmp_path / "w2.csv", "--workers", "2")
    assert (tmp_path / "w2.csv").read_bytes() == path.read_bytes()


def _row(item: str, estimator: str, error: float, bound: float | None, reason: str = "", crlb: float = 0.01) -> dict:
    """A made-up result row of detector sb on all 56 corners, scored ok."""
    return {
        "item": item,
        "detector": "sb",
        "estimator": estimator,
        "subset": "all",
        "n_points": 56,
        "ok": True,
        "reason": "",
        "rot_err_deg": error,
        "crlb_rot_deg": crlb,
        "photometric_crlb_rot_deg": bound,
        "photometric_reason": reason,
    }


def test_with_the_bound_on_some_items_only_the_efficiency_is_over_those_and_the_others_are_counted_by_reason():
    blur = "the image has motion blur: the image model is of a still board"

    def row(item: str, estimator: str, error: float, bound: float | None) -> dict:
        return _row(item, estimator, error, bound, "" if bound is not None else blur)

    rows = [
        row("a", "perspective", 0.012, 0.002),
        row("b", "perspective", 0.030, None),
        row("c", "perspective", 0.008, 0.004),
        row("a", "projective", 0.040, 0.002),
        row("b", "projective", 0.050, None),
        row("c", "projective", 0.020, 0.004),
    ]
    coverage = photometric_coverage(rows)
    assert (coverage.items, coverage.with_bound, coverage.reasons, coverage.recorded) == (3, 2, ((blur, 1),), True)
    (perspective, projective) = summarise(rows)
    assert perspective.mean_photometric_crlb_rot_deg == pytest.approx(0.003, rel=1e-12)
    assert perspective.pipeline_efficiency == pytest.approx((0.020 / 2) / 0.003, rel=1e-12)  # items a and c
    assert projective.pipeline_efficiency == pytest.approx((0.060 / 2) / 0.003, rel=1e-12)
    assert perspective.n_photometric == 2 and perspective.efficiency == pytest.approx(0.05 / 3 / 0.01, rel=1e-12)
    verdict = find_verdict(rows)
    assert (verdict.best.estimator, verdict.best.n, verdict.best.n_photometric) == ("perspective", 3, 2)
    assert (
        "Best pipeline: sb × perspective at 3.33× the photometric bound over the 2 of its 3 items with one "
        "(corner-based efficiency 1.67)." in verdict.sentences
    )
    assert any(f"Items without a bound: 1 item: {blur}." in detail for detail in verdict.details)


def test_a_pipeline_below_the_bound_beyond_sampling_error_is_a_finding_not_a_result():
    """No unbiased pipeline beats the bound on average: a best pipeline at 0.4× over 20 items (the mean of 20
    efficient errors has a relative standard error of ~0.42/√20 = 0.094) is said to be below it, as something to
    look into; at 0.9× over 3 items (within sampling error) nothing is said."""

    def rows(n: int, error: float) -> list[dict]:
        return [
            _row(f"{i:06d}", estimator, error * factor, 0.001)
            for i in range(n)
            for estimator, factor in (("perspective", 1.0), ("projective", 10.0))  # a best needs a second pair
        ]

    below = find_verdict(rows(20, 0.0004))
    assert any("below the photometric bound beyond sampling error (0.4× over 20 items)" in s for s in below.sentences)
    within = find_verdict(rows(3, 0.0009))
    assert not any("below the photometric bound" in s for s in within.sentences)


def test_a_run_of_one_pipeline_says_its_efficiency_against_the_bound():
    """One detector × estimator: nothing to rank, but its pipeline efficiency is said (not "no best pipeline")."""
    rows = [_row(f"{i:06d}", "perspective", 0.003, 0.001, crlb=0.002) for i in range(5)]
    verdict = find_verdict(rows)
    assert verdict.best is None
    assert "The one pipeline: sb × perspective at 3× the photometric bound (corner-based efficiency 1.5)." in (
        verdict.sentences
    )
    assert not any("no best pipeline" in text for text in verdict.missing)


@pytest.mark.parametrize(
    ("cells", "words"),
    [
        ([(0.0, ""), (0.0, "")], "expected a bound > 0"),
        ([(0.001, "no noise"), (0.001, "")], "with the reason 'no noise'"),
        ([(0.001, ""), (0.5, "")], "expected one bound per item"),
    ],
)
def test_results_with_photometric_cells_no_run_writes_are_refused(tmp_path, cells, words):
    from checkerpose.eval.results import ResultsError

    rows = [
        {
            "item": "000000",
            "detector": "sb",
            "estimator": estimator,
            "subset": "all",
            "n_points": 56,
            "ok": True,
            "rot_err_deg": 0.003,
            "photometric_crlb_rot_deg": value,
            "photometric_reason": reason,
        }
        for estimator, (value, reason) in zip(("perspective", "projective"), cells, strict=True)
    ]
    path = tmp_path / "results.csv"
    write_results(rows, path)
    with pytest.raises(ResultsError, match=re.escape(words)):
        read_results(path)
