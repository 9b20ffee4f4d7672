"""The HTML error report: one self-contained file that opens offline, what it found first.

Its sections, top to bottom (their HTML ids): ``verdict`` (:mod:`checkerpose.eval.verdict`: one short paragraph —
the paper's 4-corner claim, projective over perspective δθ with its 95 % interval and each beside the CRLB, in one
sentence for the detectors that agree; the best and worst detector × estimator; the failures; the groups above 1.5×
the bound, counted with the worst few named; the detector bias — its figure beside it, and every finding in full
under "All findings"), ``comparison`` (with a baseline: :mod:`checkerpose.eval.compare`), ``pivot`` (mean δθ per
detector × estimator × subset, coloured by efficiency, "all failed" where every estimate of a group failed,
sortable and filterable; the full ``summary`` table collapsed beneath it, with the photometric bound and the
pipeline efficiency beside the corner-based one, and ``photometric``: which items have the bound, the others
counted per reason), ``distributions``, ``conditions``, ``inliers`` (with outlier injection) and ``visibility``
(with a board partly out of view), both from :mod:`checkerpose.eval.report_views` and absent where the results lack
their columns, ``bias`` (each detector's row linking to the item of its largest corner residual), ``ambiguity``
(one sentence when no estimate is on the far branch; else each group linking to its worst far-branch item),
``worst`` (the gallery: a few failed items first, then the largest perspective errors), ``items``
(:mod:`checkerpose.eval.report_items`: the worst item of every table row, the gallery's and the failed ones, at
most :data:`MAX_ITEM_SECTIONS`; the tables and the gallery link to them), ``impairments`` (sweeps), ``paper`` and
``provenance``.

Figures are inline SVG (matplotlib, :mod:`checkerpose.eval.figures`: Okabe–Ito colours, titles that state
the finding), thumbnails base64 PNG, tables plain HTML; a Content-Security-Policy forbids every external
request, and the only script sorts the tables and filters the pivot. Every string taken from data goes
through Jinja2's autoescaping, and matplotlib draws it literally (its ``$`` escaped, so a name like ``$x^$``
is text, never mathtext).

Every input is checked before anything is drawn: a missing column, a cell that is not what its column
holds, a NaN or infinite value (read by :mod:`checkerpose.eval.results`), a Monte Carlo or dataset file of
the wrong shape (the manifest is read by :mod:`checkerpose.eval.manifest`) raise a :class:`ReportError` (a
ValueError) naming the file, the line (or key) and what was expected and found. Reading the inputs loads no
detector, estimator or renderer, and OpenCV only to draw a thumbnail. Dense figures stay small: point sets
above :data:`RASTER_ABOVE` are rasterised inside the SVG, the bias arrows are a seeded random subset of at
most :data:`MAX_ARROWS` per detector (said in the caption) and the per-item sections are capped, so the
file's size does not grow with the number of rows (100 000 result rows: under 5 MB). Thumbnails are read
only from inside the dataset folder.
"""

from __future__ import annotations

import itertools
import json
import math
import warnings
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from jinja2 import Environment, PackageLoader, select_autoescape

from checkerpose.eval.figures import PALETTE, RASTER_ABOVE, svg_context
from checkerpose.eval.figures import dense as _dense
from checkerpose.eval.figures import inline as _inline
from checkerpose.eval.figures import literal as _literal
from checkerpose.eval.figures import log_scale as _log_scale
from checkerpose.eval.figures import new_figure as _new_figure
from checkerpose.eval.figures import svg as _svg
from checkerpose.eval.manifest import MANIFEST_FILE, Manifest, ManifestError, read_manifest
from checkerpose.eval.report_files import ReportError
from checkerpose.eval.report_files import read_json_file as _read_json
from checkerpose.eval.report_files import read_table as _read_table
from checkerpose.eval.report_views import symmetric_sentence, worst_of
from checkerpose.eval.results import (
    RESULT_COLUMNS,
    corners_path,
    corners_problem,
    read_corners,
    read_results,
    summarise,
)
from checkerpose.io import (
    Argument,
    atomic_path,
    is_finite_number,
    is_integer,
    refuse_existing,
)
from checkerpose.provenance import provenance
from checkerpose.subsets import SUBSETS

__all__ = [
    "MAX_ARROWS",
    "MAX_FIGURE_DETECTORS",
    "MAX_ITEM_SECTIONS",
    "PIVOT_TOP_EFFICIENCY",
    "RASTER_ABOVE",
    "RESULT_COLUMNS",
    "SUBSAMPLE_SEED",
    "ReportError",
    "ReportWarning",
    "build_report",
    "load_manifest",
    "load_montecarlo",
    "write_report",
]

BIAS_SCALE = 200
#: A detector's mean bias above this (px) is called out in the bias figure's title.
BIAS_LIMIT_PX = 0.02
#: Items in the worst-items gallery, and of them at most this many failed ones first (unless too few others).
WORST = 4
WORST_FAILED = 2
#: Bias arrows drawn per detector at most; more corners are subsampled (the table still uses all).
MAX_ARROWS = 2000
#: Detectors drawn in each report figure (the error distributions, the bias arrows); every detector stays in the
#: tables. Chosen by :func:`_drawn_detectors` so that the page's size does not grow with the detector count.
MAX_FIGURE_DETECTORS = 12
#: Panels per row of the bias figure (a row of 12 equal-aspect panels would be squeezed flat).
BIAS_COLUMNS = 4
#: Seed of that subsample (numpy's default_rng): the same corners are drawn every time.
SUBSAMPLE_SEED = 0
MONTECARLO_SCHEMA = "checkerpose.montecarlo/1"
#: Per-item sections at most (each holds an image); further items the tables name are listed without one.
MAX_ITEM_SECTIONS = 16
#: Seed of the verdict's and the comparison's bootstrap intervals (the same report every time).
VERDICT_SEED = 0


# The arguments of write_report named in messages (checkerpose.io.WordedError); a command's option may word them.
_OUT_PATH, _DATASET = Argument("out_path"), Argument("dataset")


class ReportWarning(UserWarning):
    """Something the report leaves out, and why (also written into the report)."""


# ----------------------------------------------------------------------------------------------- reading JSON


def _json_number(value, where: str, integer: bool = False, allow_null: bool = True, minimum: float | None = 0.0):
    if value is None and allow_null:
        return None
    good = is_integer(value) if integer else is_finite_number(value)
    if not good or (minimum is not None and value < minimum):
        kind = "an integer" if integer else "a finite number"
        bound = f" ≥ {minimum:g}" if minimum is not None else ""
        raise ReportError(f"{where}: expected {kind}{bound}{' or null' if allow_null else ''}, found {value!r}")
    return value


_MC_NUMBERS = (
    "mean_attitude_error_deg",
    "median_attitude_error_deg",
    "p95_attitude_error_deg",
    "mean_translation_error_mm",
    "crlb_mean_attitude_error_deg",
    "efficiency",
)


