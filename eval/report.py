"""The HTML error report: one self-contained file that opens offline.

Figures are inline SVG (matplotlib), thumbnails base64 PNG, tables plain
HTML; a Content-Security-Policy forbids every external request, and the only
script sorts the summary table. Every string taken from data goes through
Jinja2's autoescaping, and matplotlib draws it literally (its ``$`` escaped,
so a name like ``$x^$`` is text, never mathtext).

Every input is checked before anything is drawn: a missing column, a cell
that is not what its column holds, a NaN or infinite value, a Monte Carlo or
dataset file of the wrong shape raise :class:`ReportError` naming the file,
the line (or key) and what was expected and found. Dense figures stay small:
point sets above :data:`RASTER_ABOVE` are rasterised inside the SVG and the
bias arrows are a seeded random subset of at most :data:`MAX_ARROWS` per
detector (said in the caption), so the file's size does not grow with the
number of corners. Thumbnails are read only from inside ``--dataset``.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import platform
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from jinja2 import Environment, PackageLoader, select_autoescape

from checkerpose import __version__
from checkerpose.io import atomic_path
from checkerpose.eval.run import corners_path, read_image

__all__ = ["ReportError", "ReportWarning", "build_report", "write_report", "load_results", "load_corners",
           "load_montecarlo", "load_manifest", "RESULT_COLUMNS", "CORNER_COLUMNS_READ", "MAX_ARROWS",
           "SUBSAMPLE_SEED", "RASTER_ABOVE"]

BIAS_SCALE = 200
WORST = 4
#: Bias arrows drawn per detector at most; more corners are subsampled (the table still uses all).
MAX_ARROWS = 2000
#: Seed of that subsample (numpy's default_rng): the same corners are drawn every time.
SUBSAMPLE_SEED = 0
#: Artists with more points than this are rasterised inside the SVG (one image instead of one element per point).
RASTER_ABOVE = 500
RASTER_DPI = 150
MONTECARLO_SCHEMA = "checkerpose.montecarlo/1"
DATASET_SCHEMA_PREFIX = "checkerpose.dataset/"


class ReportError(ValueError):
    """An input of the report is not what it should be; the message names the file and the column or key."""


class ReportWarning(UserWarning):
    """Something the report leaves out, and why (also written into the report)."""


@dataclass(frozen=True)
class Column:
    """What one column holds.

    kind : ``text``, ``flag`` (true/false, True/False or 1/0), ``count`` (integer ≥ 0) or ``number``
    required : an empty cell is an error
    minimum : smallest value allowed (numbers)
    optional : the column may be absent (then every cell is empty)
    """

    kind: str
    required: bool = False
    minimum: float | None = None
    optional: bool = False


#: Columns the report reads from RESULTS.csv|parquet (README, "Results"); others are ignored.
#: The columns that name a result row: at most one row per key in a results file.
RESULT_KEY = ("item", "detector", "estimator", "subset")

RESULT_COLUMNS: dict[str, Column] = {
    "item": Column("text", required=True),
    "detector": Column("text", required=True),
    "estimator": Column("text"),
    "subset": Column("text"),
    "image": Column("text"),
    "n_points": Column("count", required=True),
    "ok": Column("flag", required=True),
    "rot_err_deg": Column("number", minimum=0.0),
    "trans_err_mm": Column("number", minimum=0.0),
    "crlb_rot_deg": Column("number", minimum=0.0),
    "corner_sigma_px": Column("number", minimum=0.0),
    "tilt_deg": Column("number", minimum=0.0),
    "distance_mm": Column("number", minimum=0.0),
    "run_id": Column("text", optional=True),  # shared with RESULTS_corners.csv by the run that wrote both
}

#: Columns of ``RESULTS_corners.csv`` (every cell required).
CORNER_COLUMNS_READ: dict[str, Column] = {
    "item": Column("text", required=True),
    "detector": Column("text", required=True),
    "corner": Column("count", required=True),
    "u_true": Column("number", required=True),
    "v_true": Column("number", required=True),
    "du": Column("number", required=True),
    "dv": Column("number", required=True),
    "run_id": Column("text", optional=True),
}

_TRUE, _FALSE = ("true", "1"), ("false", "0")


# ----------------------------------------------------------------------------------------------- reading tables

def _parse_cell(value, column: Column):
    """One cell (a CSV string or a Parquet value) as its column's type; ``ValueError`` says what was found."""
    if value is None or (isinstance(value, str) and not value.strip()):
        if column.required:
            raise ValueError("expected a value, found an empty cell")
        return "" if column.kind == "text" else None
    if column.kind == "text":
        return str(value)
    if column.kind == "flag":
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        text = str(value).strip().lower()
        if text in _TRUE or text in _FALSE:
            return text in _TRUE
        raise ValueError(f"expected true/false (also True/False or 1/0), found {value!r}")
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"expected a number, found the boolean {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"expected a number, found {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"expected a finite number (an empty cell for a missing value), found {value!r}")
    if column.minimum is not None and number < column.minimum:
        raise ValueError(f"expected a number ≥ {column.minimum:g}, found {value!r}")
    if column.kind == "count":
        if not number.is_integer() or number < 0:
            raise ValueError(f"expected an integer ≥ 0, found {value!r}")
        return int(number)
    return number


