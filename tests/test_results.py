"""The results module: columns written as documented, read back typed, summarised; and the one provenance record.

The references are hand-written CSV text and statistics computed by hand in the test (numpy's
default percentile is the linear interpolation between the closest ranks).
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from checkerpose.eval.results import (
    COLUMNS,
    CORNER_COLUMNS,
    RESULT_COLUMNS,
    ResultsError,
    corner_rms_by_detector,
    corners_path,
    corners_problem,
    failure_reasons,
    is_plugin_error,
    matching_corners,
    read_corners,
    read_csv,
    read_results,
    summarise,
    summarise_group,
    write_results,
)
from checkerpose.eval.tables import format_failures, format_outcome, format_summary
from checkerpose.provenance import provenance

#: The columns a hand-made results file must have (every other one may be absent).
NEEDED = [name for name, column in RESULT_COLUMNS.items() if not column.optional]


def _csv(path, header: list[str], *lines: str):
    path.write_text(",".join(header) + "\n" + "".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def _line(**cells: str) -> str:
    """One CSV line of the needed columns: item a, detector d, 4 points, ok, and ``cells``; others empty."""
    cells = {"item": "a", "detector": "d", "n_points": "4", "ok": "true", **cells}
    return ",".join(cells.get(name, "") for name in NEEDED)


def _row(**cells) -> dict:
    """A result row with the needed columns (item a, detector d, estimator e, subset all, ok) and ``cells``."""
    return {"item": "a", "detector": "d", "estimator": "e", "subset": "all", "n_points": 4, "ok": True, **cells}


# ----------------------------------------------------------------------------------------------- columns


def test_the_columns_are_in_the_documented_order_with_the_estimated_pose_beside_the_true_one():
    assert COLUMNS[:8] == ("item", "detector", "estimator", "subset", "n_points", "ok", "reason", "rot_err_deg")
    true = COLUMNS.index("true_rvec_x")
    assert COLUMNS[true : true + 13] == (
        "true_rvec_x",
        "true_rvec_y",
        "true_rvec_z",
        "true_tx_mm",
        "true_ty_mm",
        "true_tz_mm",
        "est_rvec_x",
        "est_rvec_y",
        "est_rvec_z",
        "est_tx_mm",
        "est_ty_mm",
        "est_tz_mm",
        "n_solutions",
    )
    assert COLUMNS[-1] == "run_id"  # the id is the digest of the columns before it
    assert CORNER_COLUMNS == ("item", "detector", "corner", "u_true", "v_true", "du", "dv", "run_id")


def test_a_written_row_is_the_documented_csv_text(tmp_path):
    row = _row(
        ok=True,
        rot_err_deg=0.1,
        trans_err_mm=2.0,
        est_rvec_x=-0.5,
        n_solutions=2,
        reason="",
        crlb_rot_deg=float("nan"),
        tilt_deg=None,
    )
    out = tmp_path / "r.csv"
    assert write_results([row], out) == ""
    header, line = out.read_text().splitlines()
    assert header == ",".join(COLUMNS)
    cells = dict(zip(COLUMNS, line.split(",")))
    assert (cells["item"], cells["ok"], cells["n_points"], cells["rot_err_deg"], cells["trans_err_mm"]) == (
        "a",
        "true",
        "4",
        "0.1",
        "2.0",
    )
    assert (cells["est_rvec_x"], cells["n_solutions"]) == ("-0.5", "2")
    assert cells["crlb_rot_deg"] == "" and cells["tilt_deg"] == "" and cells["est_tz_mm"] == ""  # missing values


def test_results_and_corners_written_together_share_a_run_id_and_read_back_typed(tmp_path):
    rows = [_row(est_tx_mm=1.5, n_solutions=1), _row(item="b", ok=False, reason="no  luck")]
    corners = [{"item": "a", "detector": "d", "corner": 3, "u_true": 10.0, "v_true": 20.0, "du": 0.25, "dv": -0.5}]
    identity = write_results(rows, tmp_path / "r.csv", corner_rows=corners)
    assert len(identity) == 16 and int(identity, 16) >= 0
    read = read_results(tmp_path / "r.csv")
    assert [r["run_id"] for r in read] == [identity, identity]
    assert read[0]["ok"] is True and read[1]["ok"] is False and read[0]["n_points"] == 4
    assert read[0]["est_tx_mm"] == 1.5 and read[0]["n_solutions"] == 1 and read[1]["n_solutions"] is None
    assert read[1]["reason"] == "no  luck" and read[0]["reason"] == ""  # text as written; empty text is ""
    residuals = read_corners(corners_path(tmp_path / "r.csv"))
    assert residuals["corner"].tolist() == [3] and residuals["du"].tolist() == [0.25]
    assert residuals["run_id"].tolist() == [identity]
    assert read_csv(corners_path(tmp_path / "r.csv")) == [dict(corners[0], run_id=identity)]
    assert matching_corners(tmp_path / "r.csv", read) == (read_csv(corners_path(tmp_path / "r.csv")), "")


def test_parquet_columns_have_their_types_and_read_back_as_csv_does(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    rows = [_row(rot_err_deg=0.25, n_solutions=3, est_rvec_z=0.125), _row(item="b", ok=False, rot_err_deg=math.inf)]
    write_results(rows, tmp_path / "r.parquet")
    schema = pq.read_schema(tmp_path / "r.parquet")
    assert schema.names == list(COLUMNS)
    assert (
        schema.field("ok").type,
        schema.field("n_points").type,
        schema.field("n_solutions").type,
        schema.field("rot_err_deg").type,
        schema.field("item").type,
    ) == (pa.bool_(), pa.int64(), pa.int64(), pa.float64(), pa.string())
    read = read_results(tmp_path / "r.parquet")
    assert [r["ok"] for r in read] == [True, False]
    assert read[0]["n_solutions"] == 3 and read[0]["est_rvec_z"] == 0.125
    assert read[1]["rot_err_deg"] is None  # a non-finite value is a missing one, as in CSV


# ----------------------------------------------------------------------------------------------- reading


@pytest.mark.parametrize("true, false", [("true", "false"), ("True", "False"), ("1", "0"), ("TRUE", "FALSE")])
def test_ok_is_a_bool_however_it_was_written(tmp_path, true, false):
    lines = [_line(item=f"i{k}", ok=ok) for k, ok in enumerate((true, false, true))]
    rows = read_results(_csv(tmp_path / "r.csv", NEEDED, *lines))
    assert [r["ok"] for r in rows] == [True, False, True]


def test_a_hand_made_file_with_only_the_needed_columns_reads_with_the_others_empty(tmp_path):
    rows = read_results(
        _csv(tmp_path / "r.csv", NEEDED, _line(estimator="e", subset="all", rot_err_deg="0.5", image="a.png"))
    )
    assert rows[0]["rot_err_deg"] == 0.5 and rows[0]["image"] == "a.png" and rows[0]["trans_err_mm"] is None
    assert rows[0]["est_rvec_x"] is None and rows[0]["run_id"] == "" and rows[0]["reason"] == ""
    assert set(rows[0]) == set(COLUMNS)


@pytest.mark.parametrize(
    "column, cell, words",
    [
        ("rot_err_deg", "abc", ["expected a number", "'abc'"]),
        ("trans_err_mm", "-1", ["≥ 0", "'-1'"]),
        ("rot_err_deg", "180.5", ["≤ 180", "'180.5'"]),  # no attitude error exceeds 180°
        ("rot_err_deg", "1e6", ["≤ 180", "'1e6'"]),
        ("n_points", "4.5", ["integer", "'4.5'"]),
        ("ok", "yes", ["true/false", "'yes'"]),
        ("crlb_rot_deg", "inf", ["finite"]),
        ("item", "", ["empty cell"]),
    ],
)
def test_a_bad_cell_names_the_file_the_line_and_the_column(tmp_path, column, cell, words):
    lines = [_line(), _line(**{"item": "b", column: cell})]
    path = _csv(tmp_path / "r.csv", NEEDED, *lines)
    with pytest.raises(ResultsError) as error:
        read_results(path)
    message = str(error.value)
    for word in [str(path), "line 3", repr(column), *words]:
        assert word in message, (word, message)


def test_a_missing_column_and_a_duplicate_row_are_errors_naming_the_file(tmp_path):
    path = _csv(tmp_path / "r.csv", [n for n in NEEDED if n != "ok"], "")
    with pytest.raises(ResultsError, match=r"missing column\(s\) \['ok'\]"):
        read_results(path)
    path = _csv(tmp_path / "r.csv", NEEDED, _line(), _line())
    with pytest.raises(ResultsError, match=r"line 3: duplicate row .* first at line 2"):
        read_results(path)


# ----------------------------------------------------------------------------------------------- stale corners


def _pair(tmp_path, results_id: str, corner_id: str, corner_detector: str = "d"):
    results = _csv(tmp_path / "r.csv", [*NEEDED, "run_id"], f"{_line()},{results_id}")
    _csv(corners_path(results), list(CORNER_COLUMNS), f"a,{corner_detector},0,1.0,2.0,0.1,0.2,{corner_id}")
    return results


@pytest.mark.parametrize(
    "results_id, corner_id, detector, problem",
    [
        ("abc", "abc", "d", ""),
        ("abc", "def", "d", "from another run (its run_id def, r.csv's abc)"),
        ("abc", "", "d", "from another run (its run_id none, r.csv's abc)"),
        ("", "", "other", "1 of its item/detector pairs are not detections of r.csv (a/other)"),
    ],
)
def test_a_corner_file_is_shown_only_with_its_own_results(tmp_path, results_id, corner_id, detector, problem):
    results = _pair(tmp_path, results_id, corner_id, detector)
    rows = read_results(results)
    found = corners_problem(corners_path(results), read_corners(corners_path(results)), results, rows)
    assert (problem in found and found.startswith("r_corners.csv is not shown")) if problem else found == ""
    shown, why = matching_corners(results, rows)
    assert (shown == []) == bool(problem) and why == found


def test_a_corner_file_without_run_ids_older_than_its_results_is_not_shown(tmp_path):
    results = _pair(tmp_path, "", "")
    stamp = results.stat().st_mtime
    os.utime(corners_path(results), (stamp - 60, stamp - 60))
    found = corners_problem(corners_path(results), read_corners(corners_path(results)), results, read_results(results))
    assert "has no run_id and is older than r.csv" in found
    os.utime(corners_path(results), (stamp + 60, stamp + 60))
    assert (
        corners_problem(corners_path(results), read_corners(corners_path(results)), results, read_results(results))
        == ""
    )


# ----------------------------------------------------------------------------------------------- summary


def test_summarise_computes_the_statistics_of_the_ok_rows():
    rot, trans, crlb, reproj = [1.0, 2.0, 3.0, 10.0], [0.5, 1.5, 2.5, 3.5], [0.5, 1.0, 1.5, 2.0], [0.1, 0.2, 0.3, 0.4]
    rows = [
        _row(item=f"i{k}", rot_err_deg=r, trans_err_mm=t, crlb_rot_deg=c, reproj_rms_px=p)
        for k, (r, t, c, p) in enumerate(zip(rot, trans, crlb, reproj))
    ]
    rows.append(_row(item="i4", ok=False, rot_err_deg=None))
    rows.append(_row(item="i0", estimator="", subset="", ok=False))  # a detection row: no estimator, not summarised
    rows.append(_row(item="i0", subset="outer4", rot_err_deg=7.0))
    summaries = summarise(rows)
    assert [(s.detector, s.estimator, s.subset) for s in summaries] == [("d", "e", "all"), ("d", "e", "outer4")]
    s = summaries[0]
    assert (s.n, s.ok, s.failures) == (5, 4, 1) and s.failure_rate == pytest.approx(0.2)
    assert s.mean_rot_err_deg == pytest.approx(4.0) and s.median_rot_err_deg == pytest.approx(2.5)
    # p95 by hand: rank 0.95 · (4 − 1) = 2.85 between 3 and 10 → 3 + 0.85 · 7
    assert s.p95_rot_err_deg == pytest.approx(8.95)
    assert s.mean_trans_err_mm == pytest.approx(2.0) and s.median_trans_err_mm == pytest.approx(2.0)
    assert s.p95_trans_err_mm == pytest.approx(2.5 + 0.85 * 1.0)
    assert s.mean_crlb_rot_deg == pytest.approx(1.25) and s.efficiency == pytest.approx(4.0 / 1.25)
    assert s.mean_reproj_rms_px == pytest.approx(0.25)
    assert (summaries[1].n, summaries[1].mean_rot_err_deg, summaries[1].efficiency) == (1, 7.0, None)


def test_with_items_every_expected_item_counts_and_a_missing_one_is_a_failure():
    rows = [_row(item="a", rot_err_deg=1.0), _row(item="b", ok=False), _row(item="x", rot_err_deg=99.0)]
    s = summarise(rows, items=["a", "b", "c"])[0]
    assert (s.n, s.ok, s.mean_rot_err_deg) == (3, 1, 1.0) and s.failure_rate == pytest.approx(2 / 3)
    empty = summarise_group("d", "e", "three", [], items=["a", "b"])
    assert (empty.n, empty.ok, empty.failure_rate, empty.mean_rot_err_deg, empty.p95_rot_err_deg) == (
        2,
        0,
        1.0,
        None,
        None,
    )


def test_corner_rms_by_detector_is_the_mean_over_items_one_value_each():
    rows = [
        _row(item="a", corner_rms_px=0.2),
        _row(item="a", subset="outer4", corner_rms_px=0.2),
        _row(item="b", estimator="", corner_rms_px=0.4),
        _row(item="c", corner_rms_px=None),
        _row(item="a", detector="sb", corner_rms_px=1.0),
    ]
    assert corner_rms_by_detector(rows) == pytest.approx({"d": 0.3, "sb": 1.0})


def test_failure_reasons_count_the_failed_rows_most_common_first():
    rows = [
        _row(ok=False, reason="b"),
        _row(ok=False, reason="a"),
        _row(ok=False, reason="b"),
        _row(ok=True),
        _row(ok=False, reason=""),
        _row(ok=False, reason="plugin error: x raised"),
        _row(ok=False, reason="a"),
        _row(ok=False, reason="c"),
    ]
    assert failure_reasons(rows) == [("a", 2), ("b", 2), ("(no reason)", 1), ("c", 1), ("plugin error: x raised", 1)]
    assert format_failures(rows, shown=2) == ["failed ×2: a", "failed ×2: b"]
    assert is_plugin_error("plugin error: x raised") and not is_plugin_error("plugin x") and not is_plugin_error(None)
    assert format_outcome(rows) == "8 rows, 1 ok, 7 failed (1 plugin error)"
    assert format_outcome(rows[:2]) == "2 rows, 0 ok, 2 failed"


def test_the_summary_table_prints_the_means_of_the_ok_rows_per_detector_subset_estimator():
    rows = [
        _row(item="a", rot_err_deg=1.0, crlb_rot_deg=0.5, trans_err_mm=2.0, reproj_rms_px=0.25),
        _row(item="b", rot_err_deg=2.0, crlb_rot_deg=1.5, trans_err_mm=4.0, reproj_rms_px=None),
        _row(item="c", ok=False, rot_err_deg=None),
        _row(item="a", subset="outer4", estimator="e", ok=False),
        _row(item="a", detector="c", subset="three", estimator="z", rot_err_deg=0.125),
    ]
    lines = format_summary(summarise(rows)).splitlines()
    assert lines[0].split() == [
        "detector",
        "subset",
        "estimator",
        "ok",
        "mean°",
        "CRLB°",
        "trans",
        "mm",
        "reproj",
        "px",
    ]
    # sorted by detector, subset, estimator; means by hand over the ok rows, "–" where no ok row holds the figure
    assert [line.split() for line in lines[1:]] == [
        ["c", "three", "z", "1/1", "0.1250", "–", "–", "–"],
        ["d", "all", "e", "2/3", "1.5000", "1.0000", "3.0000", "0.2500"],
        ["d", "outer4", "e", "0/1", "–", "–", "–", "–"],
    ]


# ----------------------------------------------------------------------------------------------- provenance


def test_provenance_has_the_installed_versions_without_importing_the_renderer():
    code = (
        "import sys, json; from checkerpose.provenance import provenance; p = provenance(); "
        "print(json.dumps([p, sorted(m for m in ('mitsuba', 'drjit', 'cv2', 'numba') if m in sys.modules)]))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    found, imported = json.loads(done.stdout)
    assert imported == []
    assert list(found) == [
        "checkerpose",
        "python",
        "numpy",
        "scipy",
        "numba",
        "opencv",
        "mitsuba",
        "drjit",
        "openexr",
        *[peer for peer in ("poselib", "pycolmap", "libcbdetect", "chess_corners") if peer in found],
        "machine",
    ]
    distributions = {
        "numpy": "numpy",
        "scipy": "scipy",
        "numba": "numba",
        "opencv": "opencv-contrib-python-headless",
        "mitsuba": "mitsuba",
        "drjit": "drjit",
        "openexr": "OpenEXR",
    }
    assert {key: found[key] for key in distributions} == {
        key: importlib.metadata.version(name) for key, name in distributions.items()
    }
    import cv2
    import numba
    import scipy

    assert found["numpy"] == np.__version__ and found["scipy"] == scipy.__version__
    assert found["numba"] == numba.__version__
    assert found["opencv"].startswith(cv2.__version__)  # the wheel's version has a fourth, build number
    assert found["python"] == ".".join(map(str, sys.version_info[:3]))
    assert found["checkerpose"] == importlib.metadata.version("checkerpose")
    assert found == provenance()
    assert provenance(("drjit", "checkerpose")) == {"drjit": found["drjit"], "checkerpose": found["checkerpose"]}
    with pytest.raises(ValueError, match=r"expected provenance keys among .* found \['mitsubaa'\]"):
        provenance(("mitsubaa",))


def test_a_csv_saved_with_a_byte_order_mark_reads_like_one_without(tmp_path):
    """Excel's "CSV UTF-8" starts with U+FEFF: it is not part of the first column's name."""
    plain = _csv(tmp_path / "plain.csv", NEEDED, _line(rot_err_deg="0.5"))
    marked = tmp_path / "marked.csv"
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert read_results(marked) == read_results(plain)
    assert read_csv(marked) == read_csv(plain)


@pytest.mark.parametrize(
    "text",
    [
        '{"item": "a", "detector": "d", "ok": true}\n',
        '\n  [\n  {"item": "a", "detector": "d"},\n  {"item": "b", "detector": "d"}\n]\n',
        "\ufeff" + json.dumps([{"item": "a"}], indent=2),
    ],
)
def test_a_json_file_given_as_results_says_it_is_json_not_a_cell_count(tmp_path, text):
    path = tmp_path / "base.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ResultsError) as raised:
        read_results(path)
    message = str(raised.value)
    assert message == f"{path}: expected a CSV of `checkerpose run` results with a header line, found JSON"
    assert "cells" not in message and "missing column" not in message


def test_a_csv_whose_first_column_name_opens_with_a_bracket_still_reads(tmp_path):
    """Only a file that is not a results CSV is said to be JSON: an extra first column "[note]" is ignored."""
    path = _csv(tmp_path / "r.csv", ["[note]", *NEEDED], "x," + _line(rot_err_deg="0.5"))
    assert read_results(path)[0]["rot_err_deg"] == 0.5


def test_an_attitude_error_of_180_degrees_is_the_largest_there_is_and_reads(tmp_path):
    """δθ of a rotation by π about any axis: allowed; only more than 180° is refused (the test above)."""
    path = _csv(tmp_path / "r.csv", NEEDED, _line(rot_err_deg="180"))
    assert read_results(path)[0]["rot_err_deg"] == 180.0