#: A Monte Carlo result's inlier counts with outlier injection (``montecarlo --outliers``).
_MC_INLIER_COUNTS = (
    "outliers_injected",
    "inlier_trials",
    "true_inliers_kept",
    "true_inliers_total",
    "outliers_rejected",
    "outliers_total",
)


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
        raise ReportError(
            f"{path}: expected a JSON object (a Monte Carlo result, schema {MONTECARLO_SCHEMA!r}), "
            f"found {type(document).__name__}"
        )
    schema = document.get("schema")
    if isinstance(schema, str) and schema.startswith("checkerpose.montecarlo.sweep"):
        raise ReportError(
            f"{path}: is a Monte Carlo sweep (schema {schema!r}); the paper's table needs the "
            f"result of one run (schema {MONTECARLO_SCHEMA!r})"
        )
    if schema != MONTECARLO_SCHEMA:
        raise ReportError(f"{path}: key 'schema': expected {MONTECARLO_SCHEMA!r}, found {schema!r}")
    results = document.get("results")
    if not isinstance(results, list) or not results:
        raise ReportError(
            f"{path}: key 'results': expected a non-empty list of estimator results, found {results!r}"
            if not isinstance(results, list)
            else f"{path}: key 'results': expected estimator results, found an empty list"
        )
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
        for key in _MC_INLIER_COUNTS:  # with outlier injection (absent or null without)
            _json_number(result.get(key), f"{where}.{key}", integer=True)
        for key in ("mean_inlier_precision", "mean_inlier_recall"):
            value = _json_number(result.get(key), f"{where}.{key}")
            if value is not None and value > 1:
                raise ReportError(f"{where}.{key}: expected a fraction in [0, 1] or null, found {value!r}")
    scenario = document.get("scenario", {})
    if not isinstance(scenario, dict):
        raise ReportError(f"{path}: key 'scenario': expected an object, found {scenario!r}")
    _json_number(scenario.get("sigma_px"), f"{path}: scenario.sigma_px")
    _json_number(document.get("trials"), f"{path}: trials", integer=True)
    _json_number(document.get("seed"), f"{path}: seed", integer=True)
    if not isinstance(document.get("versions", {}), dict):
        raise ReportError(f"{path}: key 'versions': expected an object, found {document['versions']!r}")
    _check_outlier_settings(document.get("outliers"), f"{path}: outliers")
    return document


def _check_outlier_settings(settings: object, where: str) -> None:
    """A Monte Carlo file's ``outliers`` block: null (no injection) or an object with ``fraction`` in [0, 1),
    ``0 < px_min ≤ px_max`` pixels, finite, and an integer ``seed`` ≥ 0; :class:`ReportError` naming the key
    otherwise (:func:`checkerpose.eval.outliers.check_fraction`'s and ``check_px_range``'s ranges)."""
    if settings is None:
        return
    if not isinstance(settings, dict):
        raise ReportError(f"{where}: expected an object (fraction, px_min, px_max, seed) or null, found {settings!r}")
    missing = [key for key in ("fraction", "px_min", "px_max", "seed") if key not in settings]
    if missing:
        raise ReportError(f"{where}: missing key(s) {missing}")
    fraction = _json_number(settings["fraction"], f"{where}.fraction", allow_null=False)
    if fraction >= 1:
        raise ReportError(f"{where}.fraction: expected a share of the points in [0, 1), found {fraction!r}")
    low = _json_number(settings["px_min"], f"{where}.px_min", allow_null=False)
    high = _json_number(settings["px_max"], f"{where}.px_max", allow_null=False)
    if not 0 < low <= high:
        raise ReportError(f"{where}: expected 0 < px_min ≤ px_max pixels, found px_min {low!r}, px_max {high!r}")
    _json_number(settings["seed"], f"{where}.seed", integer=True, allow_null=False)


def load_manifest(dataset: Path | str) -> Manifest:
    """The manifest of a folder from ``checkerpose generate`` (:func:`checkerpose.eval.manifest.read_manifest`);
    :class:`ReportError` naming the file and the key for none, a foreign or a damaged one."""
    try:
        manifest = read_manifest(dataset)
    except ManifestError as error:
        raise ReportError(str(error)) from error
    if manifest is None:
        raise ReportError(
            f"{dataset}: expected a dataset folder from `checkerpose generate` (with {MANIFEST_FILE}), "
            f"found no {MANIFEST_FILE}"
        )
    return manifest


# ----------------------------------------------------------------------------------------------- figures


def _fmt(value, digits: int = 4) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _sort_key(value) -> str:
    """A cell's ``data-sort``: the number's repr (the browser sorts numerically), "" for none (always last)."""
    return "" if value is None or not np.isfinite(value) else repr(float(value))


def _groups(rows: list[dict], *fields: str) -> dict[tuple, list[dict]]:
    grouped: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        if row["estimator"]:
            grouped[tuple(row[f] for f in fields)].append(row)
    return dict(sorted(grouped.items()))


def _summary(rows: list[dict]) -> tuple[list[str], list[dict]]:
    """The full summary table: one row per detector × estimator × subset
    (:func:`~checkerpose.eval.results.summarise`); ``worse`` marks an efficiency above 2 (twice the bound),
    ``worst`` is the group's worst item (:func:`worst_of`), ``sort`` each cell's sort key."""
    header = [
        "detector",
        "estimator",
        "subset",
        "n",
        "failures",
        "mean δθ°",
        "median δθ°",
        "p95 δθ°",
        "mean Δt mm",
        "median Δt mm",
        "p95 Δt mm",
        "CRLB°",
        "efficiency",
        "photometric bound°",
        "pipeline efficiency",
        "worst item",
    ]
    groups = _groups(rows, "detector", "estimator", "subset")
    table = []
    for s in summarise(rows):
        numbers = (
            s.mean_rot_err_deg,
            s.median_rot_err_deg,
            s.p95_rot_err_deg,
            s.mean_trans_err_mm,
            s.median_trans_err_mm,
            s.p95_trans_err_mm,
            s.mean_crlb_rot_deg,
            s.efficiency,
            s.mean_photometric_crlb_rot_deg,
            s.pipeline_efficiency,
        )
        digits = (4, 4, 4, 3, 3, 3, 4, 2, 6, 2)
        table.append(
            {
                "cells": [
                    s.detector,
                    s.estimator,
                    s.subset,
                    s.n,
                    f"{s.failure_rate:.1%}",
                    *(_fmt(v, d) for v, d in zip(numbers, digits, strict=True)),
                ],
                "sort": ["", "", "", repr(s.n), repr(s.failure_rate), *map(_sort_key, numbers)],
                "worse": s.efficiency is not None and s.efficiency > 2.0,
                "worst": worst_of(groups[(s.detector, s.estimator, s.subset)]),
            }
        )
    return header, table


#: The pivot's colour scale: efficiency (mean δθ / mean CRLB) from 1 (the bound) to this, log-spaced; above it
#: the darkest colour, below 1 (an error under the bound, by chance with few items) the lightest.
PIVOT_TOP_EFFICIENCY = 10.0
#: Efficiencies shown in the pivot's legend.
PIVOT_LEGEND = (1.0, 1.5, 2.0, 3.0, 5.0, 10.0)
_NO_BOUND_COLOUR = "#e8e8e8"
#: The class of a pivot cell whose rows all failed (hatched, vermillion ink: the template's style).
ALL_FAILED_CLASS = "all-failed"