def _fast_numbers(values: list, column: Column) -> np.ndarray | None:
    """All cells of a required numeric column at once, or None when any needs a closer look."""
    if not column.required or column.kind not in ("number", "count"):
        return None
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if array.ndim != 1 or not np.isfinite(array).all():
        return None
    if column.minimum is not None and (array < column.minimum).any():
        return None
    if column.kind == "count" and ((array < 0).any() or (array != np.round(array)).any()):
        return None
    return array.astype(np.int64) if column.kind == "count" else array


def _read_columns(path: Path, expected: dict[str, Column], what: str) -> tuple[dict[str, list], Callable[[int], str]]:
    """The expected columns of a CSV or Parquet file, raw, and how to name row ``i`` in a message."""
    if path.suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as error:
            raise ReportError(f"{path}: reading Parquet needs pyarrow (pip install 'checkerpose[parquet]')") from error
        try:
            table = pq.read_table(path)
        except (OSError, ValueError, pa.ArrowException) as error:
            raise ReportError(f"{path}: expected a Parquet file of {what}, cannot read it: {error}") from error
        found = list(table.column_names)
        columns = {name: table.column(name).to_pylist() for name in expected if name in found}
        n_rows = table.num_rows
        where = lambda i: f"row {i + 1}"  # noqa: E731
    else:
        try:
            with open(path, newline="", encoding="utf-8") as stream:
                reader = csv.reader(stream)
                header = next(reader, None)
                if header is None:
                    raise ReportError(f"{path}: expected a CSV of {what} with a header line, found an empty file")
                found = [name.strip() for name in header]
                records, lines = [], []
                for record in reader:
                    if not record:
                        continue
                    if len(record) != len(found):
                        raise ReportError(f"{path}, line {reader.line_num}: expected {len(found)} cells as in the "
                                          f"header, found {len(record)} (a truncated or hand-edited file?)")
                    records.append(record)
                    lines.append(reader.line_num)
        except UnicodeDecodeError as error:
            raise ReportError(f"{path}: expected a UTF-8 CSV of {what}, found undecodable bytes ({error})") from error
        except csv.Error as error:
            raise ReportError(f"{path}: expected a CSV of {what}, cannot parse it: {error}") from error
        index = {name: k for k, name in enumerate(found)}
        columns = {name: [record[index[name]] for record in records] for name in expected if name in index}
        n_rows = len(records)
        where = lambda i: f"line {lines[i]}"  # noqa: E731
    missing = [name for name, column in expected.items() if name not in found and not column.optional]
    if missing:
        raise ReportError(f"{path}: missing column(s) {missing}; expected {what} with the columns "
                          f"{[name for name, column in expected.items() if not column.optional]}")
    for name in expected:
        columns.setdefault(name, [None] * n_rows)
    return columns, where


def _typed_columns(path: Path, expected: dict[str, Column], what: str
                   ) -> tuple[dict[str, list | np.ndarray], Callable[[int], str]]:
    """The expected columns, each cell checked and typed, and how to name row ``i`` in a message."""
    columns, where = _read_columns(path, expected, what)
    typed: dict[str, list | np.ndarray] = {}
    for name, column in expected.items():
        values = columns[name]
        fast = _fast_numbers(values, column)
        if fast is not None:
            typed[name] = fast
            continue
        parsed = []
        for i, value in enumerate(values):
            try:
                parsed.append(_parse_cell(value, column))
            except ValueError as error:
                raise ReportError(f"{path}, {where(i)}, column {name!r}: {error}") from None
        typed[name] = parsed
    return typed, where


def load_results(path: Path | str) -> list[dict]:
    """Rows of a RESULTS.csv or RESULTS.parquet, each cell checked and typed (empty cells: None).

    Raises
    ------
    ReportError
        No such file, a missing column (:data:`RESULT_COLUMNS`), or a cell that is not what its column holds
        (a non-number, NaN or infinity, a negative error, an ``ok`` that is not true/false or 1/0), or two rows
        of one (item, detector, estimator, subset) (:data:`RESULT_KEY`); the message names the file, the
        line (row) and the column.
    """
    path = Path(path)
    if not path.is_file():
        raise ReportError(f"expected a results file (RESULTS.csv or .parquet), found {str(path)!r}")
    columns, where = _typed_columns(path, RESULT_COLUMNS, "`checkerpose run` results")
    names = list(columns)
    rows = [dict(zip(names, values)) for values in zip(*(list(columns[n]) for n in names))]
    first_seen: dict[tuple, int] = {}
    for i, row in enumerate(rows):  # a row counted twice would weigh its item twice in every figure
        key = tuple(row[name] or "" for name in RESULT_KEY)
        if key in first_seen:
            shown = ", ".join(f"{name} {value!r}" for name, value in zip(RESULT_KEY, key))
            raise ReportError(f"{path}, {where(i)}: duplicate row ({shown}), first at {where(first_seen[key])}; "
                              f"expected one row per (item, detector, estimator, subset), as `checkerpose run` "
                              f"writes (two results files concatenated?)")
        first_seen[key] = i
    return rows


