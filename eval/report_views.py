"""The report's views of outlier injection, partial views and symmetric boards.

Three parts of :mod:`checkerpose.eval.report`, each present only where the results hold its columns
(:data:`checkerpose.eval.results.RESULT_COLUMNS`; an older results file without them gives none of them):

* **the inlier view** (:func:`inlier_groups`, :func:`inlier_figure`), where any row has ``n_outliers`` (a run
  with outlier injection): per detector × estimator × subset the rows, the failure rate, the mean inlier
  precision and recall, the counts behind them (true inliers kept of all true inliers, outliers rejected of
  all outliers, summed over the rows that report inliers), the mean δθ and its efficiency against the CRLB.
  Robustness is decided per estimator across the run (:func:`robust_estimators`): one that reported kept
  points (``n_inliers``) on any row, or, with no scored row to tell from, one of :data:`ROBUST_ESTIMATORS`
  by name; the others use every point. :func:`short_of_perfect` names the robust groups that failed a row or
  fall below :data:`RECALL_LIMIT` or :data:`PRECISION_LIMIT` (the verdict's finding);
* **the visibility view** (:func:`visibility_bins`, :func:`visibility_figure`), where any row has
  ``fraction_visible`` below 1 (the truth: part of the board out of the frame or occluded) or, without
  truth, subset ``visible``: per detector × estimator, the detections binned by the fraction of the board's
  corners in view (:data:`VISIBILITY_EDGES`; a whole board is a bin of its own) — where there is no truth
  (a photograph), by the fraction the detector found, a detection that found none left unbinned — each
  bin's detections, failures, the share of the corners in view the detector found, mean δθ and efficiency;
* **symmetric boards** (:func:`symmetric_sentence`): the rows scored up to the board's symmetry, counted in
  one sentence.

The counts of a row are derived from its columns: of its ``n_points``, ``n_outliers`` were moved, so
``n_points − n_outliers`` are true inliers, of which ``inlier_recall ×`` that many were kept; of the
``n_inliers`` kept, the rest are outliers kept. A row whose columns do not agree (a recall that is not a ratio
of its counts, more outliers kept than moved) is a :class:`~checkerpose.eval.report_files.ReportError`
naming the row. This module reads no file and imports no stage.
"""

from __future__ import annotations

import itertools
import math
import re
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from checkerpose.eval.figures import PALETTE
from checkerpose.eval.figures import literal as _literal
from checkerpose.eval.figures import log_scale as _log_scale
from checkerpose.eval.figures import new_figure as _new_figure
from checkerpose.eval.figures import svg as _svg
from checkerpose.eval.report_files import ReportError
from checkerpose.eval.results import summarise_group
from checkerpose.subsets import SUBSETS

__all__ = [
    "FOUND",
    "IN_VIEW",
    "MAX_DRAWN",
    "PRECISION_LIMIT",
    "RECALL_LIMIT",
    "ROBUST_ESTIMATORS",
    "VISIBILITY_EDGES",
    "InlierGroup",
    "Visibility",
    "VisibilityBin",
    "fraction_text",
    "has_inlier_view",
    "has_visibility_view",
    "inlier_counts",
    "inlier_figure",
    "inlier_groups",
    "robust_estimators",
    "short_of_perfect",
    "shortfall",
    "symmetric_sentence",
    "visibility_bins",
    "visibility_figure",
    "worst_of",
]

#: A robust estimator keeping fewer than this fraction of the true inliers (summed over its rows) is abnormal.
RECALL_LIMIT = 0.999
#: A robust estimator whose kept points are less than this fraction true inliers is abnormal (any outlier kept).
PRECISION_LIMIT = 1.0
#: Estimators robust by name (:mod:`checkerpose.estimate` and the peers): they report the points they kept on
#: every pose they return. Consulted only for an estimator none of whose rows was scored (every one failed).
ROBUST_ESTIMATORS = frozenset({"ransac", "cv_ransac", "poselib_ransac", "pycolmap"})
#: The inner edges of the visibility bins (fractions of the board's corners in view, or found): [0, 0.25), [0.25, 0.5),
#: [0.5, 0.75), [0.75, 1) and the whole board (1) as a bin of its own.
VISIBILITY_EDGES = (0.25, 0.5, 0.75)
#: Groups (inlier view) or detector × estimator lines (visibility view) drawn in a figure at most; every one
#: stays in the tables.
MAX_DRAWN = 7
#: Line colours: Okabe–Ito without its light yellow.
_LINES = tuple(colour for k, colour in enumerate(PALETTE) if k != 3)
#: Counts derived from a fraction agree with it to this (absolute, in points).
_COUNT_TOLERANCE = 1e-6