def _efficiency_colour(efficiency: float | None) -> tuple[str, str]:
    """The cell's background and ink for ``efficiency``: viridis (colour-blind safe, perceptually uniform,
    reversed: light yellow at the bound and below it, dark purple at :data:`PIVOT_TOP_EFFICIENCY` × it and
    above) on log10(efficiency); grey where there is no bound. Ink is white on dark cells."""
    if efficiency is None or not np.isfinite(efficiency):
        return _NO_BOUND_COLOUR, "#222"
    from matplotlib import colormaps

    position = np.clip(np.log10(max(efficiency, 1.0)) / np.log10(PIVOT_TOP_EFFICIENCY), 0.0, 1.0)
    red, green, blue, _ = colormaps["viridis_r"](float(position))
    luminance = 0.2126 * red + 0.7152 * green + 0.0722 * blue
    colour = f"#{round(red * 255):02x}{round(green * 255):02x}{round(blue * 255):02x}"
    return colour, "#fff" if luminance < 0.45 else "#111"


def _pivot_cell(subset: str, s) -> dict:
    """One pivot cell of the :class:`~checkerpose.eval.results.Summary` ``s`` (None: not run): ``text``,
    ``sort``, ``style``, ``css`` (:data:`ALL_FAILED_CLASS` where every row failed) and ``title``."""
    if s is None:
        return {"text": "", "sort": "", "style": "", "css": "", "title": f"{subset}: not run"}
    counts = f"n {s.n}; failures {s.failures}"
    if s.ok == 0:
        title = f"{subset}: all {s.n} failed, no error to average; {counts}"
        # sorted as the worst error there is: last going up, first going down (a group not run stays last)
        return {"text": "all failed", "sort": "Infinity", "style": "", "css": ALL_FAILED_CLASS, "title": title}
    if s.mean_rot_err_deg is None:
        efficiency = "none: no error against the truth (no ground truth?)"
    elif s.efficiency is None:
        efficiency = "no bound"
    elif s.efficiency < 1.0:
        efficiency = f"{s.efficiency:.2f}× the CRLB (below the bound: coloured as 1×)"
    else:
        efficiency = f"{s.efficiency:.2f}× the CRLB"
    if s.pipeline_efficiency is not None:
        efficiency += f", {s.pipeline_efficiency:.2f}× the photometric bound"
    return {
        "text": _fmt(s.mean_rot_err_deg),
        "sort": _sort_key(s.mean_rot_err_deg),
        "style": _style(*_efficiency_colour(s.efficiency)),
        "css": "",
        "title": f"{subset}: efficiency {efficiency}; {counts}; p95 {_fmt(s.p95_rot_err_deg)}°",
    }


def _pivot(rows: list[dict]) -> dict:
    """The pivot: one row per detector × estimator, one column per subset; each cell the mean δθ of that
    group coloured by its efficiency (:func:`_efficiency_colour`), its tooltip the efficiency, n, failures
    and p95, or "all failed" (:func:`_pivot_cell`); each row's worst item (:func:`worst_of`)."""
    summaries = {(s.detector, s.estimator, s.subset): s for s in summarise(rows)}
    present = {subset for _, _, subset in summaries}
    subsets = [s for s in SUBSETS if s in present] + sorted(present - set(SUBSETS))
    pairs = sorted({(detector, estimator) for detector, estimator, _ in summaries})
    groups = _groups(rows, "detector", "estimator")
    body = [
        {
            "detector": detector,
            "estimator": estimator,
            "cells": [_pivot_cell(subset, summaries.get((detector, estimator, subset))) for subset in subsets],
            "worst": worst_of(groups[(detector, estimator)]),
        }
        for detector, estimator in pairs
    ]
    legend = [
        {
            "label": "≤ 1×" if e == 1.0 else f"{e:g}×" + ("+" if e == PIVOT_TOP_EFFICIENCY else ""),
            "style": _style(*_efficiency_colour(e)),
            "css": "",
        }
        for e in PIVOT_LEGEND
    ]
    legend.append({"label": "no bound", "style": _style(*_efficiency_colour(None)), "css": ""})
    legend.append({"label": "all failed", "style": "", "css": ALL_FAILED_CLASS})
    return {"subsets": subsets, "rows": body, "legend": legend}


def _style(background: str, ink: str) -> str:
    return f"background:{background};color:{ink}"


def _drawn_detectors(first: Iterable[str], score: dict[str, float], what: str) -> tuple[list[str], str]:
    """At most :data:`MAX_FIGURE_DETECTORS` of the detectors in ``score`` (sorted by name) and the caption's
    sentence: those of ``first`` (the verdict's best and worst pair) that are in ``score``, then the largest
    ``score`` (ties by name); ``what`` names the score in the sentence. All of them (sentence "") when few."""
    names = sorted(score)
    if len(names) <= MAX_FIGURE_DETECTORS:
        return names, ""
    chosen = list(dict.fromkeys(d for d in first if d in score))[:MAX_FIGURE_DETECTORS]
    rest = sorted((d for d in names if d not in chosen), key=lambda d: (-score[d], d))
    chosen += rest[: MAX_FIGURE_DETECTORS - len(chosen)]
    sentence = (
        f"{len(chosen)} of {len(names)} detectors drawn (the verdict's best and worst pair's detectors first, then "
        f"those with the largest {what}); every detector is in the tables."
    )
    return sorted(chosen), sentence


def _verdict_detectors(verdict: dict) -> list[str]:
    """The detectors of the verdict's best and worst detector × estimator (none when there is no ranking)."""
    found = verdict["verdict"]
    return [p.detector for p in (found.best, found.worst) if p is not None]


def _error_detectors(rows: list[dict], first: Iterable[str] = ()) -> tuple[list[str], str]:
    """The detectors the error figures draw (:func:`_drawn_detectors` by mean δθ of their successful estimates,
    a detector with none first) and the captions' sentence ("" when all)."""
    errors: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        if r["estimator"] and r["ok"] and r["rot_err_deg"] is not None:
            errors[r["detector"]].append(r["rot_err_deg"])
    names = {r["detector"] for r in rows if r["estimator"]}
    score = {d: (float(np.mean(errors[d])) if errors[d] else math.inf) for d in names}
    return _drawn_detectors(first, score, "mean δθ (a detector with no successful estimate first)")


def _distributions(rows: list[dict], detectors: list[str]) -> str:
    """Box plots of δθ of ``detectors`` (columns) × subset (rows), one box per estimator."""
    estimated = [r for r in rows if r["estimator"] and r["detector"] in set(detectors)]
    estimators = sorted({r["estimator"] for r in estimated})
    subsets = SUBSETS
    figure = _new_figure(figsize=(4.2 * max(1, len(detectors)), 9))
    axes = figure.subplots(len(subsets), max(1, len(detectors)), squeeze=False)
    values: dict[tuple, list[float]] = defaultdict(list)
    fliers: list = []  # every box's outliers: rasterised together when they are many in all
    for r in estimated:
        if r["ok"] and r["rot_err_deg"] is not None and r["rot_err_deg"] > 0:  # a log axis
            values[(r["detector"], r["subset"], r["estimator"])].append(r["rot_err_deg"])
    for j, detector in enumerate(detectors):
        for i, subset in enumerate(subsets):
            ax = axes[i][j]
            labels = [e for e in estimators if values[(detector, subset, e)]]
            if labels:
                boxes = ax.boxplot(
                    [values[(detector, subset, e)] for e in labels],
                    orientation="horizontal",
                    tick_labels=[_literal(e) for e in labels],
                    showfliers=True,
                    flierprops={"markersize": 2, "markeredgecolor": PALETTE[4]},
                    medianprops={"color": PALETTE[5]},
                )
                fliers += boxes["fliers"]
                _log_scale(ax, "x")
            ax.set_title(
                _literal(f"{detector}, {subset}\n{_lowest_median(values, detector, subset, labels)}"), fontsize=9
            )
            ax.tick_params(which="both", labelsize=7)
            if i == len(subsets) - 1:
                ax.set_xlabel("attitude error δθ (deg)")
    many = _dense(sum(len(f.get_xdata()) for f in fliers))
    for artist in fliers:
        artist.set_rasterized(many)
    _tight_layout(figure, "error distributions")
    return _svg(figure)