def load_corners(path: Path | str) -> dict[str, np.ndarray]:
    """The per-corner residuals ``RESULTS_corners.csv`` as arrays of length N: item, detector, run_id (str; ""
    when absent), corner (int), u_true, v_true, du, dv (px, float64). Raises :class:`ReportError` as
    :func:`load_results` does."""
    path = Path(path)
    columns, _ = _typed_columns(path, CORNER_COLUMNS_READ, "per-corner residuals (`checkerpose run`)")
    return {name: np.asarray(values, dtype=object if CORNER_COLUMNS_READ[name].kind == "text" else None)
            for name, values in columns.items()}


def _stale_corners(corners: dict[str, np.ndarray], rows: list[dict], corner_file: Path, results_path: Path) -> str:
    """Why ``corner_file`` is not the residuals of these results ("" when it may be shown).

    Every corner row's (item, detector, run_id) must be a row of the results: ``run`` gives the results
    and the corner file of one run the same ``run_id``, so a corner file left from another run (other
    items, detectors or run) is never shown. Files written before run ids existed (no ``run_id`` in
    either) must also not be older than the results, as the ``run`` of that time wrote them last.
    """
    detections = {(r["item"], r["detector"], r["run_id"]) for r in rows}
    foreign = sorted(set(zip(corners["item"], corners["detector"], corners["run_id"])) - detections)
    if foreign:
        ids, corner_ids = ({k for k in keys if k} for keys in ({r["run_id"] for r in rows}, set(corners["run_id"])))
        if ids != corner_ids:
            def name(keys: set[str]) -> str:
                return ", ".join(sorted(keys))[:60] or "none"

            return (f"{corner_file.name} is not shown: it is from another run (its run_id {name(corner_ids)}, "
                    f"{results_path.name}'s {name(ids)})")
        shown = ", ".join(f"{i}/{d}" for i, d, _ in foreign[:3]) + (" …" if len(foreign) > 3 else "")
        return (f"{corner_file.name} is not shown: {len(foreign)} of its item/detector pairs are not detections "
                f"of {results_path.name} ({shown}), so it is from another run")
    legacy = not any(corners["run_id"]) and not any(r["run_id"] for r in rows)
    if legacy and corner_file.stat().st_mtime < results_path.stat().st_mtime:
        return (f"{corner_file.name} is not shown: it has no run_id and is older than {results_path.name}, so it "
                f"may be from an earlier run (rerun `checkerpose run` to write both)")
    return ""


# ----------------------------------------------------------------------------------------------- reading JSON

def _read_json(path: Path, what: str):
    def refuse(constant: str):
        raise ValueError(f"expected finite numbers, found {constant}")

    try:
        return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)
    except (OSError, UnicodeDecodeError, ValueError) as error:  # JSONDecodeError is a ValueError
        raise ReportError(f"cannot read {what} {path}: {error}") from error


def _json_number(value, where: str, integer: bool = False, allow_null: bool = True, minimum: float | None = 0.0):
    if value is None and allow_null:
        return None
    good = isinstance(value, int if integer else (int, float)) and not isinstance(value, bool)
    if not good or (minimum is not None and value < minimum):
        kind = "an integer" if integer else "a number"
        bound = f" ≥ {minimum:g}" if minimum is not None else ""
        raise ReportError(f"{where}: expected {kind}{bound}{' or null' if allow_null else ''}, found {value!r}")
    return value


_MC_NUMBERS = ("mean_attitude_error_deg", "median_attitude_error_deg", "p95_attitude_error_deg",
               "mean_translation_error_mm", "crlb_mean_attitude_error_deg", "efficiency")


