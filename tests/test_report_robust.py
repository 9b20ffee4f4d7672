"""The report on inputs a user gets wrong, on names that look like LaTeX, on stale corner files and on
100 000 result rows: a clear error naming the file and the column or key (never a traceback), ``ok`` read as
written, names drawn literally, nothing stale shown, and a small file that opens fast.

The results here are synthetic (seeded) and written with the columns ``checkerpose run`` writes, so the
expected figures are known by construction; no rendering is needed.
"""

from __future__ import annotations

import json
import os
import re
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from _helpers import (
    CORNER_FIELDS,
    DETECTORS,
    RESULT_FIELDS,
    SUBSET_PLAN,
    offline_chromium,
    open_offline,
    synthetic_results,
    write_table,
)
from click.testing import CliRunner

from checkerpose.eval import results as results_module
from checkerpose.eval.cli import main
from checkerpose.eval.report import MAX_ITEM_SECTIONS, ReportError, ReportWarning, build_report, write_report
from checkerpose.eval.results import read_results


def report(*args: str | Path):
    result = CliRunner().invoke(main, ["report", *map(str, args)])
    assert result.exception is None or isinstance(result.exception, SystemExit), f"a traceback: {result.exception!r}"
    return result


def assert_refused(result, *words: str) -> None:
    """Exit 1 (bad input, as generate and run), a message naming every word, no traceback."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    for word in words:
        assert word in result.output, (word, result.output)


class _Tables(HTMLParser):
    """The text of every cell of the table with ``id``, row by row."""

    def __init__(self, table_id: str):
        super().__init__()
        self.table_id, self.inside, self.rows, self.depth = table_id, False, [], 0

    def handle_starttag(self, tag, attrs):
        if tag == "table" and dict(attrs).get("id") == self.table_id:
            self.inside = True
        elif self.inside and tag == "tr":
            self.rows.append([])
        elif self.inside and tag in ("td", "th"):
            self.rows[-1].append("")

    def handle_endtag(self, tag):
        if tag == "table":
            self.inside = False

    def handle_data(self, data):
        if self.inside and self.rows and self.rows[-1]:
            self.rows[-1][-1] += data


def summary_table(html: str) -> dict[tuple[str, str, str], dict[str, str]]:
    parser = _Tables("summary-table")
    parser.feed(html)
    header, *body = parser.rows
    return {tuple(cells[:3]): dict(zip(header, cells)) for cells in body}


# ----------------------------------------------------------------------------------------------- bad results


@pytest.mark.parametrize("column", ["rot_err_deg", "ok", "detector", "n_points"])
def test_a_missing_column_names_the_file_and_the_column(tmp_path, column):
    results, rows, _ = synthetic_results(tmp_path)
    write_table(results, tuple(f for f in RESULT_FIELDS if f != column), rows)
    assert_refused(report(results, "--out", tmp_path / "r.html"), "results.csv", "missing column", repr(column))
    assert not (tmp_path / "r.html").exists()


@pytest.mark.parametrize(
    "column, cell",
    [
        ("rot_err_deg", "abc"),
        ("crlb_rot_deg", "0,5"),
        ("n_points", "many"),
        ("n_points", "4.5"),
        ("trans_err_mm", "-1.0"),
    ],
)
def test_a_cell_that_is_not_a_number_names_the_file_line_and_column(tmp_path, column, cell):
    results, rows, _ = synthetic_results(tmp_path)
    rows[6][column] = cell  # data line 7 of the file: line 8 counting the header
    write_table(results, RESULT_FIELDS, rows)
    assert_refused(report(results, "--out", tmp_path / "r.html"), "results.csv", "line 8", repr(column), repr(cell))


@pytest.mark.parametrize("cell", ["nan", "NaN", "inf", "-inf", "Infinity"])
def test_nan_or_infinity_in_the_results_is_refused(tmp_path, cell):
    results, rows, _ = synthetic_results(tmp_path)
    rows[3]["rot_err_deg"] = cell
    write_table(results, RESULT_FIELDS, rows)
    assert_refused(report(results, "--out", tmp_path / "r.html"), "results.csv", "line 5", "'rot_err_deg'", "finite")


def test_nan_in_parquet_results_is_refused(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    _, rows, _ = synthetic_results(tmp_path)
    typed = [dict(row, ok=True) for row in rows]
    typed[2]["crlb_rot_deg"] = float("nan")
    pq.write_table(pa.Table.from_pylist(typed), tmp_path / "results.parquet")
    assert_refused(
        report(tmp_path / "results.parquet", "--out", tmp_path / "r.html"), "results.parquet", "row 3", "'crlb_rot_deg'"
    )


def test_a_corner_file_with_a_bad_cell_names_it(tmp_path):
    results, _, corner_rows = synthetic_results(tmp_path)
    corner_rows[10]["du"] = "inf"
    write_table(results_module.corners_path(results), CORNER_FIELDS, corner_rows)
    assert_refused(report(results, "--out", tmp_path / "r.html"), "results_corners.csv", "line 12", "'du'")


@pytest.mark.parametrize("true, false", [("True", "False"), ("1", "0"), ("TRUE", "FALSE"), ("true", "false")])
def test_ok_written_as_true_false_or_1_0_is_read_as_written(tmp_path, true, false):
    results, rows, _ = synthetic_results(tmp_path)
    expected = [k % 3 == 0 for k in range(len(rows))]
    write_table(results, RESULT_FIELDS, [dict(row, ok=true if ok else false) for row, ok in zip(rows, expected)])
    assert [row["ok"] for row in read_results(results)] == expected


def test_false_rows_written_by_pandas_are_failures_in_the_report(tmp_path):
    """Rows of projective and church4 fail (``False``, as pandas writes it): their failure rate is 100 %."""
    results, rows, _ = synthetic_results(tmp_path)
    failing = {"projective", "church4"}
    write_table(results, RESULT_FIELDS, [dict(row, ok=row["estimator"] not in failing) for row in rows])
    assert "False" in results.read_text() and "True" in results.read_text()
    result = report(results, "--out", tmp_path / "r.html")
    assert result.exit_code == 0, result.output
    table = summary_table((tmp_path / "r.html").read_text())
    assert len(table) == len(DETECTORS) * sum(len(e) for _, _, e in SUBSET_PLAN)
    for (_detector, estimator, _subset), cells in table.items():
        assert cells["failures"] == ("100.0%" if estimator in failing else "0.0%"), (estimator, cells)
        assert (cells["mean δθ°"] == "–") == (estimator in failing)


@pytest.mark.parametrize("cell", ["maybe", "", "2", "yes"])
def test_any_other_ok_is_an_error_naming_the_file_and_line(tmp_path, cell):
    results, rows, _ = synthetic_results(tmp_path)
    rows[4]["ok"] = cell
    write_table(results, RESULT_FIELDS, rows)
    assert_refused(report(results, "--out", tmp_path / "r.html"), "results.csv", "line 6", "'ok'")


def test_out_that_is_an_input_is_refused_even_with_force(tmp_path):
    results, _, _ = synthetic_results(tmp_path)
    before = results.read_bytes()
    for target in (results, results_module.corners_path(results)):
        assert_refused(report(results, "--out", target, "--force"), "is one of the report's inputs")
    assert results.read_bytes() == before


def test_out_that_is_the_baseline_is_refused_even_with_force(tmp_path):
    (tmp_path / "base").mkdir()
    results, _, _ = synthetic_results(tmp_path)
    baseline, _, _ = synthetic_results(tmp_path / "base", seed=1)
    before = baseline.read_bytes()
    for target in (baseline, results_module.corners_path(baseline)):
        with pytest.raises(ReportError, match="is one of the report's inputs"):
            write_report(results, target, force=True, baseline=baseline)
    assert baseline.read_bytes() == before


def test_the_comparison_comes_right_after_the_verdict(tmp_path):
    """With a baseline the comparison section stands between the verdict and the pivot; without, none."""
    (tmp_path / "base").mkdir()
    results, _, _ = synthetic_results(tmp_path, run_id="0123456789abcdef")
    baseline, _, _ = synthetic_results(tmp_path / "base", seed=1, run_id="fedcba9876543210")
    html = write_report(results, tmp_path / "r.html", baseline=baseline).read_text()
    order = [html.index(f'id="{section}"') for section in ("verdict", "comparison", "pivot")]
    assert order == sorted(order), order
    assert 'id="comparison"' not in build_report(results)


# ----------------------------------------------------------------------------------------------- names


def _svg_texts(html: str) -> list[str]:
    """The text drawn in the inline SVG figures (matplotlib writes text as <text> with svg.fonttype none)."""
    texts = []
    for svg in re.findall(r"<svg.*?</svg>", html, flags=re.S):
        texts += [t.strip() for t in re.findall(r"<text[^>]*>([^<]*)</text>", svg)]
    return texts


@pytest.mark.parametrize("detector, estimator", [("$x^$", "perspective"), ("classic", "$\\alpha$")])
def test_latex_like_names_are_drawn_and_tabled_literally(tmp_path, detector, estimator):
    results, rows, corner_rows = synthetic_results(tmp_path, items=3)
    for row in rows + corner_rows:
        if row["detector"] == "classic":
            row["detector"] = detector
        if row.get("estimator") == "perspective":
            row["estimator"] = estimator
    write_table(results, RESULT_FIELDS, rows)
    write_table(results_module.corners_path(results), CORNER_FIELDS, corner_rows)
    result = report(results, "--out", tmp_path / "r.html")
    assert result.exit_code == 0, result.output
    html = (tmp_path / "r.html").read_text()
    texts = _svg_texts(html)
    assert f"{detector}, all" in texts  # the distributions' panel titles, character for character
    assert estimator in texts  # a tick label of the distributions
    assert any(t.startswith(f"{detector} (×") for t in texts)  # the bias panel's title
    assert (detector, estimator, "all") in summary_table(html)


# ----------------------------------------------------------------------------------------------- Monte Carlo


def _montecarlo_document() -> dict:
    result = {
        "estimator": "perspective",
        "subset": "all",
        "n_points": 4,
        "trials": 10,
        "failures": 0,
        "mean_attitude_error_deg": 0.2,
        "median_attitude_error_deg": 0.18,
        "p95_attitude_error_deg": 0.4,
        "mean_translation_error_mm": 1.0,
        "mean_translation_error_percent": 0.1,
        "crlb_mean_attitude_error_deg": 0.19,
        "crlb_mean_translation_error_mm": 1.0,
        "efficiency": 1.05,
        "paper_mean_attitude_error_deg": 0.18,
        "first_failure_reason": "",
    }
    return {
        "schema": "checkerpose.montecarlo/1",
        "scenario": {"name": "horn1999", "sigma_px": 0.5},
        "trials": 10,
        "seed": 1,
        "crlb": {},
        "results": [result],
    }


def _broken(change):
    document = _montecarlo_document()
    change(document)
    return json.dumps(document)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[1, 2]", ["expected a JSON object", "found list"]),
        ('{"results": []', ["cannot read"]),
        (_broken(lambda d: d.update(results=5)), ["'results'", "found 5"]),
        (_broken(lambda d: d.update(results=[])), ["'results'", "empty"]),
        (_broken(lambda d: d["results"].append("perspective")), ["results[1]", "expected an object"]),
        (_broken(lambda d: d["results"][0].pop("n_points")), ["results[0]", "'n_points'"]),
        (_broken(lambda d: d["results"][0].update(n_points="four")), ["results[0].n_points", "'four'"]),
        (_broken(lambda d: d["results"][0].update(efficiency="high")), ["results[0].efficiency", "'high'"]),
        (_broken(lambda d: d.update(scenario=[])), ["'scenario'"]),
        (_broken(lambda d: d.update(schema="something/2")), ["'schema'", "something/2"]),
        (_broken(lambda d: d.update(schema="checkerpose.montecarlo.sweep/1")), ["sweep"]),
        (_broken(lambda d: d["results"][0].update(mean_attitude_error_deg=1e999)), ["finite", "Infinity"]),
        (  # 1e400 is standard JSON and reads as inf
            _broken(lambda d: d["results"][0].update(mean_attitude_error_deg=0.125)).replace("0.125", "1e400"),
            ["results[0].mean_attitude_error_deg", "expected a finite number ≥ 0 or null, found inf"],
        ),
    ],
)
def test_a_montecarlo_file_of_the_wrong_shape_names_the_file_and_the_key(tmp_path, text, words):
    results, _, _ = synthetic_results(tmp_path, items=2)
    (tmp_path / "mc.json").write_text(text)
    assert_refused(
        report(results, "--montecarlo", tmp_path / "mc.json", "--out", tmp_path / "r.html"), "mc.json", *words
    )


def test_a_good_montecarlo_file_gives_the_papers_table(tmp_path):
    results, _, _ = synthetic_results(tmp_path, items=2)
    (tmp_path / "mc.json").write_text(json.dumps(_montecarlo_document()))
    result = report(results, "--montecarlo", tmp_path / "mc.json", "--out", tmp_path / "r.html")
    assert result.exit_code == 0, result.output
    assert "Monte Carlo, horn1999: 10 trials" in (tmp_path / "r.html").read_text()


# ----------------------------------------------------------------------------------------------- dataset


def _manifest(**change) -> dict:
    manifest = {
        "schema": "checkerpose.dataset/1",
        "name": "made-up",
        "config": {"camera": {"width": 640, "height": 480}},
        "config_sha256": "0" * 64,
        "seed": 1,
        "count": 4,
        "items": [f"{i:06d}" for i in range(4)],
        "versions": {},
    }
    manifest.update(change)
    return manifest


@pytest.mark.parametrize(
    "manifest, words",
    [
        (None, ["no manifest.json"]),
        ("[]", ["manifest.json", "expected a JSON object"]),
        (_manifest(schema="other-tool/3"), ["manifest.json", "'schema'", "other-tool/3"]),
        (_manifest(config=5), ["manifest.json", "'config.camera'"]),
        (
            _manifest(config={"camera": {"width": "640", "height": 480}}),
            ["manifest.json", "config.camera.width", "'640'"],
        ),
        (_manifest(items="000000"), ["manifest.json", "'items'"]),
        (_manifest(items=["000000"]), ["manifest.json", "'items'", "000001"]),
    ],
)
def test_a_dataset_of_the_wrong_shape_names_the_file_and_the_key(tmp_path, manifest, words):
    results, _, _ = synthetic_results(tmp_path)
    dataset = tmp_path / "data"
    dataset.mkdir()
    if manifest is not None:
        (dataset / "manifest.json").write_text(manifest if isinstance(manifest, str) else json.dumps(manifest))
    assert_refused(report(results, "--dataset", dataset, "--out", tmp_path / "r.html"), "data", *words)


def test_a_broken_truth_file_of_a_worst_item_names_the_file_and_the_key(tmp_path):
    import cv2

    results, _, _ = synthetic_results(tmp_path)
    dataset = tmp_path / "data"
    dataset.mkdir()
    (dataset / "manifest.json").write_text(json.dumps(_manifest()))
    for i in range(4):
        cv2.imwrite(str(dataset / f"{i:06d}.png"), np.full((480, 640), 128, np.uint8))
        (dataset / f"{i:06d}.json").write_text(json.dumps({"corners": "none"}))
    assert_refused(report(results, "--dataset", dataset, "--out", tmp_path / "r.html"), ".json", "'corners'")


# ----------------------------------------------------------------------------------------------- stale corners


def _bias_shown(html: str) -> bool:
    return 'id="bias-caption"' in html


def test_corners_of_the_same_run_are_shown(tmp_path):
    """Same run_id: shown, even though run renames the corner file first (it is older by a few ms)."""
    results, _, _ = synthetic_results(tmp_path, run_id="a1b2c3d4e5f60718")
    corners = results_module.corners_path(results)
    stamp = results.stat().st_mtime
    os.utime(corners, (stamp - 0.05, stamp - 0.05))
    result = report(results, "--out", tmp_path / "r.html")
    assert result.exit_code == 0 and "warning" not in result.output, result.output
    assert _bias_shown((tmp_path / "r.html").read_text())


@pytest.mark.parametrize("case", ["other run_id", "no run_id beside one", "other detector", "older, no run_ids"])
def test_a_corner_file_from_another_run_is_never_shown(tmp_path, case):
    if case == "other run_id":
        results, _, _ = synthetic_results(tmp_path, run_id="a1b2c3d4e5f60718", corner_run_id="ffffffffffffffff")
    elif case == "no run_id beside one":
        results, _, _ = synthetic_results(tmp_path, run_id="a1b2c3d4e5f60718", corner_run_id="")
    elif case == "other detector":  # files without run ids (written before they existed)
        results, _, corner_rows = synthetic_results(tmp_path)
        write_table(
            results_module.corners_path(results), CORNER_FIELDS, [dict(c, detector="skimage") for c in corner_rows]
        )
    else:
        results, _, _ = synthetic_results(tmp_path)
        stamp = results.stat().st_mtime
        os.utime(results_module.corners_path(results), (stamp - 3600, stamp - 3600))
    result = report(results, "--out", tmp_path / "r.html")
    assert result.exit_code == 0, result.output
    assert "results_corners.csv is not shown" in result.output  # a warning on stderr
    html = (tmp_path / "r.html").read_text()
    assert not _bias_shown(html) and 'id="corners-note"' in html


# ----------------------------------------------------------------------------------------------- size


def test_a_report_of_100k_result_rows_and_133k_corners_is_under_5_mb_and_opens(tmp_path):
    """8 334 items × 2 detectors × 6 estimates = 100 008 result rows; 8 corners each = 133 344 corner rows. The
    file stays under 5 MB (dense point sets rasterised, bias arrows subsampled, per-item sections capped), has
    no per-point SVG element, and opens in Chromium without a console message. The build time is printed."""
    results, rows, corner_rows = synthetic_results(tmp_path, items=8334, corners=8, seed=5, run_id="0123456789abcdef")
    assert len(rows) >= 100_000 and len(corner_rows) >= 100_000
    start = time.perf_counter()
    html = build_report(results)
    build_seconds = time.perf_counter() - start
    out = tmp_path / "big.html"
    out.write_text(html, encoding="utf-8")
    size = out.stat().st_size
    print(f"100 008 result rows, 133 344 corner rows: built in {build_seconds:.1f} s, {size / 1e6:.2f} MB")
    assert size < 5_000_000, size
    drawn = sum(html.count(tag) for tag in ("<path", "<use", "<image", "<circle", "<rect"))
    assert drawn < 5_000, drawn  # no per-point SVG elements: dense sets are rasterised or subsampled
    for detector in DETECTORS:
        mine = [c for c in corner_rows if c["detector"] == detector]
        assert f"{detector} (×200; 2000 of {len(mine)} corners drawn)" in _svg_texts(html)
        assert f"{np.mean([c['du'] for c in mine]):+.4f}" in html  # the table still uses every corner
    assert "seed 0" in html and "random subset" in html  # the caption says how the arrows were chosen
    assert html.count('<section class="item"') <= MAX_ITEM_SECTIONS
    with offline_chromium() as browser:
        opened = open_offline(browser, out)
        assert opened.messages == [] and opened.errors == [] and opened.refused == []
        print(f"opened in Chromium in {opened.load_seconds:.1f} s")
        assert opened.load_seconds < 20  # seconds, not minutes (a loose bound: 2 shared cores)


def test_the_bias_subsample_is_seeded_the_same_report_twice(tmp_path):
    """40 items × 56 corners = 2 240 corners per detector, above MAX_ARROWS: a subsample, the same each time."""
    results, _, _ = synthetic_results(tmp_path, items=40, seed=6, run_id="0123456789abcdef")
    html = build_report(results)
    assert "random subset" in html
    assert build_report(results) == html


@pytest.mark.parametrize("name", ["000000.png", "results.csv", "report", "report.html.bak", "notes.txt"])
def test_out_that_is_not_html_is_refused_even_with_force_and_left_alone(tmp_path, name):
    (tmp_path / "run").mkdir()
    results, _, _ = synthetic_results(tmp_path / "run", items=2)
    target = tmp_path / name  # the user's file, not an input of the report
    target.write_bytes(b"\x89PNG the user's own file")
    assert_refused(report(results, "--out", target, "--force"), "expected --out to name an HTML file", str(target))
    assert target.read_bytes() == b"\x89PNG the user's own file"
    assert not list(tmp_path.glob(f".{target.stem}*"))  # not even a temporary was written


@pytest.mark.parametrize("name", ["r.html", "r.htm", "R.HTML"])
def test_out_ending_in_html_or_htm_is_written(tmp_path, name):
    results, _, _ = synthetic_results(tmp_path, items=2)
    result = report(results, "--out", tmp_path / name)
    assert result.exit_code == 0, result.output
    assert (tmp_path / name).read_text(encoding="utf-8").lstrip().lower().startswith("<!doctype html")


@pytest.mark.parametrize("changed", [{}, {"rot_err_deg": 45.0, "ok": "false"}])
def test_a_duplicated_result_row_is_an_error_naming_the_file_and_both_lines(tmp_path, changed):
    results, rows, _ = synthetic_results(tmp_path, items=2)
    duplicate = dict(rows[2], **changed)  # rows[2]: item 000000, classic, perspective on outer4; line 4 of the file
    write_table(results, RESULT_FIELDS, [*rows, duplicate])
    line = len(rows) + 2  # the header, then one line a row
    assert_refused(
        report(results, "--out", tmp_path / "r.html"),
        str(results),
        f"line {line}: duplicate row",
        "item '000000', detector 'classic', estimator 'perspective', subset 'outer4'",
        "first at line 4",
    )
    assert not (tmp_path / "r.html").exists()
    with pytest.raises(ValueError, match="duplicate row"):
        read_results(results)


def test_a_results_or_corner_file_the_report_cannot_read_is_the_reports_error(tmp_path):
    """build_report reads through eval/results.py; what that refuses is a ReportError with the same message."""
    results, rows, corner_rows = synthetic_results(tmp_path, items=2)
    write_table(results, RESULT_FIELDS, [*rows, rows[2]])
    with pytest.raises(ReportError, match=r"line \d+: duplicate row"):
        build_report(results)
    write_table(results, RESULT_FIELDS, rows)
    corner_rows[10]["du"] = "inf"
    write_table(results_module.corners_path(results), CORNER_FIELDS, corner_rows)
    with pytest.raises(ReportError, match=r"results_corners.csv, line 12, column 'du'"):
        build_report(results)


# ----------------------------------------------------------------------------------------------- pivot, ambiguity


class _Cells(HTMLParser):
    """Each body row of the table with ``id``: its cells as (attributes, text)."""

    def __init__(self, table_id: str):
        super().__init__()
        self.table_id, self.inside, self.body, self.cell, self.rows = table_id, False, False, False, []

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.inside = dict(attrs).get("id") == self.table_id
        elif self.inside and tag == "tbody":
            self.body = True
        elif self.inside and self.body and tag == "tr":
            self.rows.append([])
        elif self.inside and self.body and tag == "td":
            self.rows[-1].append([dict(attrs), ""])
            self.cell = True
        elif self.inside and self.cell and tag == "a":
            self.rows[-1][-1][0]["href"] = dict(attrs).get("href")

    def handle_endtag(self, tag):
        if tag == "table":
            self.inside = self.body = False
        elif tag == "td":
            self.cell = False

    def handle_data(self, data):
        if self.inside and self.cell:
            self.rows[-1][-1][1] += data


def test_a_pivot_cell_is_the_groups_mean_coloured_by_its_efficiency(tmp_path):
    """Each cell: the mean δθ of its rows (numpy), its colour viridis_r at log10(efficiency) on [1, 10]
    (matplotlib's map), its tooltip n, failures and p95 of the same rows."""
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    results, rows, _ = synthetic_results(tmp_path, items=5, seed=8, run_id="0123456789abcdef")
    rows[0].update(ok="false", rot_err_deg="", reason="made up")  # 000000, classic, perspective, all
    for row in rows:
        if row["estimator"] == "projective":
            row["rot_err_deg"] = row["rot_err_deg"] * 30 if row["rot_err_deg"] != "" else ""
    write_table(results, RESULT_FIELDS, rows)
    html = build_report(results)
    parser = _Cells("pivot-table")
    parser.feed(html)
    subsets = [s for s, _, _ in SUBSET_PLAN]
    checked = 0
    for cells in parser.rows:
        detector, estimator = cells[0][1], cells[1][1]
        for (attributes, text), subset in zip(cells[2 : 2 + len(subsets)], subsets, strict=True):
            group = [r for r in rows if (r["detector"], r["estimator"], r["subset"]) == (detector, estimator, subset)]
            if not group:
                assert text == "" and "not run" in attributes["title"]
                continue
            good = [r for r in group if r["ok"] == "true"]
            errors = np.array([r["rot_err_deg"] for r in good])
            efficiency = errors.mean() / np.mean([r["crlb_rot_deg"] for r in good])
            assert float(text) == pytest.approx(errors.mean(), abs=5e-5)
            colour = to_hex(colormaps["viridis_r"](min(max(np.log10(efficiency), 0.0), 1.0)))
            assert attributes["style"].startswith(f"background:{colour}"), (attributes["style"], colour)
            assert f"efficiency {efficiency:.2f}× the CRLB" in attributes["title"]
            assert f"n {len(group)}; failures {len(group) - len(good)};" in attributes["title"]
            assert f"p95 {np.percentile(errors, 95):.4f}°" in attributes["title"]
            checked += 1
    assert checked == len(DETECTORS) * sum(len(e) for _, _, e in SUBSET_PLAN)
    worst = {tuple(c[1] for c in cells[:2]): cells[-1][1] for cells in parser.rows}
    assert worst[("classic", "perspective")] == "000000"  # the failed item is the row's worst


def _rows_of(html: str, table_id: str) -> list[list[list]]:
    parser = _Cells(table_id)
    parser.feed(html)
    return parser.rows


def _section_item(html: str, href: str | None) -> str | None:
    """The item named by the per-item section that ``href`` ("#id") leads to; None if no section has that id."""
    if not href or not href.startswith("#"):
        return None
    found = re.search(rf'<section class="item" id="{re.escape(href[1:])}">\s*<h3>Item <code>([^<]*)</code>', html)
    return found.group(1) if found else None


def test_an_all_zero_ambiguity_table_is_one_sentence_and_a_far_branch_is_tabled(tmp_path):
    """The far branch: δθ above max(1°, 20 × CRLB), counted here from the rows written; each group's row links
    to the section of its largest far-branch item."""
    results, rows, _ = synthetic_results(tmp_path, items=4, seed=9, run_id="0123456789abcdef")
    html = build_report(results)
    estimates = sum(1 for r in rows if r["ok"] == "true")
    assert f"None of the {estimates} successful estimates lies on the far branch." in html
    assert 'id="ambiguity-table"' not in html
    flipped = [r for r in rows if r["estimator"] == "church" and r["detector"] == "sb"][:2]
    flipped[0]["rot_err_deg"], flipped[1]["rot_err_deg"] = 170.0, 120.0
    write_table(results, RESULT_FIELDS, rows)
    html = build_report(results)
    far = [r for r in rows if r["rot_err_deg"] > max(1.0, 20 * r["crlb_rot_deg"])]
    assert len(far) == 2
    group = len([r for r in rows if (r["detector"], r["estimator"]) == ("sb", "church")])
    assert f"2 of {estimates} successful estimates lie on the far branch" in html
    assert f"the highest rate is {2 / group:.1%} (sb + church, three)" in html
    table = _rows_of(html, "ambiguity-table")
    worst = flipped[0]["item"]
    assert [[text for _, text in cells] for cells in table] == [
        ["sb", "church", "three", str(group), "2", f"{2 / group:.1%}", worst]
    ]
    assert _section_item(html, table[0][-1][0].get("href")) == worst


def test_a_pivot_cell_whose_estimates_all_failed_says_so_and_one_under_the_bound_has_the_1x_colour(tmp_path):
    """A group with every row failed: "all failed" in the cell, hatched (its class), its tooltip saying so and
    no efficiency; a group at half its bound: the 1× colour (viridis_r at 0), its tooltip saying it is below the
    bound; the legend names both ("≤ 1×", "all failed")."""
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    results, rows, _ = synthetic_results(tmp_path, items=4, seed=10, run_id="0123456789abcdef")
    for row in rows:
        if (row["detector"], row["estimator"], row["subset"]) == ("classic", "church4", "outer4"):
            row.update(ok="false", rot_err_deg="", trans_err_mm="", reason="made up")
        if (row["detector"], row["estimator"], row["subset"]) == ("sb", "perspective", "all"):
            row["rot_err_deg"] = 0.5 * row["crlb_rot_deg"]
    write_table(results, RESULT_FIELDS, rows)
    html = build_report(results)
    subsets = [s for s, _, _ in SUBSET_PLAN]
    cells = {
        (row[0][1], row[1][1], subset): attributes_text
        for row in _rows_of(html, "pivot-table")
        for attributes_text, subset in zip(row[2 : 2 + len(subsets)], subsets, strict=True)
    }
    attributes, text = cells[("classic", "church4", "outer4")]
    assert text == "all failed" and attributes.get("class") == "all-failed" and "style" not in attributes
    assert "all 4 failed" in attributes["title"] and "efficiency" not in attributes["title"]
    assert "no bound" not in attributes["title"]
    assert attributes.get("data-sort") == "Infinity"  # JS parseFloat: sorted as the worst error, not as none
    attributes, text = cells[("sb", "perspective", "all")]
    lightest = to_hex(colormaps["viridis_r"](0.0))
    assert attributes["style"].startswith(f"background:{lightest}")
    assert "efficiency 0.50× the CRLB (below the bound: coloured as 1×)" in attributes["title"]
    legend = html[html.index('id="pivot-legend"') :]
    legend = legend[: legend.index("</p>")]
    swatches = re.findall(r"<span([^>]*)>([^<]*)</span>", legend)
    assert swatches[0][1] == "≤ 1×" and f"background:{lightest}" in swatches[0][0]
    assert ('class="all-failed"', "all failed") in [(a.strip(), t) for a, t in swatches]
    assert "efficiency no bound" not in html


def _worst_items(rows: list[dict]) -> set[str]:
    """Every detector × estimator × subset's worst item: a failed row's, else the largest δθ / CRLB."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["detector"], row["estimator"], row["subset"]), []).append(row)
    return {
        max(group, key=lambda r: (r["ok"] != "true", r["rot_err_deg"] / r["crlb_rot_deg"] if r["ok"] == "true" else 0))[
            "item"
        ]
        for group in groups.values()
    }


def test_each_bias_row_links_to_the_section_of_its_detectors_largest_residual(tmp_path):
    """One corner of each detector moved 2–3 px on an item that is no table row's worst: the bias table's row
    of that detector names the item and links to its section, though the failed items alone would fill the
    sections' cap."""
    results, rows, corner_rows = synthetic_results(tmp_path, items=40, seed=11, run_id="0123456789abcdef")
    quiet = sorted({r["item"] for r in rows} - _worst_items(rows))
    planted = {"classic": quiet[0], "sb": quiet[1]}
    failed = [item for item in sorted({r["item"] for r in rows}) if item not in planted.values()][
        : MAX_ITEM_SECTIONS + 2
    ]
    for row in rows:
        if row["item"] in failed and (row["detector"], row["estimator"]) == ("classic", "church"):
            row.update(ok="false", rot_err_deg="", trans_err_mm="", reason="made up")
    assert not set(planted.values()) & _worst_items(rows)
    for detector, item in planted.items():
        corner = next(c for c in corner_rows if (c["item"], c["detector"]) == (item, detector))
        corner["du"], corner["dv"] = 2.0 + (detector == "sb"), -1.0
    write_table(results, RESULT_FIELDS, rows)
    write_table(results_module.corners_path(results), CORNER_FIELDS, corner_rows)
    html = build_report(results)
    table = _rows_of(html, "bias-table")
    assert [cells[0][1] for cells in table] == sorted(planted)
    for cells in table:
        attributes, text = cells[-1]
        assert text == planted[cells[0][1]]
        assert _section_item(html, attributes.get("href")) == text


def test_the_comparison_partial_is_given_each_combinations_worst_item_and_its_section(tmp_path):
    """``comparison_links`` (the template's context): each compared detector × estimator × subset → the
    candidate's worst item there (a failed row's, else the largest δθ / CRLB), a detector's corner RMS → its
    item of the largest corner RMS; each names the id of that item's section."""
    from unittest import mock

    import jinja2

    results, rows, _ = synthetic_results(tmp_path, items=6, seed=15, run_id="0123456789abcdef")
    rows[7].update(ok="false", rot_err_deg="", trans_err_mm="", reason="made up")
    write_table(results, RESULT_FIELDS, rows)
    baseline, _, _ = synthetic_results(tmp_path, items=6, seed=16, run_id="fedcba9876543210", name="base.csv")
    context: dict = {}
    render = jinja2.Template.render

    def capture(template, *args, **kwargs):
        context.update(kwargs)
        return render(template, *args, **kwargs)

    with mock.patch.object(jinja2.Template, "render", capture):
        html = build_report(results, baseline=baseline)
    links = context["comparison_links"]
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["detector"], row["estimator"], row["subset"]), []).append(row)
    assert set(links) == set(groups) | {(d, "", "") for d in DETECTORS}
    for (detector, estimator, subset), link in links.items():
        if estimator:
            group = groups[(detector, estimator, subset)]
            failed = [r["item"] for r in group if r["ok"] != "true"]
            expected = failed[0] if failed else max(group, key=lambda r: r["rot_err_deg"] / r["crlb_rot_deg"])["item"]
        else:
            expected = max((r for r in rows if r["detector"] == detector), key=lambda r: r["corner_rms_px"])["item"]
        assert link["item"] == expected, (detector, estimator, subset)
        assert _section_item(html, f"#{link['anchor']}") == expected