def worst_of(group: list[dict]) -> str:
    """The worst item of ``group`` (result rows, any subsets): a failed one first, else the largest δθ
    relative to its bound (δθ itself where a row has no bound)."""

    def badness(row: dict) -> tuple:
        if not row["ok"] or row.get("rot_err_deg") is None:
            return (1, 0.0, row["item"])
        bound = row.get("crlb_rot_deg")
        return (0, row["rot_err_deg"] / bound if bound else row["rot_err_deg"], row["item"])

    return max(group, key=badness)["item"]


def fraction_text(value: float, limit: float) -> str:
    """``value`` (a recall or precision) to 4 significant digits, or as many more as it takes to read below
    a ``limit`` it is below (0.99895 against 0.999 → "0.99895", never "0.999"; 0.99999 against 1 never "1")."""
    for digits in range(4, 13):
        text = f"{value:.{digits}g}"
        if not value < limit or float(text) < limit:
            return text
    return repr(value)


def _where(row: dict) -> str:
    return (
        f"result row of item {row.get('item')!r}, detector {row.get('detector')!r}, estimator "
        f"{row.get('estimator')!r}, subset {row.get('subset')!r}"
    )


# ----------------------------------------------------------------------------------------------- inliers


def has_inlier_view(rows: Iterable[dict]) -> bool:
    """Whether any row has ``n_outliers`` (a run with outlier injection)."""
    return any(row.get("n_outliers") is not None for row in rows)


def _is_robust(row: dict) -> bool:
    return row.get("inlier_precision") is not None or row.get("inlier_recall") is not None


def robust_estimators(rows: Iterable[dict]) -> set[str]:
    """The robust estimators of a run: those that reported the points they kept (``n_inliers``) on any row;
    and, of those none of whose rows was scored ok (nothing in the data to tell from), the ones named in
    :data:`ROBUST_ESTIMATORS`. An estimator scored ok without ever reporting kept points uses every point."""
    reported, scored, named = set(), set(), set()
    for row in rows:
        estimator = row.get("estimator")
        if not estimator:
            continue
        named.add(estimator)
        if row.get("n_inliers") is not None:
            reported.add(estimator)
        elif row.get("ok"):
            scored.add(estimator)
    return reported | {e for e in named - reported - scored if e in ROBUST_ESTIMATORS}


def inlier_counts(row: dict) -> tuple[int, int, int, int] | None:
    """A result row's inlier counts: (true inliers, true inliers kept, outliers, outliers rejected); None for
    a row without outlier injection (no ``n_outliers``) or of a method using every point (no precision and
    no recall).

    Raises
    ------
    ReportError
        Naming the row: more outliers than points, a robust row without ``n_inliers``, a precision or recall
        that is not the ratio of its counts, more points kept than given or outliers kept than moved.
    """
    if row.get("n_outliers") is None or not _is_robust(row):
        return None
    n_points, outliers, kept = row.get("n_points"), row["n_outliers"], row.get("n_inliers")
    precision, recall = row.get("inlier_precision"), row.get("inlier_recall")
    if n_points is None or outliers > n_points:
        raise ReportError(
            f"{_where(row)}: expected n_outliers ≤ n_points, found n_outliers {outliers} of n_points {n_points}"
        )
    if kept is None or kept > n_points:
        raise ReportError(
            f"{_where(row)}: expected n_inliers (0 to n_points {n_points}) beside inlier_precision/recall, "
            f"found {kept!r}"
        )
    true = n_points - outliers
    if recall is not None:
        kept_true = round(recall * true)
        exact = recall * true
    elif precision is not None:
        kept_true = round(precision * kept)
        exact = precision * kept
    else:  # pragma: no cover - _is_robust
        raise AssertionError
    problems = []
    if abs(exact - kept_true) > _COUNT_TOLERANCE * max(1, n_points):
        problems.append("a fraction that is not a whole number of points")
    if precision is not None and abs(precision * kept - kept_true) > _COUNT_TOLERANCE * max(1, n_points):
        problems.append(f"precision × n_inliers = {precision * kept:g} true inliers kept, recall says {kept_true}")
    if not (0 <= kept - kept_true <= outliers) or kept_true > true:
        problems.append(f"{kept} kept of which {kept_true} true inliers, with {outliers} outliers and {true} inliers")
    if problems:
        raise ReportError(
            f"{_where(row)}: expected inlier_precision = kept true inliers / n_inliers and inlier_recall = kept "
            f"true inliers / (n_points − n_outliers), found n_points {n_points}, n_outliers {outliers}, "
            f"n_inliers {kept}, precision {precision!r}, recall {recall!r} ({'; '.join(problems)})"
        )
    return true, kept_true, outliers, outliers - (kept - kept_true)


class _Failing:
    """A group of ``n`` rows of which ``failures`` failed."""

    n: int
    failures: int

    @property
    def failure_rate(self) -> float:
        """``failures / n`` (1.0 for an empty group)."""
        return self.failures / self.n if self.n else 1.0