def load_montecarlo(path: Path | str) -> dict:
    """A ``checkerpose montecarlo --json`` file, checked: schema, ``results`` (a list of objects with estimator,
    n_points, failures and the figures as numbers or null) and the scenario's name, σ, trials and seed.

    Raises
    ------
    ReportError
        Naming the file and the key that is missing or of the wrong type (a sweep file is named as such).
    """
    path = Path(path)
    document = _read_json(path, "the Monte Carlo file")
    if not isinstance(document, dict):
        raise ReportError(f"{path}: expected a JSON object from `checkerpose montecarlo --json`, "
                          f"found {type(document).__name__}")
    schema = document.get("schema")
    if isinstance(schema, str) and schema.startswith("checkerpose.montecarlo.sweep"):
        raise ReportError(f"{path}: is a sweep (montecarlo --sweep); the paper's table needs one run: "
                          "`checkerpose montecarlo --json FILE` without --sweep")
    if schema != MONTECARLO_SCHEMA:
        raise ReportError(f"{path}: key 'schema': expected {MONTECARLO_SCHEMA!r}, found {schema!r}")
    results = document.get("results")
    if not isinstance(results, list) or not results:
        raise ReportError(f"{path}: key 'results': expected a non-empty list of estimator results, found {results!r}"
                          if not isinstance(results, list) else f"{path}: key 'results': expected estimator results, "
                          "found an empty list")
    for k, result in enumerate(results):
        where = f"{path}: results[{k}]"
        if not isinstance(result, dict):
            raise ReportError(f"{where}: expected an object, found {result!r}")
        missing = [key for key in ("estimator", "n_points", "failures", *_MC_NUMBERS) if key not in result]
        if missing:
            raise ReportError(f"{where}: missing key(s) {missing}")
        if not isinstance(result["estimator"], str):
            raise ReportError(f"{where}.estimator: expected a name, found {result['estimator']!r}")
        _json_number(result["n_points"], f"{where}.n_points", integer=True, allow_null=False)
        _json_number(result["failures"], f"{where}.failures", integer=True, allow_null=False)
        for key in _MC_NUMBERS:
            _json_number(result[key], f"{where}.{key}")
        _json_number(result.get("paper_mean_attitude_error_deg"), f"{where}.paper_mean_attitude_error_deg")
    scenario = document.get("scenario", {})
    if not isinstance(scenario, dict):
        raise ReportError(f"{path}: key 'scenario': expected an object, found {scenario!r}")
    _json_number(scenario.get("sigma_px"), f"{path}: scenario.sigma_px")
    _json_number(document.get("trials"), f"{path}: trials", integer=True)
    _json_number(document.get("seed"), f"{path}: seed", integer=True)
    if not isinstance(document.get("versions", {}), dict):
        raise ReportError(f"{path}: key 'versions': expected an object, found {document['versions']!r}")
    return document


def load_manifest(dataset: Path | str) -> dict:
    """The ``manifest.json`` of a folder from ``checkerpose generate``, checked (schema, config.camera width and
    height, items). Raises :class:`ReportError` naming the file and the key."""
    path = Path(dataset) / "manifest.json"
    if not path.is_file():
        raise ReportError(f"{dataset}: expected a dataset folder from `checkerpose generate` (with manifest.json), "
                          "found no manifest.json")
    manifest = _read_json(path, "the dataset manifest")
    if not isinstance(manifest, dict):
        raise ReportError(f"{path}: expected a JSON object, found {type(manifest).__name__}")
    schema = manifest.get("schema")
    if not (isinstance(schema, str) and schema.startswith(DATASET_SCHEMA_PREFIX)):
        raise ReportError(f"{path}: key 'schema': expected {DATASET_SCHEMA_PREFIX}N (a checkerpose dataset), "
                          f"found {schema!r}")
    config = manifest.get("config")
    camera = config.get("camera") if isinstance(config, dict) else None
    if not isinstance(camera, dict):
        raise ReportError(f"{path}: key 'config.camera': expected an object, found "
                          f"{camera if isinstance(config, dict) else config!r}")
    for key in ("width", "height"):
        _json_number(camera.get(key), f"{path}: config.camera.{key}", integer=True, allow_null=False, minimum=1)
    items = manifest.get("items")
    if not isinstance(items, list) or not all(isinstance(i, str) for i in items):
        raise ReportError(f"{path}: key 'items': expected a list of item names, found {items!r}")
    if not isinstance(manifest.get("versions", {}), dict):
        raise ReportError(f"{path}: key 'versions': expected an object, found {manifest['versions']!r}")
    return manifest


def _inside(folder: Path, name: str) -> tuple[Path | None, str]:
    """``folder / name`` if that file lies inside ``folder`` (symbolic links followed); else None and why."""
    if not name:
        return None, "no image named"
    candidate = Path(name)
    if candidate.is_absolute() or ".." in candidate.parts:
        return None, f"{name!r} is not a name inside --dataset (absolute or with '..'), not read"
    resolved = (folder / candidate).resolve()
    if not resolved.is_relative_to(folder.resolve()):
        return None, f"{name!r} leads outside --dataset (a symbolic link), not read"
    if not resolved.is_file():
        return None, f"{name!r} is not in {folder}"
    return resolved, ""


def _truth_corners(path: Path) -> np.ndarray:
    truth = _read_json(path, "the ground truth")
    corners = truth.get("corners") if isinstance(truth, dict) else None
    try:
        array = np.asarray(corners, dtype=np.float64)
    except (TypeError, ValueError):
        array = np.empty((0,))
    if array.ndim != 2 or array.shape[1] != 2 or not len(array) or not np.isfinite(array).all():
        raise ReportError(f"{path}: key 'corners': expected a list of [u, v] pixel positions, found "
                          f"{'no such key' if corners is None else repr(corners)[:80]}")
    return array


# ----------------------------------------------------------------------------------------------- figures