def _lowest_median(values: dict[tuple, list[float]], detector: str, subset: str, estimators: list[str]) -> str:
    """A panel's finding: which estimator has the lowest median δθ, and how far above it the highest is."""
    medians = {e: float(np.median(values[(detector, subset, e)])) for e in estimators}
    if not medians:
        return "no successful estimate"
    best, worst = min(medians, key=medians.get), max(medians, key=medians.get)
    if best == worst or medians[best] <= 0:
        return f"median {medians[best]:.3g}°"
    return f"{best} lowest ({medians[best]:.3g}°), {worst} {medians[worst] / medians[best]:.2g}× above"


def _bound_finding(chosen: list[dict]) -> str:
    """The noise/tilt/distance panels' finding: the perspective method's mean δθ as a multiple of the mean
    bound of the same rows."""
    pairs = [(r["rot_err_deg"], r["crlb_rot_deg"]) for r in chosen if r["crlb_rot_deg"]]
    if not pairs:
        return "perspective, all corners (no bound)"
    error, bound = np.mean(pairs, axis=0)
    return f"perspective at {error / bound:.2g}× the bound"


def _trend_finding(chosen: list[dict], column: str, name: str) -> str:
    """A condition panel's finding: the perspective method's mean δθ in the highest third of ``column`` over
    that in the lowest third."""
    pairs = sorted((r[column], r["rot_err_deg"]) for r in chosen if r[column] is not None)
    third = len(pairs) // 3
    if third < 1:
        return f"δθ against {name}"
    low, high = np.mean([e for _, e in pairs[:third]]), np.mean([e for _, e in pairs[-third:]])
    if low <= 0:
        return f"δθ against {name}"
    return f"δθ ×{high / low:.2g} from the lowest to the highest third of {name}"


def _points_finding(points: list[float], errors: list[float]) -> str:
    """The points panel's finding: how much less error the most points give than the fewest."""
    if len(points) < 2 or min(errors) <= 0:
        return "mean δθ against points used"
    fewest, most = int(np.argmin(points)), int(np.argmax(points))
    gain = errors[fewest] / errors[most]
    return f"perspective: {gain:.2g}× less error with {points[most]:.0f} points than {points[fewest]:.0f}"


def _conditions(rows: list[dict], detectors: list[str]) -> str:
    """Error against noise, tilt and distance (``detectors``' perspective rows on all corners) and against the
    number of points (every row)."""
    from matplotlib.ticker import MaxNLocator

    drawn = set(detectors)
    chosen = [
        r
        for r in rows
        if r["estimator"] == "perspective"
        and r["subset"] == "all"
        and r["ok"]
        and r["rot_err_deg"] is not None
        and r["detector"] in drawn
    ]
    figure = _new_figure(figsize=(16, 3.6))
    axes = figure.subplots(1, 4)
    for ax, column, label in zip(
        axes[:3], ("corner_sigma_px", "tilt_deg", "distance_mm"), ("corner noise σ (px)", "tilt (deg)", "distance (mm)")
    ):
        for colour, detector in zip(itertools.cycle(PALETTE), sorted({r["detector"] for r in chosen})):
            points = sorted(
                (r[column], r["rot_err_deg"], r["crlb_rot_deg"])
                for r in chosen
                if r["detector"] == detector and r[column] is not None and r["crlb_rot_deg"]
            )
            if not points:
                continue
            x, err, crlb = np.array(points).T
            line = ax.plot(x, crlb, "-", linewidth=1, color=colour, label=_literal(f"{detector} CRLB"))[0]
            ax.plot(
                x,
                err,
                "o",
                markersize=3,
                color=line.get_color(),
                alpha=0.7,
                label=_literal(f"{detector} perspective"),
                rasterized=_dense(len(x)),
            )
        ax.set_xlabel(label)
        ax.xaxis.set_major_locator(MaxNLocator(5))  # a narrow range's long tick labels never overlap
        _log_scale(ax, "y")
        ax.set_ylabel("δθ (deg)")
        trend = _trend_finding(chosen, column, label.split(" (")[0])
        ax.set_title(f"{_bound_finding(chosen)}\n{trend}" if column == "corner_sigma_px" else trend, fontsize=9)
    ax = axes[3]
    subsets = SUBSETS[::-1]  # fewest points first

    def by_subset(estimator=None, column="rot_err_deg"):
        xs, ys = [], []
        for subset in subsets:
            group = [
                r
                for r in rows
                if r["estimator"]
                and r["subset"] == subset
                and r["ok"]
                and r[column] is not None
                and (estimator is None or r["estimator"] == estimator)
            ]
            if group:
                xs.append(np.mean([r["n_points"] for r in group]))
                ys.append(np.mean([r[column] for r in group]))
        return xs, ys

    lines = (PALETTE[0], PALETTE[4], PALETTE[2], PALETTE[5])  # Okabe–Ito without its light yellow: lines
    for colour, estimator in zip(lines, ("perspective", "projective", "church", "church4")):
        xs, ys = by_subset(estimator)
        if xs:
            ax.plot(xs, ys, "o-", color=colour, label=estimator)
    xs, ys = by_subset(column="crlb_rot_deg")
    if xs:
        ax.plot(xs, ys, "k--", label="CRLB")
    _log_scale(ax, "x")
    _log_scale(ax, "y")
    ax.set_xlabel("points used")
    ax.set_ylabel("mean δθ (deg)")
    ax.set_title(_points_finding(*by_subset("perspective")), fontsize=9)
    for ax, size in ((axes[3], 7), (axes[0], 6)):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=size)
    _tight_layout(figure, "error against conditions")
    return _svg(figure)


def _arrow_subset(n: int) -> np.ndarray:
    """Indices of the corners drawn: all, or :data:`MAX_ARROWS` of them at random (seed :data:`SUBSAMPLE_SEED`)."""
    if n <= MAX_ARROWS:
        return np.arange(n)
    return np.sort(np.random.default_rng(SUBSAMPLE_SEED).choice(n, MAX_ARROWS, replace=False))