@dataclass(frozen=True)
class InlierGroup(_Failing):
    """One detector × estimator × subset of a run with outlier injection.

    Attributes
    ----------
    detector, estimator, subset : str
    n : int
        Rows of the group (with ``n_outliers``).
    failures : int
        Of these, the rows not scored ok (for a robust estimator, a failure on the injected outliers).
    robust : bool
        The estimator is robust (:func:`robust_estimators`); else it uses every point and the inlier figures
        are None.
    rated : int
        Rows that report inliers (a robust estimator's rows scored ok).
    mean_precision, mean_recall : float or None
        Means over the rows that have them.
    true_inliers, true_inliers_kept, outliers, outliers_rejected : int
        Summed over the rated rows (:func:`inlier_counts`).
    mean_rot_err_deg, mean_crlb_rot_deg, efficiency : float or None
        Over the rows scored ok with an error against the truth (:func:`~checkerpose.eval.results.summarise_group`),
        degrees; efficiency = mean δθ / mean CRLB.
    worst : str
        Its worst item: a failed one, else the most points misclassified, else the largest δθ / CRLB.
    """

    detector: str
    estimator: str
    subset: str
    n: int
    failures: int
    robust: bool
    rated: int
    mean_precision: float | None
    mean_recall: float | None
    true_inliers: int
    true_inliers_kept: int
    outliers: int
    outliers_rejected: int
    mean_rot_err_deg: float | None
    mean_crlb_rot_deg: float | None
    efficiency: float | None
    worst: str

    @property
    def recall(self) -> float | None:
        """True inliers kept over all true inliers (summed over the rated rows); None without any."""
        return self.true_inliers_kept / self.true_inliers if self.true_inliers else None

    @property
    def precision(self) -> float | None:
        """True inliers kept over all points kept (summed); None where nothing was kept."""
        kept = self.true_inliers_kept + self.outliers - self.outliers_rejected
        return self.true_inliers_kept / kept if kept else None

    @property
    def pair(self) -> str:
        return f"{self.estimator} with {self.detector}"

    @property
    def name(self) -> str:
        return f"{self.pair} on {self.subset}"


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _inlier_worst(group: list[dict], counts: dict[int, tuple]) -> str:
    def badness(k: int) -> tuple:
        row = group[k]
        if not row["ok"]:
            return (2, 0.0, row["item"])
        if k in counts:
            true, kept_true, outliers, rejected = counts[k]
            wrong = (true - kept_true) + (outliers - rejected)
            if wrong:
                return (1, float(wrong), row["item"])
        error, bound = row.get("rot_err_deg"), row.get("crlb_rot_deg")
        return (0, 0.0 if error is None else error / bound if bound else error, row["item"])

    return group[max(range(len(group)), key=badness)]["item"]


def inlier_groups(rows: Iterable[dict]) -> list[InlierGroup]:
    """The inlier view: one :class:`InlierGroup` per detector × estimator × subset of the rows with
    ``n_outliers``, sorted by (detector, estimator, subset); [] without outlier injection. Whether an
    estimator is robust is decided from every row of the run (:func:`robust_estimators`), so a robust one
    that failed every row of a group is still robust there, with no inlier figures.

    Raises
    ------
    ReportError
        A row whose inlier columns disagree (:func:`inlier_counts`).
    """
    rows = list(rows)
    robust = robust_estimators(rows)
    grouped: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    for row in rows:
        if row.get("estimator") and row.get("n_outliers") is not None:
            grouped[(row["detector"], row["estimator"], row["subset"])].append(row)
    result = []
    for (detector, estimator, subset), group in sorted(grouped.items()):
        counts = {k: c for k, row in enumerate(group) if (c := inlier_counts(row)) is not None}
        summed = np.sum(list(counts.values()), axis=0) if counts else (0, 0, 0, 0)
        summary = summarise_group(detector, estimator, subset, group)
        result.append(
            InlierGroup(
                detector=detector,
                estimator=estimator,
                subset=subset,
                n=summary.n,
                failures=summary.failures,
                robust=estimator in robust,
                rated=len(counts),
                mean_precision=_mean([r["inlier_precision"] for r in group if r.get("inlier_precision") is not None]),
                mean_recall=_mean([r["inlier_recall"] for r in group if r.get("inlier_recall") is not None]),
                true_inliers=int(summed[0]),
                true_inliers_kept=int(summed[1]),
                outliers=int(summed[2]),
                outliers_rejected=int(summed[3]),
                mean_rot_err_deg=summary.mean_rot_err_deg,
                mean_crlb_rot_deg=summary.mean_crlb_rot_deg,
                efficiency=summary.efficiency,
                worst=_inlier_worst(group, counts),
            )
        )
    return result


def short_of_perfect(groups: Iterable[InlierGroup]) -> list[InlierGroup]:
    """The robust groups that failed any row, or whose summed recall is below :data:`RECALL_LIMIT` or summed
    precision below :data:`PRECISION_LIMIT`; the lowest recall first (a group with no row scored lowest of
    all), then the highest failure rate."""
    short = [
        g
        for g in groups
        if g.robust
        and (
            g.failures
            or (g.recall is not None and g.recall < RECALL_LIMIT)
            or (g.precision is not None and g.precision < PRECISION_LIMIT)
        )
    ]
    return sorted(
        short,
        key=lambda g: (
            -1.0 if g.recall is None else g.recall,
            -g.failure_rate,
            1.0 if g.precision is None else g.precision,
            g.name,
        ),
    )