def _new_figure(**kwargs):
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _svg(figure) -> str:
    buffer = io.StringIO()
    figure.savefig(buffer, format="svg", bbox_inches="tight", metadata={"Date": None}, dpi=RASTER_DPI)
    text = buffer.getvalue()
    text = text[text.index("<svg"):]
    if "<metadata>" in text:  # RDF boilerplate (namespace URLs, creator): not needed inline
        text = text[:text.index("<metadata>")] + text[text.index("</metadata>") + len("</metadata>"):]
    return text


def _literal(text: str) -> str:
    """``text`` as matplotlib draws it literally: every ``$`` escaped, so no name is read as mathtext."""
    return str(text).replace("$", r"\$")


def _log_label(value: float, low: float, high: float) -> str:
    """The tick label of ``value`` on a log axis spanning [low, high]: every power of ten, and 2× and 5× it
    where the axis spans little more than a decade (else no label); plain numbers, no mathtext."""
    if not (value > 0 and low > 0 and high > low):
        return ""
    mantissa = round(value / 10 ** math.floor(math.log10(value) + 1e-9), 6)
    if mantissa == 1 or (mantissa in (2, 5) and math.log10(high / low) < 1.5):
        return f"{value:g}"
    return ""


def _log_scale(ax, which: str) -> None:
    """A log scale on ``ax``'s ``which`` ("x" or "y") axis labelled with plain numbers (0.01, 0.02, 0.05)."""
    from matplotlib.ticker import FuncFormatter

    getattr(ax, f"set_{which}scale")("log")
    axis = ax.xaxis if which == "x" else ax.yaxis
    formatter = FuncFormatter(lambda value, _: _log_label(value, *sorted(axis.get_view_interval())))
    axis.set_major_formatter(formatter)
    axis.set_minor_formatter(formatter)


def _dense(n: int) -> bool:
    return n > RASTER_ABOVE


def _fmt(value, digits: int = 4) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _summary(rows: list[dict]) -> tuple[list[str], list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        if row["estimator"]:
            groups[(row["detector"], row["estimator"], row["subset"])].append(row)
    header = ["detector", "estimator", "subset", "n", "failures", "mean δθ°", "median δθ°", "p95 δθ°",
              "mean Δt mm", "median Δt mm", "p95 Δt mm", "CRLB°", "efficiency"]
    table = []
    for (detector, estimator, subset), group in sorted(groups.items()):
        good = [r for r in group if r["ok"]]
        rot = np.array([r["rot_err_deg"] for r in good if r["rot_err_deg"] is not None])
        trans = np.array([r["trans_err_mm"] for r in good if r["trans_err_mm"] is not None])
        crlb = np.array([r["crlb_rot_deg"] for r in good if r["crlb_rot_deg"] is not None])

        def stat(values, fn):
            return fn(values) if len(values) else None

        efficiency = stat(rot, np.mean) / np.mean(crlb) if len(rot) and len(crlb) and np.mean(crlb) > 0 else None
        table.append({
            "cells": [detector, estimator, subset, len(group), f"{1 - len(good) / len(group):.1%}",
                      _fmt(stat(rot, np.mean)), _fmt(stat(rot, np.median)), _fmt(stat(rot, lambda v: np.percentile(v, 95))),
                      _fmt(stat(trans, np.mean), 3), _fmt(stat(trans, np.median), 3),
                      _fmt(stat(trans, lambda v: np.percentile(v, 95)), 3), _fmt(stat(crlb, np.mean)),
                      _fmt(efficiency, 2)],
            "worse": efficiency is not None and efficiency > 2.0,
        })
    return header, table


def _distributions(rows: list[dict]) -> str:
    estimated = [r for r in rows if r["estimator"]]
    detectors = sorted({r["detector"] for r in estimated})
    estimators = sorted({r["estimator"] for r in estimated})
    subsets = ["all", "outer4", "three"]
    figure = _new_figure(figsize=(4.2 * max(1, len(detectors)), 9))
    axes = figure.subplots(len(subsets), max(1, len(detectors)), squeeze=False)
    values: dict[tuple, list[float]] = defaultdict(list)
    for r in estimated:
        if r["ok"] and r["rot_err_deg"] is not None and r["rot_err_deg"] > 0:  # a log axis
            values[(r["detector"], r["subset"], r["estimator"])].append(r["rot_err_deg"])
    for j, detector in enumerate(detectors):
        for i, subset in enumerate(subsets):
            ax = axes[i][j]
            labels = [e for e in estimators if values[(detector, subset, e)]]
            if labels:
                boxes = ax.boxplot([values[(detector, subset, e)] for e in labels], orientation="horizontal",
                                   tick_labels=[_literal(e) for e in labels], showfliers=True,
                                   flierprops={"markersize": 2})
                for fliers in boxes["fliers"]:
                    fliers.set_rasterized(_dense(len(fliers.get_xdata())))
                _log_scale(ax, "x")
            ax.set_title(_literal(f"{detector}, {subset}"), fontsize=9)
            ax.tick_params(which="both", labelsize=7)
            if i == len(subsets) - 1:
                ax.set_xlabel("attitude error δθ (deg)")
    figure.tight_layout()
    return _svg(figure)


def _conditions(rows: list[dict]) -> str:
    chosen = [r for r in rows if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"]
              and r["rot_err_deg"] is not None]
    figure = _new_figure(figsize=(16, 3.6))
    axes = figure.subplots(1, 4)
    for ax, column, label in zip(axes[:3], ("corner_sigma_px", "tilt_deg", "distance_mm"),
                                 ("corner noise σ (px)", "tilt (deg)", "distance (mm)")):
        for detector in sorted({r["detector"] for r in chosen}):
            points = sorted((r[column], r["rot_err_deg"], r["crlb_rot_deg"]) for r in chosen
                            if r["detector"] == detector and r[column] is not None and r["crlb_rot_deg"])
            if not points:
                continue
            x, err, crlb = np.array(points).T
            line = ax.plot(x, crlb, "-", linewidth=1, label=_literal(f"{detector} CRLB"))[0]
            ax.plot(x, err, "o", markersize=3, color=line.get_color(), alpha=0.7,
                    label=_literal(f"{detector} perspective"), rasterized=_dense(len(x)))
        ax.set_xlabel(label)
        _log_scale(ax, "y")
        ax.set_ylabel("δθ (deg)")
    ax = axes[3]
    subsets = ("three", "outer4", "all")

    def by_subset(estimator=None, column="rot_err_deg"):
        xs, ys = [], []
        for subset in subsets:
            group = [r for r in rows if r["estimator"] and r["subset"] == subset and r["ok"]
                     and r[column] is not None and (estimator is None or r["estimator"] == estimator)]
            if group:
                xs.append(np.mean([r["n_points"] for r in group]))
                ys.append(np.mean([r[column] for r in group]))
        return xs, ys

    for estimator in ("perspective", "projective", "church", "church4"):
        xs, ys = by_subset(estimator)
        if xs:
            ax.plot(xs, ys, "o-", label=estimator)
    xs, ys = by_subset(column="crlb_rot_deg")
    if xs:
        ax.plot(xs, ys, "k--", label="CRLB")
    _log_scale(ax, "x")
    _log_scale(ax, "y")
    ax.set_xlabel("points used")
    ax.set_ylabel("mean δθ (deg)")
    for ax, size in ((axes[3], 7), (axes[0], 6)):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=size)
    figure.tight_layout()
    return _svg(figure)