def _bias(
    corners: dict[str, np.ndarray], width: float, height: float, first: Iterable[str] = ()
) -> tuple[str, list[dict], str]:
    """The bias arrows' SVG (at most :data:`MAX_FIGURE_DETECTORS` detectors), every detector's table row, and
    the caption's sentence on which detectors are drawn ("" when all)."""
    detectors = sorted(set(corners["detector"]))
    score = {}
    for detector in detectors:
        mine = corners["detector"] == detector
        score[detector] = math.hypot(float(np.mean(corners["du"][mine])), float(np.mean(corners["dv"][mine])))
    drawn_names, drawn_sentence = _drawn_detectors(first, score, "mean bias")
    columns = min(len(drawn_names), BIAS_COLUMNS)
    grid_rows = math.ceil(len(drawn_names) / columns)
    figure = _new_figure(figsize=(5 * columns, 4 * grid_rows + 0.6))
    grid = figure.subplots(grid_rows, columns, squeeze=False).ravel()
    for unused in grid[len(drawn_names) :]:
        unused.set_axis_off()
    axes = iter(grid)
    table = []
    for detector in detectors:
        mine = corners["detector"] == detector
        u, v, du, dv = (corners[k][mine] for k in ("u_true", "v_true", "du", "dv"))
        if detector not in drawn_names:
            table.append(_bias_row(detector, len(u), 0, du, dv))
            continue
        ax = next(axes)
        shown = _arrow_subset(len(u))
        ax.quiver(
            u[shown],
            v[shown],
            du[shown] * BIAS_SCALE,
            dv[shown] * BIAS_SCALE,
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.003,
            color=PALETTE[4],
            rasterized=_dense(len(shown)),
        )
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_aspect("equal")
        drawn = "" if len(shown) == len(u) else f"; {len(shown)} of {len(u)} corners drawn"
        ax.set_title(_literal(f"{detector} (×{BIAS_SCALE}{drawn})"), fontsize=9)
        table.append(_bias_row(detector, len(u), len(shown), du, dv))
    largest = max(table, key=lambda b: math.hypot(float(b["du"]), float(b["dv"])))
    size = math.hypot(float(largest["du"]), float(largest["dv"]))
    verdict = "above" if size > BIAS_LIMIT_PX else "below"
    figure.suptitle(
        _literal(f"largest mean bias: {largest['detector']}, {size:.3f} px ({verdict} {BIAS_LIMIT_PX:g} px)"),
        fontsize=10,
    )
    _tight_layout(figure, "detector bias")
    return _svg(figure), table, drawn_sentence


def _bias_row(detector: str, n: int, shown: int, du: np.ndarray, dv: np.ndarray) -> dict:
    """One row of the bias table: ``n`` corners, ``shown`` of them drawn, residuals ``du``, ``dv`` (n,) px."""
    return {
        "detector": detector,
        "n": n,
        "drawn": shown,
        "du": f"{np.mean(du):+.4f}",
        "dv": f"{np.mean(dv):+.4f}",
        "rms": f"{np.sqrt(np.mean(du**2 + dv**2)):.4f}",
    }


def _ambiguity(rows: list[dict]) -> dict:
    """The far-branch rates per detector × estimator × subset (``table``, each row's ``worst`` the item of its
    largest far-branch δθ) and one sentence saying what they show (``sentence``); an all-zero table is replaced
    by the sentence alone (``table`` empty)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        if row["estimator"] and row["ok"] and row["rot_err_deg"] is not None and row["crlb_rot_deg"]:
            groups[(row["detector"], row["estimator"], row["subset"])].append(row)
    table = []
    for (detector, estimator, subset), group in sorted(groups.items()):
        far = [r for r in group if r["rot_err_deg"] > max(1.0, 20 * r["crlb_rot_deg"])]
        flips = len(far)
        table.append(
            {
                "detector": detector,
                "estimator": estimator,
                "subset": subset,
                "n": len(group),
                "flips": flips,
                "rate": f"{flips / len(group):.1%}",
                "share": flips / len(group),
                "worst": max(far, key=lambda r: (r["rot_err_deg"], r["item"]))["item"] if far else "",
            }
        )
    estimates, flips = sum(a["n"] for a in table), sum(a["flips"] for a in table)
    if not table:
        return {"table": [], "sentence": "No successful estimate with a bound to test."}
    if flips == 0:
        sentence = f"None of the {estimates} successful estimates lies on the far branch."
        return {"table": [], "sentence": sentence}
    top = max(table, key=lambda a: a["share"])
    sentence = (
        f"{flips} of {estimates} successful estimates lie on the far branch; the highest rate is {top['rate']} "
        f"({top['detector']} + {top['estimator']}, {top['subset']})."
    )
    shown = [a for a in table if a["flips"]]
    return {"table": shown, "sentence": sentence, "others": len(table) - len(shown)}


def _gallery_rows(rows: list[dict]) -> list[dict]:
    """The gallery's rows, one per item, worst first: up to :data:`WORST_FAILED` failed items (a failed
    detection before a failed estimate, then by item), then the successful perspective estimates on all
    corners by largest δθ, :data:`WORST` items in all (either kind fills what the other leaves)."""
    failed: dict[str, dict] = {}
    for row in sorted((r for r in rows if not r["ok"]), key=lambda r: (bool(r["estimator"]), r["item"])):
        failed.setdefault(row["item"], row)
    scored = [
        r
        for r in rows
        if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"] and r["rot_err_deg"] is not None
    ]
    largest: dict[str, dict] = {}
    for row in sorted(scored, key=lambda r: (-r["rot_err_deg"], r["item"])):
        if row["item"] not in failed:
            largest.setdefault(row["item"], row)
    failed_rows, largest_rows = list(failed.values()), list(largest.values())
    n_failed = min(len(failed_rows), max(WORST_FAILED, WORST - len(largest_rows)))
    return (failed_rows[:n_failed] + largest_rows)[:WORST]


def _thumbnails(
    rows: list[dict], corners: dict[str, np.ndarray] | None, dataset: Path | None
) -> tuple[list[dict], list[str], str]:
    """Thumbnails of the worst items (:func:`_gallery_rows`, drawn by
    :func:`checkerpose.eval.report_items.item_thumbnails`), a note for each worst item left out (why), and a
    hint when none can be."""
    if dataset is None:
        return [], [], "No dataset folder was given: thumbnails of the worst items need the generated folder."
    chosen = _gallery_rows(rows)
    if not chosen:
        return [], [], "No failed item and no successful perspective estimate with ground truth to show."
    from checkerpose.eval.report_items import item_thumbnails

    thumbs, notes = item_thumbnails(chosen, corners, dataset, limit=len(chosen))  # a broken truth: the report's error
    return thumbs, notes, ""


def _paper_table(montecarlo: dict | None) -> dict | None:
    if montecarlo is None:
        return None
    header = [
        "estimator",
        "points",
        "failures",
        "mean δθ°",
        "median δθ°",
        "p95 δθ°",
        "mean Δt mm",
        "CRLB°",
        "efficiency",
        "paper°",
    ]
    rows = [
        [
            r["estimator"],
            r["n_points"],
            r["failures"],
            _fmt(r["mean_attitude_error_deg"]),
            _fmt(r["median_attitude_error_deg"]),
            _fmt(r["p95_attitude_error_deg"]),
            _fmt(r["mean_translation_error_mm"], 3),
            _fmt(r["crlb_mean_attitude_error_deg"]),
            _fmt(r["efficiency"], 3),
            "" if r.get("paper_mean_attitude_error_deg") is None else f"{r['paper_mean_attitude_error_deg']:.2f}",
        ]
        for r in montecarlo["results"]
    ]
    scenario = montecarlo.get("scenario", {})
    caption = (
        f"Monte Carlo, {scenario.get('name', '?')}: {montecarlo.get('trials')} trials, "
        f"σ = {scenario.get('sigma_px')} px, seed {montecarlo.get('seed')}."
    )
    if any(r.get("outliers_injected") is not None for r in montecarlo["results"]):
        header += ["mean precision", "mean recall", "true inliers kept", "outliers rejected"]
        for cells, r in zip(rows, montecarlo["results"], strict=True):
            if r.get("mean_inlier_recall") is None and r.get("true_inliers_total") is None:
                cells += ["uses every point", "–", "–", "–"]
                continue
            cells += [
                _fmt(r.get("mean_inlier_precision")),
                _fmt(r.get("mean_inlier_recall")),
                _count_cell(r.get("true_inliers_kept") or 0, r.get("true_inliers_total") or 0)["text"],
                _count_cell(r.get("outliers_rejected") or 0, r.get("outliers_total") or 0)["text"],
            ]
        settings = montecarlo.get("outliers")
        if isinstance(settings, dict):
            caption += (
                f" Outliers: {settings.get('fraction')} of the points moved {settings.get('px_min')}–"
                f"{settings.get('px_max')} px (seed {settings.get('seed')})."
            )
    return {"header": header, "rows": rows, "caption": caption}


def _tight_layout(figure, name: str) -> None:
    """``figure.tight_layout()``; where matplotlib cannot apply it (decorations larger than the figure), a
    :class:`ReportWarning` naming the figure instead of matplotlib's own."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        figure.tight_layout()
    for other in (w for w in caught if "Tight layout not applied" not in str(w.message)):
        warnings.warn(other.message, other.category, 2)  # anything else passes through as it was
    if any("Tight layout not applied" in str(w.message) for w in caught):
        warnings.warn(f"the {name} figure is drawn without tight layout: its labels may overlap", ReportWarning, 2)