def shortfall(group: InlierGroup, name: str | None = None) -> str:
    """What a robust group did on the injected outliers, in words, after its ``name`` (default
    :attr:`InlierGroup.name`): the rows it failed, then the true inliers it kept and the outliers it rejected
    on the rows it scored, e.g. "ransac with sb on all failed 2 of 4 rows and on the 2 it scored kept 76 of
    76 true inliers (recall 1) and rejected 20 of 20 outliers (precision 1)"."""
    words = [group.name if name is None else name]
    if group.failures:
        words.append(f"failed {group.failures:,} of {group.n:,} rows")
        if group.rated:
            words.append(f"and on the {group.rated:,} it scored")
    if group.rated or not group.failures:
        precision = "none kept" if group.precision is None else f"precision {_precision(group)}"
        recall = "no true inlier" if group.recall is None else f"recall {fraction_text(group.recall, RECALL_LIMIT)}"
        words.append(
            f"kept {group.true_inliers_kept:,} of {group.true_inliers:,} true inliers ({recall}) and rejected "
            f"{group.outliers_rejected:,} of {group.outliers:,} outliers ({precision})"
        )
    return " ".join(words)


def _precision(group: InlierGroup) -> str:
    return fraction_text(group.precision, PRECISION_LIMIT)


def _drawn_subset(groups: list[InlierGroup]) -> str:
    """The subset the inlier figure draws: the one with the most rows (ties in :data:`SUBSETS` order)."""
    rows: dict[str, int] = defaultdict(int)
    for g in groups:
        rows[g.subset] += g.n
    order = {s: k for k, s in enumerate(SUBSETS)}
    return min(rows, key=lambda s: (-rows[s], order.get(s, len(order)), s))


def _efficiency_text(value: float | None) -> str:
    return "no bound" if value is None else f"{value:.3g}×"


def inlier_finding(groups: list[InlierGroup]) -> str:
    """One sentence: how the robust estimators classified the injected outliers, and the best efficiency of a
    robust and of a non-robust one."""
    robust = [g for g in groups if g.robust]
    parts = []
    if robust:
        short = short_of_perfect(robust)
        if short:
            verb = ("group" if len(robust) == 1 else "groups") + (" falls" if len(short) == 1 else " fall")
            parts.append(
                f"{len(short)} of {len(robust)} robust {verb} short (a failed row, recall below {RECALL_LIMIT:g} "
                f"or precision below {PRECISION_LIMIT:g}), the lowest {shortfall(short[0])}"
            )
        else:
            parts.append(
                f"every robust group kept at least {100 * RECALL_LIMIT:g} % of the true inliers and no outlier "
                f"({len(robust)} groups)"
            )
    else:
        parts.append("no estimator reports inliers: every method uses every point")
    subset = _drawn_subset(groups)
    for label, robustness in (("robust", True), ("non-robust", False)):
        chosen = [g for g in groups if g.robust == robustness and g.subset == subset]
        rated = [g for g in chosen if g.efficiency is not None]
        if rated:
            best = min(rated, key=lambda g: (g.efficiency, g.name))
            parts.append(f"the best {label} on {subset} is {best.pair} at {best.efficiency:.3g}× the CRLB")
        elif chosen and all(g.failures == g.n for g in chosen):
            parts.append(f"every {label} estimate on {subset} failed ({', '.join(g.pair for g in chosen[:3])})")
    text = "; ".join(parts)
    return text[0].upper() + text[1:] + "."