def _arrow_subset(n: int) -> np.ndarray:
    """Indices of the corners drawn: all, or :data:`MAX_ARROWS` of them at random (seed :data:`SUBSAMPLE_SEED`)."""
    if n <= MAX_ARROWS:
        return np.arange(n)
    return np.sort(np.random.default_rng(SUBSAMPLE_SEED).choice(n, MAX_ARROWS, replace=False))


def _bias(corners: dict[str, np.ndarray], width: float, height: float) -> tuple[str, list[dict]]:
    detectors = sorted(set(corners["detector"]))
    figure = _new_figure(figsize=(5 * len(detectors), 4))
    axes = figure.subplots(1, len(detectors), squeeze=False)
    table = []
    for ax, detector in zip(axes[0], detectors):
        mine = corners["detector"] == detector
        u, v, du, dv = (corners[k][mine] for k in ("u_true", "v_true", "du", "dv"))
        shown = _arrow_subset(len(u))
        ax.quiver(u[shown], v[shown], du[shown] * BIAS_SCALE, dv[shown] * BIAS_SCALE, angles="xy", scale_units="xy",
                  scale=1, width=0.003, rasterized=_dense(len(shown)))
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_aspect("equal")
        drawn = "" if len(shown) == len(u) else f"; {len(shown)} of {len(u)} corners drawn"
        ax.set_title(_literal(f"{detector} (×{BIAS_SCALE}{drawn})"), fontsize=9)
        table.append({"detector": detector, "n": len(u), "drawn": len(shown), "du": f"{np.mean(du):+.4f}",
                      "dv": f"{np.mean(dv):+.4f}", "rms": f"{np.sqrt(np.mean(du**2 + dv**2)):.4f}"})
    figure.tight_layout()
    return _svg(figure), table