def test_a_right_to_left_or_very_long_name_cannot_reorder_or_squeeze_the_page(tmp_path):
    """A detector named with a right-to-left override is isolated where names are listed (<bdi>) and in
    tables (td.name: unicode-bidi isolate); a 1 500-character name is shortened in the figures (tables keep it)."""
    results, rows, _ = synthetic_results(tmp_path)
    hostile = "x" * 1500 + "\u202eevil"
    for row in rows:
        if row["detector"] == DETECTORS[0]:
            row["detector"] = hostile
    write_table(results, RESULT_FIELDS, rows)
    with pytest.warns(ReportWarning, match="not shown"):  # the corner file names the old detector
        html = build_report(results)
    scope = html[html.index('id="scope"') :]
    scope = scope[: scope.index("</p>")]
    assert f"<bdi>{hostile}</bdi>" in scope  # the override ends with its <bdi>: the rest of the line keeps its order
    assert re.search(r"td\.name \{[^}]*unicode-bidi: isolate", html)
    figures = re.findall(r"<svg.*?</svg>", html, flags=re.DOTALL)
    assert figures and not any("x" * 61 in svg for svg in figures)  # shortened in every figure
    assert any("x" * 39 + "…" in svg for svg in figures)


# ------------------------------------------------------------------------------------- many detectors