def inlier_figure(groups: list[InlierGroup]) -> tuple[str, str]:
    """The inlier figure (inline SVG) and its caption's sentence: on one subset (:func:`_drawn_subset`), the
    robust groups' summed recall against precision, and every group's δθ / CRLB (log axis), robust ones in
    blue, those using every point in vermillion; at most :data:`MAX_DRAWN` groups per panel (the worst by
    efficiency); ("", "") without groups."""
    if not groups:
        return "", ""
    from matplotlib.ticker import MaxNLocator

    subset = _drawn_subset(groups)
    chosen = [g for g in groups if g.subset == subset]
    short = short_of_perfect(chosen)
    robust = sorted((g for g in chosen if g.robust and g.recall is not None), key=lambda g: (g.recall, g.name))
    rated = sorted((g for g in chosen if g.efficiency is not None), key=lambda g: (-g.efficiency, g.name))
    left_out = max(0, len(robust) - MAX_DRAWN) + max(0, len(rated) - MAX_DRAWN)
    robust, rated = robust[:MAX_DRAWN], rated[:MAX_DRAWN]
    figure = _new_figure(figsize=(11, 3.2 + 0.25 * max(len(rated), 1)))
    left, right = figure.subplots(1, 2)
    if robust:
        lowest = 1.0
        for colour, g, marker in zip(itertools.cycle(_LINES), robust, itertools.cycle("os^Dv<>")):
            precision = 1.0 if g.precision is None else g.precision
            left.plot([g.recall], [precision], marker, color=colour, label=_literal(f"{g.estimator} ({g.detector})"))
            lowest = min(lowest, g.recall, precision)
        margin = max(1e-3, (1.0 - lowest) * 0.25)
        left.ticklabel_format(useOffset=False)  # 0.999 … 1.001, never "+1" and offsets
        left.xaxis.set_major_locator(MaxNLocator(4))
        left.yaxis.set_major_locator(MaxNLocator(5))
        left.set_xlim(lowest - margin, 1.0 + margin)
        left.set_ylim(lowest - margin, 1.0 + margin)
        left.axvline(RECALL_LIMIT, color="#888", linestyle=":", linewidth=1)
        left.legend(fontsize=7, loc="best")
    if short:
        title = "lowest: " + shortfall(short[0]).replace(" and on ", "\nand on ").replace(
            " and rejected ", "\nand rejected "
        )
    elif robust:
        title = f"every robust estimator kept ≥ {100 * RECALL_LIMIT:g} % of inliers and no outlier"
    else:
        title = "no robust estimator"
    if not robust:
        scored = "no robust estimator scored a row" if short else "no estimator reports inliers"
        left.text(0.5, 0.5, scored, ha="center", va="center", transform=left.transAxes)
    left.set_xlabel("recall: true inliers kept / true inliers")
    left.set_ylabel("precision: true inliers / kept")
    left.set_title(_literal(title), fontsize=9)
    if rated:
        names = [_literal(f"{g.estimator} ({g.detector})") for g in rated]
        colours = [PALETTE[4] if g.robust else PALETTE[5] for g in rated]
        bars = right.barh(range(len(rated)), [g.efficiency for g in rated], color=colours)
        right.bar_label(bars, labels=[f"{g.efficiency:.3g}×" for g in rated], fontsize=7, padding=2)
        right.set_yticks(range(len(rated)), names, fontsize=7)
        right.invert_yaxis()
        right.axvline(1.0, color="k", linestyle="--", linewidth=1)
        _log_scale(right, "x")
        right.set_xlim(left=min(min(g.efficiency for g in rated), 1.0) / 2)  # bars long enough to compare
        best = min(rated, key=lambda g: g.efficiency)
        worst = max(rated, key=lambda g: g.efficiency)
        title = f"closest to the bound: {best.pair} {best.efficiency:.3g}×"
        if worst is not best:
            title += f"; furthest: {worst.pair} {worst.efficiency:.3g}×"
        right.set_title(_literal(title), fontsize=9)
    else:
        right.set_title("no δθ with a bound", fontsize=9)
    right.set_xlabel("mean δθ / mean CRLB (blue: robust, vermillion: uses every point)")
    figure.suptitle(_literal(f"outlier injection, subset {subset}"), fontsize=10)
    figure.tight_layout()
    others = sorted({g.subset for g in groups} - {subset})
    caption = f"The figure draws subset {subset}" + (f" (the table also {', '.join(others)})" if others else "")
    caption += f"; each panel draws at most {MAX_DRAWN} groups, the rest are in the table." if left_out else "."
    return _svg(figure), caption


# ----------------------------------------------------------------------------------------------- visibility

#: What a detection is binned by: the share of the board's corners in view (the truth), or, without truth,
#: the share the detector found.
IN_VIEW, FOUND = "in view", "found"


def has_visibility_view(rows: Iterable[dict]) -> bool:
    """Whether any row has ``fraction_visible`` below 1 (the truth: part of the board out of the frame or
    occluded) or, where there is no truth (``fraction_visible`` empty), subset ``visible`` (the detector found
    only some corners). A detector that missed a board wholly in view, or found no board on a photograph, is
    no partial view."""
    for row in rows:
        visible = row.get("fraction_visible")
        if (visible is not None and visible < 1.0) or (visible is None and row.get("subset") == "visible"):
            return True
    return False


def _bin_of(fraction: float) -> int:
    """The bin of a fraction of corners: 0 … len(VISIBILITY_EDGES) by the edges, the whole board the last."""
    if fraction >= 1.0:
        return len(VISIBILITY_EDGES) + 1  # the whole board: a bin of its own
    return int(np.searchsorted(VISIBILITY_EDGES, fraction, side="right"))


def _bin_labels() -> list[str]:
    edges = (0.0, *VISIBILITY_EDGES, 1.0)
    labels = [f"{100 * a:g}–{100 * b:g} %" for a, b in itertools.pairwise(edges)]
    return [*labels[:-1], labels[-1].replace("–", "–<"), "100 %"]  # "75–<100 %": not the whole board