def _warn(notes: Iterable[str]) -> None:
    for note in notes:
        warnings.warn(note, ReportWarning, stacklevel=3)


# ----------------------------------------------------------------------------------------------- the report


def _sweeps(paths: Iterable[Path | str]) -> list[dict]:
    """Each sweep CSV (``checkerpose sweep``) as figures of its key: all corners and the four outer ones."""
    from checkerpose.eval.sweep import read_sweep_csv, sweep_figure

    sections = []
    for path in paths:
        points = _read_table(read_sweep_csv, Path(path))
        subsets = [s for s in ("outer4", "all") if any(p.subset == s for p in points)]
        keys = sorted({p.key for p in points})
        sections.append(
            {
                "name": Path(path).name,
                "key": ", ".join(keys),
                "figures": [_inline(sweep_figure([p for p in points if p.key == k], s)) for k in keys for s in subsets],
            }
        )
    return sections


def _largest_residuals(corners: dict[str, np.ndarray] | None) -> dict[str, str]:
    """Per detector, the item of its largest corner residual ‖(du, dv)‖ (the bias table links to it)."""
    if corners is None:
        return {}
    size = np.hypot(corners["du"], corners["dv"])
    largest = {}
    for detector in sorted(set(corners["detector"])):
        mine = np.flatnonzero(corners["detector"] == detector)
        largest[detector] = str(corners["item"][mine[np.argmax(size[mine])]])
    return largest


def _detector_worst(rows: list[dict], detector: str) -> str:
    """The worst item of ``detector`` as a detection: one whose detection failed (a row without an estimator
    not ok) first, else its largest corner RMS against the truth; "" when it has neither."""
    mine = [r for r in rows if r["detector"] == detector]
    failed = [r["item"] for r in mine if not r["estimator"] and not r["ok"]]
    if failed:
        return min(failed)
    measured = [r for r in mine if r["corner_rms_px"] is not None]
    return max(measured, key=lambda r: (r["corner_rms_px"], r["item"]))["item"] if measured else ""


def _comparison_items(comparison: dict | None, rows: list[dict]) -> tuple[dict[tuple, str], list[str]]:
    """The candidate's worst item of each compared (detector, estimator, subset) — a combination's
    :func:`worst_of`, a detector's corner RMS its :func:`_detector_worst` — and those of the significant
    changes (worse, then better) in order; a combination without candidate rows has none."""
    if comparison is None:
        return {}, []
    groups = _groups(rows, "detector", "estimator", "subset")
    order = {"worse": 0, "better": 1, "same": 2}
    worst: dict[tuple, str] = {}
    significant: list[str] = []
    for change in sorted(comparison["comparison"].changes, key=lambda c: order[c.direction]):
        key = (change.detector, change.estimator, change.subset)
        if key not in worst:
            group = groups.get(key)
            worst[key] = worst_of(group) if group else _detector_worst(rows, change.detector) if not key[1] else ""
        if worst[key] and change.direction != "same":
            significant.append(worst[key])
    return {key: item for key, item in worst.items() if item}, significant


def _section_items(
    rows: list[dict],
    thumbnails: list[dict],
    pivot: dict,
    summary: list[dict],
    tables: dict[str, list[str]],
    comparison: tuple[dict[tuple, str], list[str]],
) -> tuple[list[str], list[str]]:
    """The items given a section of their own, in order — the worst-items gallery's, each pivot row's worst,
    each bias row's (``tables["bias"]``) and far-branch row's (``tables["ambiguity"]``), the significant
    comparisons', the failed ones, each inlier or visibility row's (``tables["views"]``), each summary row's
    worst, the other comparisons' — at most
    :data:`MAX_ITEM_SECTIONS`; and the rest of them (listed without a section)."""
    failed = sorted({r["item"] for r in rows if not r["ok"]})
    compared, significant = comparison
    wanted = [t["item"] for t in thumbnails] + [r["worst"] for r in pivot["rows"]]
    wanted += tables["bias"] + tables["ambiguity"] + significant + failed + tables.get("views", [])
    wanted += [r["worst"] for r in summary]
    wanted += list(compared.values())
    wanted = list(dict.fromkeys(wanted))
    return wanted[:MAX_ITEM_SECTIONS], wanted[MAX_ITEM_SECTIONS:]


def _item_sections(
    rows: list[dict], corners: dict[str, np.ndarray] | None, dataset: Path | None, items: list[str]
) -> tuple[list[dict], dict[str, str]]:
    """The per-item sections of ``items`` (:mod:`checkerpose.eval.report_items`; each says why it has no
    figure, if so) and each sectioned item's HTML id (the tables and the gallery link to it)."""
    from checkerpose.eval.report_items import item_sections

    sections, _notes = item_sections(rows, corners, dataset, items)
    return sections, {section["item"]: section["anchor"] for section in sections}


def _count_cell(part: int, whole: int) -> dict:
    """A table cell "part of whole" (e.g. "37,990 / 38,000"), sorted by the fraction ("" for none)."""
    if not whole:
        return {"text": "–", "sort": ""}
    return {"text": f"{part:,} / {whole:,}", "sort": repr(part / whole)}


def _rate_cells(n: int, rate: float) -> list[dict]:
    """The cells of a group's size and failure rate."""
    return [{"text": f"{n:,}", "sort": repr(n)}, {"text": f"{rate:.1%}", "sort": repr(rate)}]


def _error_cells(group) -> list[dict]:
    """The cells of a group's mean δθ, mean CRLB (degrees) and efficiency (their ratio)."""
    return [
        _number_cell(group.mean_rot_err_deg),
        _number_cell(group.mean_crlb_rot_deg),
        _number_cell(group.efficiency, 2),
    ]


def _number_cell(value: float | None, digits: int = 4) -> dict:
    return {"text": _fmt(value, digits), "sort": _sort_key(value)}