def _ambiguity(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        if row["estimator"] and row["ok"] and row["rot_err_deg"] is not None and row["crlb_rot_deg"]:
            groups[(row["detector"], row["estimator"], row["subset"])].append(row)
    table = []
    for (detector, estimator, subset), group in sorted(groups.items()):
        flips = sum(1 for r in group if r["rot_err_deg"] > max(1.0, 20 * r["crlb_rot_deg"]))
        table.append({"detector": detector, "estimator": estimator, "subset": subset, "n": len(group),
                      "flips": flips, "rate": f"{flips / len(group):.1%}"})
    return table


def _grey8(image: np.ndarray) -> np.ndarray:
    """An 8-bit copy of a grey sensor image (H, W): 8-bit as is, 16-bit by its top byte, float (EXR) stretched
    from its minimum to its maximum."""
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    low, high = float(image.min()), float(image.max())
    return np.clip((image - low) * (255.0 / max(high - low, 1e-12)), 0, 255).astype(np.uint8)


def _thumbnails(rows: list[dict], corners: dict[str, np.ndarray] | None, dataset: Path | None
                ) -> tuple[list[dict], list[str], str]:
    """Thumbnails of the worst items, a note for each worst item left out (why), and a hint when none can be."""
    if dataset is None:
        return [], [], "Give --dataset DIR (the generated folder) to see thumbnails of the worst items."
    scored = [r for r in rows if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"]
              and r["rot_err_deg"] is not None]
    worst = sorted(scored, key=lambda r: -r["rot_err_deg"])[:WORST]
    thumbs, notes = [], []
    for row in worst:
        image_path, why = _inside(dataset, row["image"])
        truth_path, truth_why = _inside(dataset, f"{row['item']}.json")
        if image_path is None or truth_path is None:
            notes.append(f"item {row['item']}: {why or 'ground truth ' + truth_why}")
            continue
        try:
            grey = _grey8(read_image(image_path))
        except ValueError as error:
            notes.append(f"item {row['item']}: {error}")
            continue
        truth = _truth_corners(truth_path)
        canvas = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        for x, y in truth:
            cv2.circle(canvas, (int(round(x * 4)), int(round(y * 4))), 12, (0, 200, 0), 1, cv2.LINE_AA, shift=2)
        if corners is not None:
            mine = (corners["item"] == row["item"]) & (corners["detector"] == row["detector"])
            detected = zip(corners["u_true"][mine] + corners["du"][mine], corners["v_true"][mine] + corners["dv"][mine])
            for x, y in detected:
                cv2.circle(canvas, (int(round(x * 4)), int(round(y * 4))), 6, (0, 0, 230), -1, cv2.LINE_AA, shift=2)
        box = np.vstack([truth.min(axis=0) - 20, truth.max(axis=0) + 20]).astype(int)
        x0, y0 = np.maximum(box[0], 0)
        x1, y1 = np.minimum(box[1], [canvas.shape[1], canvas.shape[0]])
        crop = canvas[y0:y1, x0:x1]
        if crop.size == 0:
            notes.append(f"item {row['item']}: its true corners lie outside {row['image']!r}")
            continue
        scale = min(1.0, 380 / max(crop.shape[:2]))
        crop = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else crop
        _, png = cv2.imencode(".png", crop)
        thumbs.append({"item": row["item"], "png": base64.b64encode(png.tobytes()).decode("ascii"),
                       "caption": f"{row['item']} — {row['detector']}: δθ {row['rot_err_deg']:.4f}°"})
    hint = "" if worst else "No successful perspective estimates with ground truth to show."
    return thumbs, notes, hint


def _paper_table(montecarlo: dict | None) -> dict | None:
    if montecarlo is None:
        return None
    header = ["estimator", "points", "failures", "mean δθ°", "median δθ°", "p95 δθ°", "mean Δt mm", "CRLB°",
              "efficiency", "paper°"]
    rows = [[r["estimator"], r["n_points"], r["failures"], _fmt(r["mean_attitude_error_deg"]),
             _fmt(r["median_attitude_error_deg"]), _fmt(r["p95_attitude_error_deg"]),
             _fmt(r["mean_translation_error_mm"], 3), _fmt(r["crlb_mean_attitude_error_deg"]), _fmt(r["efficiency"], 3),
             "" if r.get("paper_mean_attitude_error_deg") is None else f"{r['paper_mean_attitude_error_deg']:.2f}"]
            for r in montecarlo["results"]]
    scenario = montecarlo.get("scenario", {})
    caption = (f"Monte Carlo, {scenario.get('name', '?')}: {montecarlo.get('trials')} trials, "
               f"σ = {scenario.get('sigma_px')} px, seed {montecarlo.get('seed')}.")
    return {"header": header, "rows": rows, "caption": caption}


def _warn(notes: Iterable[str]) -> None:
    for note in notes:
        warnings.warn(note, ReportWarning, stacklevel=3)


# ----------------------------------------------------------------------------------------------- the report

def build_report(results_path: Path | str, montecarlo_path: Path | str | None = None,
                 dataset: Path | str | None = None) -> str:
    """The report's HTML text.

    Parameters
    ----------
    results_path : RESULTS.csv or .parquet from ``checkerpose run``; ``RESULTS_corners.csv`` beside it is shown
        only when it is this run's: every corner row's (item, detector, run_id) is a row of the results, and
        a pair of files without run ids (written before they existed) also has the corners not older
    montecarlo_path : JSON from ``checkerpose montecarlo --json``, optional
    dataset : the generated folder, optional (thumbnails, provenance); only files inside it are read

    Raises
    ------
    ReportError
        Any input that is not what it should be (see :func:`load_results`, :func:`load_corners`,
        :func:`load_montecarlo`, :func:`load_manifest`); the message names the file and the column or key.

    Warns
    -----
    ReportWarning
        For what is left out (a stale corners file, a thumbnail not read), also said in the report.
    """
    import matplotlib

    results_path = Path(results_path)
    rows = load_results(results_path)
    if not rows:
        raise ReportError(f"{results_path}: expected result rows, found only the header")
    montecarlo = load_montecarlo(montecarlo_path) if montecarlo_path is not None else None
    dataset = Path(dataset) if dataset is not None else None
    manifest = load_manifest(dataset) if dataset is not None else None
    if manifest is not None:
        unknown = sorted({r["item"] for r in rows} - set(manifest["items"]))
        if unknown:
            raise ReportError(f"{dataset / 'manifest.json'}: key 'items' lacks {len(unknown)} item(s) of "
                              f"{results_path.name} (e.g. {unknown[:3]}); expected --dataset to be the folder "
                              "the results were scored from")
    corner_file = corners_path(results_path)
    corners, corners_note = None, ""
    if corner_file.exists():
        corners = load_corners(corner_file)
        corners_note = _stale_corners(corners, rows, corner_file, results_path)
        if corners_note or not len(corners["item"]):
            corners = None
    if manifest is not None:
        width, height = manifest["config"]["camera"]["width"], manifest["config"]["camera"]["height"]
    elif corners is not None:
        width, height = corners["u_true"].max() * 1.1, corners["v_true"].max() * 1.1
    thumbnails, thumbnails_notes, thumbnails_hint = _thumbnails(rows, corners, dataset)  # the last input read
    _warn(([corners_note] if corners_note else []) + [f"thumbnail of {note}" for note in thumbnails_notes])
    with matplotlib.rc_context({"svg.fonttype": "none",  # text stays text (and is escaped by matplotlib)
                                "svg.hashsalt": "checkerpose",  # deterministic ids
                                "text.usetex": False}):
        figures = {"distributions": _distributions(rows), "conditions": _conditions(rows), "bias": ""}
        bias: list[dict] = []
        if corners is not None:
            figures["bias"], bias = _bias(corners, width, height)
    summary_header, summary = _summary(rows)
    provenance = [("results", results_path.name), ("checkerpose", __version__),
                  ("machine", f"{platform.machine()} {platform.system()}, Python {platform.python_version()}")]
    if manifest is not None:
        provenance += [("dataset", manifest.get("name")), ("config sha256", manifest.get("config_sha256")),
                       ("root seed", manifest.get("seed")), ("items", manifest.get("count"))]
        provenance += [(f"{k} (dataset)", v) for k, v in manifest.get("versions", {}).items()]
    if montecarlo is not None:
        provenance += [("Monte Carlo seed", montecarlo.get("seed")), ("Monte Carlo trials", montecarlo.get("trials"))]
        provenance += [(f"{k} (Monte Carlo)", v) for k, v in montecarlo.get("versions", {}).items()]
    environment = Environment(loader=PackageLoader("checkerpose.eval", "templates"),
                              autoescape=select_autoescape(["html", "j2"], default=True))
    return environment.get_template("report.html.j2").render(
        title=results_path.name,
        n_rows=len(rows),
        n_items=len({r["item"] for r in rows}),
        detectors=sorted({r["detector"] for r in rows}),
        estimators=sorted({r["estimator"] for r in rows if r["estimator"]}),
        summary_header=summary_header,
        summary=summary,
        figures=figures,
        bias=bias,
        bias_scale=BIAS_SCALE,
        bias_subsampled=any(b["drawn"] < b["n"] for b in bias),
        max_arrows=MAX_ARROWS,
        subsample_seed=SUBSAMPLE_SEED,
        corners_name=corner_file.name,
        corners_note=corners_note,
        ambiguity=_ambiguity(rows),
        thumbnails=thumbnails,
        thumbnails_notes=thumbnails_notes,
        thumbnails_hint=thumbnails_hint,
        worst_by="perspective, all corners, largest δθ",
        paper=_paper_table(montecarlo),
        provenance=provenance,
        config=json.dumps(manifest["config"], indent=2) if manifest is not None else "",
    )


def write_report(results_path, out_path, montecarlo_path=None, dataset=None, force: bool = False) -> Path:
    """Build the report and write it atomically to ``out_path``.

    Refused before any work: an ``out_path`` not ending in ``.html``/``.htm``, an existing one without
    ``force``, and (even with ``force``) one that is one of the inputs.
    """
    out_path = Path(out_path)
    inputs = [Path(results_path), corners_path(results_path)] + ([Path(montecarlo_path)] if montecarlo_path else [])
    if any(out_path.resolve() == p.resolve() for p in inputs):
        raise ReportError(f"--out {out_path} is one of the report's inputs; expected a new file such as report.html")
    if out_path.suffix.lower() not in (".html", ".htm"):
        raise ReportError(f"expected --out to name an HTML file (…/report.html or .htm), found {str(out_path)!r}: "
                          f"the report is HTML, and an image or CSV is never overwritten by one")
    if out_path.exists() and not force:
        raise FileExistsError(f"{out_path} exists; pass --force to overwrite it")
    html = build_report(results_path, montecarlo_path, dataset)
    with atomic_path(out_path, force) as temporary:
        temporary.write_text(html, encoding="utf-8")
    return out_path