@dataclass(frozen=True)
class VisibilityBin(_Failing):
    """The detections of one detector × estimator in one bin of the fraction of the board's corners in view
    (or, without truth, found).

    Attributes
    ----------
    detector, estimator : str
    basis : str
        What the detections are binned by: :data:`IN_VIEW` (the truth's ``fraction_visible``) or
        :data:`FOUND` (``fraction_seen``, for detections without truth).
    label : str
        The bin ("0–25 %" for [0, 0.25), … "75–<100 %" for [0.75, 1), "100 %" for the whole board).
    index : int
        Its position (0 the fewest corners).
    n : int
        Detections in the bin (each counted once for this estimator).
    failures : int
        Of these, those without a successful estimate: the estimate failed, or the detection gave nothing to
        estimate from (the board not found, or too few corners).
    mean_fraction_visible : float or None
        Mean share of the board's corners in view (None for basis :data:`FOUND`).
    mean_fraction_seen : float or None
        Mean share of the board's corners the detector found (0 for a board not found), over the detections
        that report one.
    mean_found_of_visible : float or None
        Mean share of the corners in view that the detector found (``fraction_seen / fraction_visible``, at
        most 1), over the detections with both; None for basis :data:`FOUND`.
    mean_rot_err_deg, mean_crlb_rot_deg, efficiency : float or None
        Over the successful estimates with an error against the truth; degrees.
    worst : str
        The bin's worst item (:func:`worst_of`).
    """

    detector: str
    estimator: str
    basis: str
    label: str
    index: int
    n: int
    failures: int
    mean_fraction_visible: float | None
    mean_fraction_seen: float | None
    mean_found_of_visible: float | None
    mean_rot_err_deg: float | None
    mean_crlb_rot_deg: float | None
    efficiency: float | None
    worst: str

    @property
    def mean_fraction(self) -> float:
        """The bin's mean of what it is binned by (:attr:`basis`)."""
        value = self.mean_fraction_visible if self.basis == IN_VIEW else self.mean_fraction_seen
        return float("nan") if value is None else value


@dataclass(frozen=True)
class Visibility:
    """The visibility view: its bins, and what it could not bin.

    Attributes
    ----------
    bins : list of VisibilityBin
        Sorted by detector, estimator, basis (:data:`IN_VIEW` first), bin.
    unbinned : int
        Detections without truth that found no corner (the board not found, or no detection at all): nothing
        says how much of the board was in view, so they are left out rather than binned as 0 % seen.
    not_run : int
        Detection × estimator pairs where other estimators scored the detection but this one gave no row (it
        does not take that many points), left out.
    """

    bins: list[VisibilityBin]
    unbinned: int
    not_run: int


@dataclass
class _Detection:
    """One item × detector, gathered from its rows."""

    rows: list[dict]
    visible: float | None = None
    seen: float | None = None
    not_found: bool = False

    def binned_by(self) -> tuple[str, float] | None:
        """(basis, fraction) of the bin it goes in; None when it cannot be binned (no truth, nothing found)."""
        if self.visible is not None:
            return IN_VIEW, self.visible
        if self.seen and not self.not_found:
            return FOUND, self.seen
        return None

    def found_of_visible(self) -> float | None:
        if self.visible is None or self.seen is None or self.visible <= 0.0:
            return None
        return min(1.0, self.seen / self.visible)


def _detections(rows: list[dict]) -> dict[tuple[str, str], _Detection]:
    detections: dict[tuple[str, str], _Detection] = {}
    for row in rows:
        detection = detections.setdefault((row["item"], row["detector"]), _Detection([]))
        detection.rows.append(row)
        if detection.visible is None:
            detection.visible = row.get("fraction_visible")
        if detection.seen is None:
            detection.seen = row.get("fraction_seen")
        detection.not_found |= row.get("detect_status") == "not_found"
    return detections