def _inlier_view(rows: list[dict]) -> dict | None:
    """The inlier view (:mod:`checkerpose.eval.report_views`): its table rows, finding and caption; None
    without outlier injection (no ``n_outliers``). Its figure is drawn by :func:`_view_figures`."""
    from checkerpose.eval.report_views import has_inlier_view, inlier_finding, inlier_groups

    if not has_inlier_view(rows):
        return None
    groups = inlier_groups(rows)
    if not groups:  # injection recorded only on rows without an estimate
        return None
    table = []
    for g in groups:
        every, empty = {"text": "uses every point", "sort": ""}, {"text": "–", "sort": ""}
        if g.robust and not g.rated:  # a robust estimator that failed every row of the group
            every = {"text": "no row scored", "sort": ""}
        table.append(
            {
                "detector": g.detector,
                "estimator": g.estimator,
                "subset": g.subset,
                "robust": g.robust,
                "cells": [
                    *_rate_cells(g.n, g.failure_rate),
                    _number_cell(g.mean_precision) if g.robust and g.rated else every,
                    _number_cell(g.mean_recall) if g.robust else empty,
                    _count_cell(g.true_inliers_kept, g.true_inliers) if g.robust else empty,
                    _count_cell(g.outliers_rejected, g.outliers) if g.robust else empty,
                    *_error_cells(g),
                ],
                "worst": g.worst,
            }
        )
    return {"groups": groups, "table": table, "finding": inlier_finding(groups)}


def _visibility_view(rows: list[dict]) -> dict | None:
    """The visibility view (:mod:`checkerpose.eval.report_views`): its table rows, finding and notes; None
    when no board was partly out of view (no ``fraction_visible`` below 1 and, without truth, no subset
    ``visible``)."""
    from checkerpose.eval.report_views import has_visibility_view, visibility_bins, visibility_finding

    if not has_visibility_view(rows):
        return None
    found = visibility_bins(rows)

    def percent_cell(value: float | None) -> dict:
        return {"text": "–" if value is None else f"{100 * value:.1f} %", "sort": _sort_key(value)}

    table = [
        {
            "detector": b.detector,
            "estimator": b.estimator,
            "basis": b.basis,
            "bin": b.label,
            "index": b.index,
            "cells": [
                {"text": f"{b.n:,}", "sort": repr(b.n)},
                percent_cell(b.mean_fraction_visible),
                percent_cell(b.mean_fraction_seen),
                percent_cell(b.mean_found_of_visible),
                {"text": f"{b.failures:,}", "sort": repr(b.failures)},
                {"text": f"{b.failure_rate:.1%}", "sort": repr(b.failure_rate)},
                *_error_cells(b),
            ],
            "worst": b.worst,
        }
        for b in found.bins
    ]
    notes = []
    if found.unbinned:
        one = found.unbinned == 1
        notes.append(
            f"{found.unbinned:,} detection{'' if one else 's'} without truth that found no corner (no board "
            f"found) {'is' if one else 'are'} not binned: nothing says how much of the board was in view."
        )
    if found.not_run:
        one = found.not_run == 1
        notes.append(
            f"{found.not_run:,} detection × estimator pair{'' if one else 's'} {'is' if one else 'are'} left out: "
            f"the estimator gave no row on that many corners where others did."
        )
    finding = visibility_finding(found.bins) if found.bins else "No detection to bin."
    return {"bins": found.bins, "table": table, "finding": finding, "notes": notes}


def _view_figures(inliers: dict | None, visibility: dict | None) -> dict[str, str]:
    """The views' figures and captions (inside :func:`svg_context`): "" where a view is absent."""
    from checkerpose.eval.report_views import inlier_figure, visibility_figure

    figures = {"inliers": "", "inliers_caption": "", "visibility": "", "visibility_caption": ""}
    if inliers is not None:
        figures["inliers"], figures["inliers_caption"] = inlier_figure(inliers["groups"])
    if visibility is not None and visibility["bins"]:
        figures["visibility"], figures["visibility_caption"] = visibility_figure(visibility["bins"])
    return figures


def _photometric_note(rows: list[dict]) -> dict:
    """What the report says of the photometric bound's coverage
    (:func:`~checkerpose.eval.results.photometric_coverage`): ``text`` (one sentence), ``reasons`` (each reason with
    its item count, the most common first) and the counts."""
    from checkerpose.eval.results import photometric_coverage

    coverage = photometric_coverage(rows)
    if not coverage.recorded:
        text = (
            "These results carry no photometric bound (no photometric_crlb_rot_deg: written before it existed), so "
            "no pipeline efficiency."
        )
    elif coverage.with_bound == coverage.items:
        text = f"Every one of the {coverage.items:,} items has a photometric bound."
    elif not coverage.with_bound:
        text = f"None of the {coverage.items:,} items has a photometric bound, so no pipeline efficiency; why:"
    else:
        text = (
            f"{coverage.with_bound:,} of the {coverage.items:,} items have a photometric bound (the pipeline "
            f"efficiencies are over their rows); the {coverage.without_bound:,} others have none, why:"
        )
    return {
        "text": text,
        "reasons": [{"reason": reason, "n_items": count} for reason, count in coverage.reasons],
        "n_items": coverage.items,
        "with_bound": coverage.with_bound,
        "recorded": coverage.recorded,
    }


def _number_text(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}g}"


def _verdict(rows: list[dict], corners: dict[str, np.ndarray] | None) -> dict:
    """What the report found (:func:`checkerpose.eval.verdict.find_verdict`), its figure, and each detector's
    claim as the template writes it (the numbers also as ``repr`` for the page's data attributes)."""
    from checkerpose.eval.verdict import find_verdict, percent, verdict_figure

    verdict = find_verdict(rows, corners, seed=VERDICT_SEED)
    claims = [
        {
            "detector": claim.detector,
            "n_items": claim.n_items,
            "ratio": "" if claim.ratio is None else repr(claim.ratio),
            "ratio_low": "" if claim.ratio_low is None else repr(claim.ratio_low),
            "ratio_high": "" if claim.ratio_high is None else repr(claim.ratio_high),
            "ratio_text": _number_text(claim.ratio),
            "interval_text": (
                f"{_number_text(claim.ratio_low)}–{_number_text(claim.ratio_high)}"
                if claim.ratio_low is not None and claim.ratio_high is not None
                else claim.interval_note or "none"
            ),
        }
        for claim in verdict.claims
    ]
    return {
        "verdict": verdict,
        "claims": claims,
        "figure": verdict_figure(verdict),
        "failure_percent": percent(verdict.failure_rate),  # never rounded to 0 % or 100 % unless exactly
    }


def _comparison(baseline: Path | str | None, rows: list[dict], name: str) -> dict | None:
    """The baseline-vs-candidate section (:func:`checkerpose.eval.compare.comparison_section`), None without a
    baseline."""
    if baseline is None:
        return None
    from checkerpose.eval.compare import comparison_section

    return comparison_section(baseline, rows, name, seed=VERDICT_SEED)


