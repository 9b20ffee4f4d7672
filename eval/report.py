"""The HTML error report: one self-contained file that opens offline.

Figures are inline SVG (matplotlib), thumbnails base64 PNG, tables plain
HTML; a Content-Security-Policy forbids every external request, and the only
script sorts the summary table. Every string taken from data goes through
Jinja2's autoescaping, and matplotlib draws it literally (its ``$`` escaped,
so a name like ``$x^$`` is text, never mathtext).

Every input is checked before anything is drawn: a missing column, a cell
that is not what its column holds, a NaN or infinite value (read by
:mod:`checkerpose.eval.results`), a Monte Carlo or dataset file of the wrong
shape (the manifest is read by :mod:`checkerpose.eval.manifest`) raise a
:class:`ReportError` (a ValueError) naming the file, the line (or key) and what was expected and found. Reading
the inputs loads no detector, estimator or renderer, and OpenCV only to draw
a thumbnail. Dense figures stay small:
point sets above :data:`RASTER_ABOVE` are rasterised inside the SVG and the
bias arrows are a seeded random subset of at most :data:`MAX_ARROWS` per
detector (said in the caption), so the file's size does not grow with the
number of corners. Thumbnails are read only from inside the dataset folder.
"""

from __future__ import annotations

import base64
import json
import warnings
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from jinja2 import Environment, PackageLoader, select_autoescape

from checkerpose.eval.figures import RASTER_ABOVE, svg_context
from checkerpose.eval.figures import dense as _dense
from checkerpose.eval.figures import inline as _inline
from checkerpose.eval.figures import literal as _literal
from checkerpose.eval.figures import log_scale as _log_scale
from checkerpose.eval.figures import new_figure as _new_figure
from checkerpose.eval.figures import svg as _svg
from checkerpose.eval.manifest import MANIFEST_FILE, Manifest, ManifestError, read_manifest
from checkerpose.eval.report_files import ReportError
from checkerpose.eval.report_files import grey8 as _grey8
from checkerpose.eval.report_files import inside as _inside
from checkerpose.eval.report_files import read_json_file as _read_json
from checkerpose.eval.report_files import read_table as _read_table
from checkerpose.eval.report_files import truth_corners as _truth_corners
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
WORST = 4
#: Bias arrows drawn per detector at most; more corners are subsampled (the table still uses all).
MAX_ARROWS = 2000
#: Seed of that subsample (numpy's default_rng): the same corners are drawn every time.
SUBSAMPLE_SEED = 0
MONTECARLO_SCHEMA = "checkerpose.montecarlo/1"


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
    scenario = document.get("scenario", {})
    if not isinstance(scenario, dict):
        raise ReportError(f"{path}: key 'scenario': expected an object, found {scenario!r}")
    _json_number(scenario.get("sigma_px"), f"{path}: scenario.sigma_px")
    _json_number(document.get("trials"), f"{path}: trials", integer=True)
    _json_number(document.get("seed"), f"{path}: seed", integer=True)
    if not isinstance(document.get("versions", {}), dict):
        raise ReportError(f"{path}: key 'versions': expected an object, found {document['versions']!r}")
    return document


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


def _summary(rows: list[dict]) -> tuple[list[str], list[dict]]:
    """The summary table: one row per detector × estimator × subset (:func:`~checkerpose.eval.results.summarise`);
    ``worse`` marks an efficiency above 2 (twice the bound)."""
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
    ]
    table = [
        {
            "cells": [
                s.detector,
                s.estimator,
                s.subset,
                s.n,
                f"{s.failure_rate:.1%}",
                _fmt(s.mean_rot_err_deg),
                _fmt(s.median_rot_err_deg),
                _fmt(s.p95_rot_err_deg),
                _fmt(s.mean_trans_err_mm, 3),
                _fmt(s.median_trans_err_mm, 3),
                _fmt(s.p95_trans_err_mm, 3),
                _fmt(s.mean_crlb_rot_deg),
                _fmt(s.efficiency, 2),
            ],
            "worse": s.efficiency is not None and s.efficiency > 2.0,
        }
        for s in summarise(rows)
    ]
    return header, table