def test_200_detectors_draw_12_in_each_figure_and_keep_every_detector_in_the_tables(tmp_path, monkeypatch):
    """3 items × 200 detectors: each figure draws MAX_FIGURE_DETECTORS of them (and says so), the detector of
    the largest mean bias (computed here from the written corners) is among the bias figure's, every detector
    keeps its summary and bias rows, each item section draws at most a few detectors, and the file stays small."""
    import _helpers

    from checkerpose.eval.report import MAX_FIGURE_DETECTORS
    from checkerpose.eval.report_items import MAX_ITEM_DETECTORS

    detectors = tuple(f"det{k:03d}" for k in range(200))
    monkeypatch.setattr(_helpers, "DETECTORS", detectors)
    results, _, corner_rows = synthetic_results(tmp_path, items=3, corners=8, seed=12, run_id="0123456789abcdef")
    html = build_report(results)
    size = len(html.encode("utf-8"))
    assert size < 5_000_000, size
    sentence = f"{MAX_FIGURE_DETECTORS} of 200 detectors drawn"
    assert html.count(sentence) == 3  # the captions of the distributions, the conditions and the bias
    assert "every detector is in the tables" in html
    texts = _svg_texts(html)
    bias_titles = {t.split(" (×")[0] for t in texts if " (×200" in t}
    assert len(bias_titles) == MAX_FIGURE_DETECTORS
    mean_bias = {
        d: np.hypot(
            np.mean([c["du"] for c in corner_rows if c["detector"] == d]),
            np.mean([c["dv"] for c in corner_rows if c["detector"] == d]),
        )
        for d in detectors
    }
    assert max(mean_bias, key=mean_bias.get) in bias_titles
    box_titles = {t.split(",")[0] for t in texts if re.match(r"det\d{3}, (all|outer4)", t)}
    assert len(box_titles) == MAX_FIGURE_DETECTORS
    assert {key[0] for key in summary_table(html)} == set(detectors)
    bias_parser = _Tables("bias-table")
    bias_parser.feed(html)
    assert {cells[0] for cells in bias_parser.rows[1:]} == set(detectors)
    sections = re.findall(r'<section class="item".*?</section>', html, flags=re.S)
    assert sections
    for section in sections:
        detection = re.search(r'<table class="item-detection">.*?</table>', section, flags=re.S).group(0)
        assert detection.count("<tr") - 1 <= MAX_ITEM_DETECTORS  # every row ok here: no failed row kept
        assert "more rows (other detectors) in the summary" in section
        assert f"{MAX_ITEM_DETECTORS} of 200 detectors shown (the largest corner residuals on this item)" in section
        item = re.search(r"<code>([^<]*)</code>", section).group(1)
        rms = {
            d: np.sqrt(
                np.mean([c["du"] ** 2 + c["dv"] ** 2 for c in corner_rows if c["item"] == item and c["detector"] == d])
            )
            for d in detectors
        }
        largest = sorted(detectors, key=lambda d: -rms[d])[:MAX_ITEM_DETECTORS]
        assert set(re.findall(r'<td class="name">(det\d{3})</td>', detection)) == set(largest)