def _mean_of(values: Iterable[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.mean(present)) if present else None


def visibility_bins(rows: Iterable[dict]) -> Visibility:
    """The visibility view of ``rows``.

    Each detection (item × detector) counts once per estimator of its detector that was scored on ``all`` or
    ``visible`` (every such estimator of the run, for a detector that never gave one anything): with the
    estimator's row on ``all`` when it found every corner, else on ``visible``; a detection with no estimate
    on that subset (the board not found, too few corners, or a failed detection) counts as a failure of every
    estimator. Binned (:data:`VISIBILITY_EDGES`, the whole board a bin of its own) by the truth's fraction of
    the board's corners in view (``fraction_visible``) — so a board in view that the detector missed is a
    failure in the bin of what the image shows; without truth, by the fraction the detector found, and a
    detection that found nothing is unbinned (:attr:`Visibility.unbinned`).
    """
    rows = list(rows)
    scored: dict[tuple[str, str, str, str], dict] = {}
    estimators: dict[str, set[str]] = defaultdict(set)
    for row in rows:
        if row["estimator"] and row["subset"] in ("all", "visible"):
            scored[(row["item"], row["detector"], row["estimator"], row["subset"])] = row
            estimators[row["detector"]].add(row["estimator"])
    everyone = set().union(*estimators.values())
    members: dict[tuple[str, str, int, int], list[tuple[dict, _Detection]]] = defaultdict(list)
    unbinned = not_run = 0
    for (item, detector), detection in sorted(_detections(rows).items()):
        binned = detection.binned_by()
        if binned is None:
            unbinned += 1
            continue
        basis, fraction = binned
        subset = "all" if detection.seen is not None and detection.seen >= 1.0 else "visible"
        mine = estimators[detector] or everyone  # a detector that never gave corners fails for every estimator
        estimated = any((item, detector, e, subset) in scored for e in mine)
        for estimator in sorted(mine):
            row = scored.get((item, detector, estimator, subset))
            if row is None and estimated:
                not_run += 1
                continue
            if row is None:  # nothing to estimate from: the detection's own failed row
                failed = next((r for r in detection.rows if not r["ok"]), None)
                row = {"item": item, "ok": False, "reason": failed["reason"] if failed else ""}
            members[(detector, estimator, (IN_VIEW, FOUND).index(basis), _bin_of(fraction))].append((row, detection))
    labels = _bin_labels()
    bins = []
    for (detector, estimator, basis, b), group in sorted(members.items()):
        summary = summarise_group(detector, estimator, "", [row for row, _ in group])
        bins.append(
            VisibilityBin(
                detector=detector,
                estimator=estimator,
                basis=(IN_VIEW, FOUND)[basis],
                label=labels[b],
                index=b,
                n=summary.n,
                failures=summary.failures,
                mean_fraction_visible=_mean_of(d.visible for _, d in group),
                mean_fraction_seen=_mean_of(d.seen for _, d in group),
                mean_found_of_visible=_mean_of(d.found_of_visible() for _, d in group),
                mean_rot_err_deg=summary.mean_rot_err_deg,
                mean_crlb_rot_deg=summary.mean_crlb_rot_deg,
                efficiency=summary.efficiency,
                worst=worst_of([row for row, _ in group]),
            )
        )
    return Visibility(bins, unbinned, not_run)


def _pairs(bins: list[VisibilityBin]) -> dict[tuple[str, str, str], list[VisibilityBin]]:
    """The bins of each detector × estimator × basis, fewest corners first."""
    pairs: dict[tuple[str, str, str], list[VisibilityBin]] = defaultdict(list)
    for b in bins:
        pairs[(b.detector, b.estimator, b.basis)].append(b)
    return dict(sorted(pairs.items(), key=lambda kv: (kv[0][0], kv[0][1], (IN_VIEW, FOUND).index(kv[0][2]))))


def visibility_finding(bins: list[VisibilityBin]) -> str:
    """One sentence: the pair whose efficiency grows most from the most to the fewest corners in view (among
    bins with one), and the highest failure rate of a bin."""
    text = "; ".join(_visibility_parts(bins))
    return text[0].upper() + text[1:] + "."


def _visibility_parts(bins: list[VisibilityBin]) -> list[str]:
    """The parts of :func:`visibility_finding`: the efficiency's drift, then the failures."""
    parts = []
    drifts = []
    for (detector, estimator, basis), mine in _pairs(bins).items():
        rated = [b for b in mine if b.efficiency is not None]
        if len(rated) >= 2:
            most, fewest = rated[-1], rated[0]
            drifts.append((fewest.efficiency / most.efficiency, f"{estimator} with {detector}", basis, most, fewest))
    if drifts:
        _, name, basis, most, fewest = max(drifts, key=lambda d: (d[0], d[1], d[2]))
        parts.append(
            f"from {most.label} to {fewest.label} of the corners {basis}, {name} goes from {most.efficiency:.3g}× "
            f"to {fewest.efficiency:.3g}× the CRLB"
        )
    else:
        rated = [b for b in bins if b.efficiency is not None]
        if rated:
            worst = max(rated, key=lambda b: (b.efficiency, b.detector, b.estimator))
            parts.append(
                f"the largest δθ / CRLB is {worst.efficiency:.3g}× ({worst.estimator} with {worst.detector}, "
                f"{worst.label} {worst.basis})"
            )
        else:
            parts.append("no bin has a δθ with a bound")
    failing = max(bins, key=lambda b: (b.failure_rate, -b.index)) if bins else None
    if failing is not None and failing.failures:
        parts.append(
            f"the most failures: {failing.failures} of {failing.n} at {failing.label} {failing.basis} "
            f"({failing.estimator} with {failing.detector})"
        )
    elif bins:
        parts.append("no estimate failed")
    return parts


def _fraction_axis_label(bins: list[VisibilityBin]) -> str:
    bases = {b.basis for b in bins}
    if bases == {IN_VIEW}:
        return "corners in view (%, the bin's mean)"
    if bases == {FOUND}:
        return "corners found, no truth (%, the bin's mean)"
    return "corners in view, or found where no truth (%, the bin's mean)"


def visibility_figure(bins: list[VisibilityBin]) -> tuple[str, str]:
    """The visibility figure (inline SVG) and its caption's sentence: per detector × estimator (at most
    :data:`MAX_DRAWN`: those with the largest efficiency in any bin), mean δθ (log), δθ / CRLB (log), the
    failure rate and, with truth, the share of the corners in view that the detector found, against each
    bin's mean fraction of corners in view (found, without truth); ("", "") without bins."""
    if not bins:
        return "", ""
    pairs = _pairs(bins)
    mixed = len({b.basis for b in bins}) > 1

    def score(key):
        rated = [b.efficiency for b in pairs[key] if b.efficiency is not None]
        return -(max(rated) if rated else math.inf)

    chosen = sorted(pairs, key=score)[:MAX_DRAWN]
    found_panel = any(b.mean_found_of_visible is not None for b in bins)
    figure = _new_figure(figsize=(19 if found_panel else 15, 3.8))
    axes = figure.subplots(1, 4 if found_panel else 3)
    error_ax, ratio_ax, failure_ax = axes[:3]
    drew_error = drew_ratio = False
    for colour, key in zip(itertools.cycle(_LINES), sorted(chosen)):
        mine = pairs[key]
        label = _literal(f"{key[1]} ({key[0]}{', ' + key[2] if mixed else ''})")
        x = [100 * b.mean_fraction for b in mine]
        errors = [(100 * b.mean_fraction, b.mean_rot_err_deg) for b in mine if b.mean_rot_err_deg]
        ratios = [(100 * b.mean_fraction, b.efficiency) for b in mine if b.efficiency]
        if errors:
            error_ax.plot(*zip(*errors), "o-", color=colour, label=label)
            drew_error = True
        if ratios:
            ratio_ax.plot(*zip(*ratios), "o-", color=colour, label=label)
            drew_ratio = True
        failure_ax.plot(x, [100 * b.failure_rate for b in mine], "o-", color=colour, label=label)
        shares = [
            (100 * b.mean_fraction, 100 * b.mean_found_of_visible) for b in mine if b.mean_found_of_visible is not None
        ]
        if found_panel and shares:
            axes[3].plot(*zip(*shares), "o-", color=colour, label=label)
    for ax, drew in ((error_ax, drew_error), (ratio_ax, drew_ratio)):
        if drew:
            _log_scale(ax, "y")
    ratio_ax.axhline(1.0, color="k", linestyle="--", linewidth=1)
    error_ax.set_ylabel("mean δθ (deg)")
    ratio_ax.set_ylabel("mean δθ / mean CRLB")
    failure_ax.set_ylabel("failed (%)")
    failure_ax.set_ylim(-3, 103)
    if found_panel:
        axes[3].set_ylabel("found of the corners in view (%)")
        axes[3].set_ylim(-3, 103)
        axes[3].set_title("corners the detector found, of those in view", fontsize=9)
    for ax in axes:
        ax.set_xlabel(_fraction_axis_label(bins))
        ax.set_xlim(-3, 103)
    failure_ax.legend(fontsize=7)
    worst = max(bins, key=lambda b: (b.failure_rate, -b.index))
    error_ax.set_title(
        f"δθ against the fraction of corners {'in view' if worst.basis == IN_VIEW else 'found'}", fontsize=9
    )
    ratio_ax.set_title(
        _literal(re.sub(r" (in view|found), ", r" \1,\n", _visibility_parts(bins)[0], count=1)), fontsize=9
    )
    failure_ax.set_title(
        _literal(
            f"most failures: {100 * worst.failure_rate:.0f} % at {worst.label} {worst.basis}\n({worst.estimator}, "
            f"{worst.detector})"
        )
        if worst.failures
        else "no estimate failed",
        fontsize=9,
    )
    figure.tight_layout()
    caption = (
        f"{len(chosen)} of {len(pairs)} detector × estimator pairs drawn (those furthest from the bound); every "
        f"pair is in the table."
        if len(chosen) < len(pairs)
        else ""
    )
    return _svg(figure), caption


# ----------------------------------------------------------------------------------------------- symmetry


def symmetric_sentence(rows: list[dict]) -> str:
    """One sentence counting the rows scored up to the board's symmetry (``symmetric`` true and scored ok:
    a failed row scored nothing, up to symmetry or otherwise), of all rows scored ok; "" for none."""
    scored = [row for row in rows if row.get("ok")]
    marked = [row for row in scored if row.get("symmetric")]
    if not marked:
        return ""
    items = len({row["item"] for row in marked})
    return (
        f"{len(marked):,} of {len(scored):,} scored result rows ({items:,} item{'s' if items != 1 else ''}) are of "
        f"a symmetric board and scored up to the board's symmetry."
    )