def build_report(
    results_path: Path | str,
    montecarlo_path: Path | str | None = None,
    dataset: Path | str | None = None,
    sweeps: Iterable[Path | str] = (),
    baseline: Path | str | None = None,
) -> str:
    """The report's HTML text.

    Parameters
    ----------
    results_path : RESULTS.csv or .parquet from ``checkerpose run``; ``RESULTS_corners.csv`` beside it is shown
        only when it is this run's: every corner row's (item, detector, run_id) is a row of the results, and
        a pair of files without run ids (written before they existed) also has the corners not older
    montecarlo_path : JSON from ``checkerpose montecarlo --json``, optional
    dataset : the generated folder, optional (thumbnails, provenance); only files inside it are read
    sweeps : CSV files from ``checkerpose sweep`` (pose error against one impairment each), optional
    baseline : RESULTS.csv or .parquet of an earlier run, optional: shown beside these results with the deltas
        and their 95 % bootstrap intervals (:mod:`checkerpose.eval.compare`)

    Raises
    ------
    ReportError
        Any input that is not what it should be (see :func:`~checkerpose.eval.results.read_results`,
        :func:`~checkerpose.eval.results.read_corners`, :func:`load_montecarlo`, :func:`load_manifest`): a
        ValueError whose message names the file and the column or key.

    Warns
    -----
    ReportWarning
        For what is left out (a stale corners file, a thumbnail not read), also said in the report.
    """

    results_path = Path(results_path)
    rows = _read_table(read_results, results_path)
    if not rows:
        raise ReportError(f"{results_path}: expected result rows, found only the header")
    montecarlo = load_montecarlo(montecarlo_path) if montecarlo_path is not None else None
    dataset = Path(dataset) if dataset is not None else None
    manifest = load_manifest(dataset) if dataset is not None else None
    if manifest is not None:
        unknown = sorted({r["item"] for r in rows} - set(manifest.items))
        if unknown:
            raise ReportError(
                f"{manifest.path}: key 'items' lacks {len(unknown)} item(s) of "
                f"{results_path.name} (e.g. {unknown[:3]}); expected ",
                _DATASET,
                " to be the folder the results were scored from",
            )
    corner_file = corners_path(results_path)
    corners, corners_note = None, ""
    if corner_file.exists():
        corners = _read_table(read_corners, corner_file)
        corners_note = corners_problem(corner_file, corners, results_path, rows)
        if corners_note or not len(corners["item"]):
            corners = None
    if manifest is not None:
        width, height = manifest.width, manifest.height
    elif corners is not None:
        width, height = corners["u_true"].max() * 1.1, corners["v_true"].max() * 1.1
    comparison = _comparison(baseline, rows, results_path.name)
    thumbnails, thumbnails_notes, thumbnails_hint = _thumbnails(rows, corners, dataset)
    summary_header, summary = _summary(rows)
    pivot = _pivot(rows)
    ambiguity = _ambiguity(rows)
    largest_residuals = _largest_residuals(corners)
    compared = _comparison_items(comparison, rows)
    inliers, visibility = _inlier_view(rows), _visibility_view(rows)
    tables = {"bias": list(largest_residuals.values()), "ambiguity": [a["worst"] for a in ambiguity["table"]]}
    tables["views"] = [r["worst"] for view in (inliers, visibility) if view is not None for r in view["table"]]
    chosen, unsectioned = _section_items(rows, thumbnails, pivot, summary, tables, compared)
    sections, anchors = _item_sections(rows, corners, dataset, chosen)  # the last input read
    comparison_links = {
        key: {"item": item, "anchor": anchors[item]} for key, item in compared[0].items() if item in anchors
    }
    _warn(([corners_note] if corners_note else []) + [f"thumbnail of {note}" for note in thumbnails_notes])
    with svg_context():
        verdict = _verdict(rows, corners)
        first = _verdict_detectors(verdict)
        error_detectors, distributions_drawn = _error_detectors(rows, first)
        figures = {
            "distributions": _distributions(rows, error_detectors),
            "conditions": _conditions(rows, error_detectors),
            "bias": "",
        }
        figures.update(_view_figures(inliers, visibility))
        sweep_sections = _sweeps(sweeps)
        bias: list[dict] = []
        bias_drawn = ""
        if corners is not None:
            figures["bias"], bias, bias_drawn = _bias(corners, width, height, first)
            for b in bias:
                b["worst"] = largest_residuals[b["detector"]]
    made_with = [("results", results_path.name), *provenance().items()]
    if manifest is not None:
        made_with += [
            ("dataset", manifest.name),
            ("config sha256", manifest.config_sha256),
            ("root seed", manifest.seed),
            ("items", manifest.count),
        ]
        made_with += [(f"{k} (dataset)", v) for k, v in manifest.versions.items()]
    if montecarlo is not None:
        made_with += [("Monte Carlo seed", montecarlo.get("seed")), ("Monte Carlo trials", montecarlo.get("trials"))]
        made_with += [(f"{k} (Monte Carlo)", v) for k, v in montecarlo.get("versions", {}).items()]
    environment = Environment(
        loader=PackageLoader("checkerpose.eval", "templates"),
        autoescape=select_autoescape(["html", "j2"], default=True),
    )
    return environment.get_template("report.html.j2").render(
        title=results_path.name,
        n_rows=len(rows),
        n_items=len({r["item"] for r in rows}),
        detectors=sorted({r["detector"] for r in rows}),
        estimators=sorted({r["estimator"] for r in rows if r["estimator"]}),
        verdict=verdict,
        comparison=comparison,
        comparison_links=comparison_links,
        pivot=pivot,
        pivot_top=PIVOT_TOP_EFFICIENCY,
        summary_header=summary_header,
        summary=summary,
        anchors=anchors,
        item_sections=sections,
        unsectioned=unsectioned,
        max_item_sections=MAX_ITEM_SECTIONS,
        figures=figures,
        bias=bias,
        bias_scale=BIAS_SCALE,
        bias_subsampled=any(0 < b["drawn"] < b["n"] for b in bias),
        bias_drawn=bias_drawn,
        distributions_drawn=distributions_drawn,
        max_arrows=MAX_ARROWS,
        subsample_seed=SUBSAMPLE_SEED,
        corners_name=corner_file.name,
        corners_note=corners_note,
        ambiguity=ambiguity,
        inliers=inliers,
        visibility=visibility,
        symmetric=symmetric_sentence(rows),
        photometric=_photometric_note(rows),
        thumbnails=thumbnails,
        thumbnails_notes=thumbnails_notes,
        thumbnails_hint=thumbnails_hint,
        worst_by=f"up to {WORST_FAILED} failed items first, then perspective on all corners by largest δθ",
        paper=_paper_table(montecarlo),
        sweeps=sweep_sections,
        provenance=made_with,
        config=json.dumps(manifest.config, indent=2) if manifest is not None else "",
    )


def write_report(
    results_path,
    out_path,
    montecarlo_path=None,
    dataset=None,
    force: bool = False,
    sweeps: Iterable = (),
    baseline: Path | str | None = None,
) -> Path:
    """Build the report and write it atomically to ``out_path``.

    Refused before any work: an ``out_path`` not ending in ``.html``/``.htm``, an existing one without
    ``force``, and (even with ``force``) one that is one of the inputs.
    """
    out_path, sweeps = Path(out_path), list(sweeps)
    inputs = [Path(results_path), corners_path(results_path), *map(Path, sweeps)]
    inputs += [Path(montecarlo_path)] if montecarlo_path else []
    inputs += [Path(baseline), corners_path(baseline)] if baseline is not None else []
    if any(out_path.resolve() == p.resolve() for p in inputs):
        raise ReportError(
            _OUT_PATH, f" {out_path} is one of the report's inputs; expected a new file such as report.html"
        )
    if out_path.suffix.lower() not in (".html", ".htm"):
        raise ReportError(
            "expected ",
            _OUT_PATH,
            f" to name an HTML file (…/report.html or .htm), found "
            f"{str(out_path)!r}: the report is HTML, and an image or CSV is never overwritten by one",
        )
    refuse_existing([out_path], force)
    html = build_report(results_path, montecarlo_path, dataset, sweeps, baseline)
    with atomic_path(out_path, force) as temporary:
        temporary.write_text(html, encoding="utf-8")
    return out_path