def _distributions(rows: list[dict]) -> str:
    estimated = [r for r in rows if r["estimator"]]
    detectors = sorted({r["detector"] for r in estimated})
    estimators = sorted({r["estimator"] for r in estimated})
    subsets = SUBSETS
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
                boxes = ax.boxplot(
                    [values[(detector, subset, e)] for e in labels],
                    orientation="horizontal",
                    tick_labels=[_literal(e) for e in labels],
                    showfliers=True,
                    flierprops={"markersize": 2},
                )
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
    chosen = [
        r
        for r in rows
        if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"] and r["rot_err_deg"] is not None
    ]
    figure = _new_figure(figsize=(16, 3.6))
    axes = figure.subplots(1, 4)
    for ax, column, label in zip(
        axes[:3], ("corner_sigma_px", "tilt_deg", "distance_mm"), ("corner noise σ (px)", "tilt (deg)", "distance (mm)")
    ):
        for detector in sorted({r["detector"] for r in chosen}):
            points = sorted(
                (r[column], r["rot_err_deg"], r["crlb_rot_deg"])
                for r in chosen
                if r["detector"] == detector and r[column] is not None and r["crlb_rot_deg"]
            )
            if not points:
                continue
            x, err, crlb = np.array(points).T
            line = ax.plot(x, crlb, "-", linewidth=1, label=_literal(f"{detector} CRLB"))[0]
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
        _log_scale(ax, "y")
        ax.set_ylabel("δθ (deg)")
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
        ax.quiver(
            u[shown],
            v[shown],
            du[shown] * BIAS_SCALE,
            dv[shown] * BIAS_SCALE,
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.003,
            rasterized=_dense(len(shown)),
        )
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_aspect("equal")
        drawn = "" if len(shown) == len(u) else f"; {len(shown)} of {len(u)} corners drawn"
        ax.set_title(_literal(f"{detector} (×{BIAS_SCALE}{drawn})"), fontsize=9)
        table.append(
            {
                "detector": detector,
                "n": len(u),
                "drawn": len(shown),
                "du": f"{np.mean(du):+.4f}",
                "dv": f"{np.mean(dv):+.4f}",
                "rms": f"{np.sqrt(np.mean(du**2 + dv**2)):.4f}",
            }
        )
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
        table.append(
            {
                "detector": detector,
                "estimator": estimator,
                "subset": subset,
                "n": len(group),
                "flips": flips,
                "rate": f"{flips / len(group):.1%}",
            }
        )
    return table


def _thumbnails(
    rows: list[dict], corners: dict[str, np.ndarray] | None, dataset: Path | None
) -> tuple[list[dict], list[str], str]:
    """Thumbnails of the worst items, a note for each worst item left out (why), and a hint when none can be."""
    if dataset is None:
        return [], [], "No dataset folder was given: thumbnails of the worst items need the generated folder."
    scored = [
        r
        for r in rows
        if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"] and r["rot_err_deg"] is not None
    ]
    worst = sorted(scored, key=lambda r: -r["rot_err_deg"])[:WORST]
    if not worst:
        return [], [], "No successful perspective estimates with ground truth to show."
    import cv2  # only for thumbnails: reading results needs no OpenCV

    from checkerpose.eval.items import read_image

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
            cv2.circle(canvas, (round(x * 4), round(y * 4)), 12, (0, 200, 0), 1, cv2.LINE_AA, shift=2)
        if corners is not None:
            mine = (corners["item"] == row["item"]) & (corners["detector"] == row["detector"])
            detected = zip(corners["u_true"][mine] + corners["du"][mine], corners["v_true"][mine] + corners["dv"][mine])
            for x, y in detected:
                cv2.circle(canvas, (round(x * 4), round(y * 4)), 6, (0, 0, 230), -1, cv2.LINE_AA, shift=2)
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
        thumbs.append(
            {
                "item": row["item"],
                "png": base64.b64encode(png.tobytes()).decode("ascii"),
                "caption": f"{row['item']} — {row['detector']}: δθ {row['rot_err_deg']:.4f}°",
            }
        )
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
    return {"header": header, "rows": rows, "caption": caption}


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


def build_report(
    results_path: Path | str,
    montecarlo_path: Path | str | None = None,
    dataset: Path | str | None = None,
    sweeps: Iterable[Path | str] = (),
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
    thumbnails, thumbnails_notes, thumbnails_hint = _thumbnails(rows, corners, dataset)  # the last input read
    _warn(([corners_note] if corners_note else []) + [f"thumbnail of {note}" for note in thumbnails_notes])
    with svg_context():
        figures = {"distributions": _distributions(rows), "conditions": _conditions(rows), "bias": ""}
        sweep_sections = _sweeps(sweeps)
        bias: list[dict] = []
        if corners is not None:
            figures["bias"], bias = _bias(corners, width, height)
    summary_header, summary = _summary(rows)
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
        sweeps=sweep_sections,
        provenance=made_with,
        config=json.dumps(manifest.config, indent=2) if manifest is not None else "",
    )


def write_report(
    results_path, out_path, montecarlo_path=None, dataset=None, force: bool = False, sweeps: Iterable = ()
) -> Path:
    """Build the report and write it atomically to ``out_path``.

    Refused before any work: an ``out_path`` not ending in ``.html``/``.htm``, an existing one without
    ``force``, and (even with ``force``) one that is one of the inputs.
    """
    out_path = Path(out_path)
    inputs = [Path(results_path), corners_path(results_path), *map(Path, sweeps)]
    inputs += [Path(montecarlo_path)] if montecarlo_path else []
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
    html = build_report(results_path, montecarlo_path, dataset, sweeps)
    with atomic_path(out_path, force) as temporary:
        temporary.write_text(html, encoding="utf-8")
    return out_path
