"""The report's verdict: what the results found, in one short paragraph and one figure.

:func:`find_verdict` reads the result rows (as :func:`checkerpose.eval.results.read_results` returns them)
and, optionally, the per-corner residuals (:func:`checkerpose.eval.results.read_corners`), and says

* **the paper's claim on this data**, per detector: on the 4 corners (subset ``outer4``) the projective
  method's mean attitude error δθ against the perspective method's, over the items where both succeeded
  (paired), their ratio with a 95 % paired bootstrap interval (the expanded percentile interval of
  :mod:`checkerpose.eval.bootstrap`, which does not undercover at few items), each beside the Cramér–Rao
  bound (CRLB); below :data:`~checkerpose.eval.bootstrap.FEWEST_ITEMS` (6) paired items no interval and the
  judgement "too few items to tell" (:func:`find_verdict` says why);
* **the best and the worst detector × estimator** (:func:`find_verdict` states the rule), and the best one's
  **pipeline efficiency**: its mean δθ over the mean photometric bound of the same items
  (``photometric_crlb_rot_deg``, :mod:`checkerpose.eval.photometric`: the least any pipeline can reach on the
  raw pixels), beside its corner-based efficiency; where no item has the bound, that it is absent and why (the
  items counted per reason);
* **the failure rate** and the first few failed items with their reasons;
* **anything abnormal**: an estimator above :data:`EFFICIENCY_LIMIT` × the CRLB (the projective methods
  are expected there, and said so), a detector whose mean corner residual is above :data:`BIAS_LIMIT_PX`,
  failed items, scored rows without ground truth or without a CRLB, and — with injected outliers — a robust
  estimator (decided per estimator across the run, :func:`checkerpose.eval.report_views.robust_estimators`)
  that failed a row, kept fewer than :data:`~checkerpose.eval.report_views.RECALL_LIMIT` of the true inliers
  or kept any outlier (:func:`checkerpose.eval.report_views.short_of_perfect`).

The paragraph (:attr:`Verdict.sentences`) is short: one sentence for the claim of every detector that agrees
(the detectors are named apart only where their verdicts differ), one for the best and worst, one for the
failures, one that counts what is above the bound and names the worst few, one for the bias; every detail
(each detector's claim, each group above the bound) is in :attr:`Verdict.details`. Shortening never hides a
problem: anything abnormal is said, and counted, in the paragraph.

A part that cannot be said (no projective rows on the 4 corners, no CRLB, no corner file) is said to be
missing (:attr:`Verdict.missing`, in the paragraph too), never replaced by a default number. Sentences are
plain text: the report's template escapes them; a name holding a right-to-left character or a bidi control
is direction-isolated in them (:func:`isolate`). :func:`verdict_figure` draws the claim as one inline SVG.

The computation is vectorised (numpy): 100 000 result rows take a fraction of a second. This module reads
no file and imports no stage.
"""

from __future__ import annotations

import inspect
import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from checkerpose.eval.bootstrap import FEWEST_ITEMS, expanded_confidence
from checkerpose.eval.report_files import isolate
from checkerpose.eval.results import PhotometricCoverage, photometric_coverage

__all__ = [
    "BIAS_LIMIT_PX",
    "BOOTSTRAP_UNITS",
    "CLAIM_SUBSET",
    "CONFIDENCE",
    "EFFICIENCY_LIMIT",
    "EXPECTED_ABOVE_BOUND",
    "FAILED_SHOWN",
    "METHODS",
    "PERSPECTIVE",
    "PHOTOMETRIC_REASONS_SHOWN",
    "PROJECTIVE",
    "SHORT_SHOWN",
    "Finding",
    "PaperClaim",
    "Ranked",
    "Verdict",
    "find_verdict",
    "isolate",
    "percent",
    "photometric_reasons_text",
    "verdict_figure",
]

#: The paper's two methods (Horn 1999): the perspective (orthonormality-constrained) and the projective one.
PERSPECTIVE, PROJECTIVE = "perspective", "projective"
METHODS = (PERSPECTIVE, PROJECTIVE)
#: The subset of the paper's claim: the target's four corner points.
CLAIM_SUBSET = "outer4"
#: An estimator whose mean δθ is above this many times the mean CRLB is abnormal.
EFFICIENCY_LIMIT = 1.5
#: A detector whose mean corner residual ‖mean(du, dv)‖ is above this (pixels) is biased.
BIAS_LIMIT_PX = 0.02
#: The estimators the paper expects far above the bound: the projective (homography) methods.
EXPECTED_ABOVE_BOUND = frozenset({"projective", "projective_svd"})
#: Confidence level of every interval.
CONFIDENCE = 0.95
#: Above this many paired items the bootstrap resamples this many random blocks of items (:func:`_bootstrap`).
BOOTSTRAP_UNITS = 1000
#: How many failed items the details name before "and N more" (and how many of the unexpected groups above
#: the bound, the largest first, get a bootstrap interval).
FAILED_SHOWN = 5
#: How many estimators (above the bound) or detectors (biased) the short paragraph names before "and N more".
SHORT_SHOWN = 3


# ----------------------------------------------------------------------------------------------- results


@dataclass(frozen=True)
class PaperClaim:
    """The paper's claim on this data for one detector: projective vs perspective mean δθ on the 4 corners.

    Every mean is over the ``n_items`` items where both estimators succeeded with ground truth (paired); a
    CRLB or efficiency is None when a paired row has no CRLB (or the bound is 0), an interval bound None when
    there is no interval (fewer than 2 pairs, every pair alike, fewer than
    :data:`~checkerpose.eval.bootstrap.FEWEST_ITEMS` pairs, a resample with a zero perspective mean:
    ``interval_note`` says which).

    Attributes
    ----------
    detector, subset : str
    n_items : int
        Paired items.
    perspective_mean_deg, projective_mean_deg : float
        Mean δθ, degrees.
    perspective_crlb_deg, projective_crlb_deg : float or None
        Mean CRLB of the same rows, degrees.
    perspective_efficiency, projective_efficiency : float or None
        Mean δθ / mean CRLB (1 is the bound).
    ratio : float or None
        Projective / perspective mean δθ (None when the perspective mean is 0).
    ratio_low, ratio_high : float or None
        Its 95 % paired bootstrap interval (expanded percentile, :mod:`checkerpose.eval.bootstrap`).
    perspective_failed, projective_failed : int
        Items of the detector with no successful row of that estimator on the subset (detections that gave
        nothing included).
    perspective_low … projective_efficiency_high : float or None
        95 % intervals of the means and efficiencies, from the same resamples.
    interval_note : str
        Why there is no interval ("" when there is one).
    """

    detector: str
    subset: str
    n_items: int
    perspective_mean_deg: float
    projective_mean_deg: float
    perspective_crlb_deg: float | None
    projective_crlb_deg: float | None
    perspective_efficiency: float | None
    projective_efficiency: float | None
    ratio: float | None
    ratio_low: float | None
    ratio_high: float | None
    perspective_failed: int
    projective_failed: int
    perspective_low: float | None = None
    perspective_high: float | None = None
    projective_low: float | None = None
    projective_high: float | None = None
    perspective_efficiency_low: float | None = None
    perspective_efficiency_high: float | None = None
    projective_efficiency_low: float | None = None
    projective_efficiency_high: float | None = None
    interval_note: str = ""


@dataclass(frozen=True)
class Ranked:
    """One detector × estimator in the ranking of :func:`find_verdict`.

    Attributes
    ----------
    detector, estimator, subset : str
    n : int
        Items its mean is over (those every compared pair scored).
    mean_rot_err_deg : float or None
        Mean δθ over them, degrees (None for a worst pair that scored no item).
    efficiency : float or None
        That mean / the mean CRLB of the same rows (None without a CRLB on each).
    failure_rate : float
        Of the detector's items, the fraction with no successful row of this pair on the subset.
    pipeline_efficiency : float or None
        The mean δθ / the mean photometric bound (``photometric_crlb_rot_deg``: the least any pipeline can reach
        on the pixels), both over those of the ``n`` items that have a bound; None where none has one.
    n_photometric : int
        Of the ``n`` items, those with a photometric bound.
    """

    detector: str
    estimator: str
    subset: str
    n: int
    mean_rot_err_deg: float | None
    efficiency: float | None
    failure_rate: float
    pipeline_efficiency: float | None = None
    n_photometric: int = 0


@dataclass(frozen=True)
class Finding:
    """One abnormal thing.

    Attributes
    ----------
    kind : str
        ``above_bound`` (an estimator above :data:`EFFICIENCY_LIMIT` × the CRLB), ``bias`` (a detector above
        :data:`BIAS_LIMIT_PX`), ``failed`` (results that failed), ``no_truth`` (successful rows without an
        error against the truth), ``no_crlb`` (scored rows without a CRLB), ``inliers`` (a robust estimator
        that failed a row, or fell short of recall 0.999 or precision 1, on injected outliers).
    text : str
        One plain sentence.
    expected : bool
        The paper expects it (a projective method above the bound).
    """

    kind: str
    text: str
    expected: bool = False


@dataclass(frozen=True)
class Verdict:
    """What :func:`find_verdict` found.

    A Verdict is always true in a boolean context (it is an object, not a pass/fail flag); :attr:`clean`
    says whether nothing unexpected is abnormal.

    Attributes
    ----------
    claims : tuple of PaperClaim
        One per detector with paired perspective and projective results on the 4 corners.
    best, worst : Ranked or None
        The best and worst detector × estimator (None when fewer than two pairs can be compared).
    n_estimates : int
        Result rows (one per estimate, and one per detection that gave nothing to estimate from).
    n_failed : int
        Of these, the rows that failed.
    failure_rate : float
        ``n_failed / n_estimates`` (0 without rows).
    failed_items : tuple of (str, str)
        The first :data:`FAILED_SHOWN` distinct (item, reason) of the failed rows, in row order.
    n_failed_items : int
        Distinct items with a failed row.
    abnormal : tuple of Finding
    sentences : tuple of str
        The short paragraph, plain text: the claim, the best and worst, the failures, what is above the bound
        (counted, the worst few named), the bias, the robust estimators that failed rows or fell short of
        recall or precision on injected outliers (counted, the lowest named), then every :attr:`missing` sentence.
    missing : tuple of str
        Why a part could not be said.
    details : tuple of str
        Every finding in full, plain text: each detector's claim with its numbers, the ranking and its rule,
        the failed items, each detector × estimator × subset above the bound, each detector's bias, the
        robust estimators' inliers on injected outliers (one sentence), then the missing sentences.
    """

    claims: tuple[PaperClaim, ...]
    best: Ranked | None
    worst: Ranked | None
    n_estimates: int
    n_failed: int
    failure_rate: float
    failed_items: tuple[tuple[str, str], ...]
    abnormal: tuple[Finding, ...]
    sentences: tuple[str, ...]
    missing: tuple[str, ...]
    n_failed_items: int = 0
    details: tuple[str, ...] = ()

    @property
    def clean(self) -> bool:
        """Nothing abnormal but what the paper expects (a projective method above the bound)."""
        return all(finding.expected for finding in self.abnormal)

    @property
    def paragraph(self) -> str:
        """The sentences as one paragraph."""
        return " ".join(self.sentences)


# ----------------------------------------------------------------------------------------------- input


@dataclass(frozen=True)
class _Table:
    """The result rows as columns; codes index the name lists."""

    item: NDArray[np.intp]
    detector: NDArray[np.intp]
    estimator: NDArray[np.intp]
    subset: NDArray[np.intp]
    items: list[str]
    detectors: list[str]
    estimators: list[str]
    subsets: list[str]
    ok: NDArray[np.bool_]
    rot: NDArray[np.float64]  # NaN where missing
    crlb: NDArray[np.float64]
    n_points: NDArray[np.float64]
    reasons: list[str]
    photometric: NDArray[np.float64]  # the item's photometric bound, NaN where none


def _column(rows: Sequence[dict], key: str, default: object = ...) -> list:
    try:
        if default is ...:
            return list(map(operator.itemgetter(key), rows))
        return [row.get(key, default) for row in rows]
    except (KeyError, AttributeError, TypeError):
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                raise ValueError(f"result row {i}: expected a dict, found {type(row).__name__}") from None
            if key not in row:
                raise ValueError(
                    f"result row {i}: expected the column {key!r}, found the columns {sorted(map(str, row))}"
                ) from None
        raise


def _codes(values: list, key: str) -> tuple[NDArray[np.intp], list[str]]:
    """Each value's index in the list of distinct values (in order of first appearance), and that list."""
    names = list(dict.fromkeys(values))
    wrong = [name for name in names if not isinstance(name, str)]
    if wrong:
        i = values.index(wrong[0])
        raise ValueError(f"result row {i}, column {key!r}: expected text, found {wrong[0]!r}")
    index = {name: i for i, name in enumerate(names)}
    return np.fromiter(map(index.__getitem__, values), dtype=np.intp, count=len(values)), names


_NUMBER_TYPES = (int, float, np.integer, np.floating)


def _numbers(values: list, key: str, minimum: float | None = 0.0) -> NDArray[np.float64]:
    kinds = set(map(type, values)) - {type(None)}
    if any(not issubclass(kind, _NUMBER_TYPES) or issubclass(kind, (bool, np.bool_)) for kind in kinds):
        i, value = next(
            (i, v)
            for i, v in enumerate(values)
            if v is not None and (not isinstance(v, _NUMBER_TYPES) or isinstance(v, (bool, np.bool_)))
        )
        raise ValueError(f"result row {i}, column {key!r}: expected a number or None, found {value!r}")
    array = np.array(values, dtype=np.float64)  # None → NaN
    bad = ~np.isfinite(array) & ~np.isnan(array)
    bad |= np.isnan(array) & np.fromiter((v is not None for v in values), dtype=bool, count=len(values))
    if minimum is not None:
        bad |= array < minimum
    if bad.any():
        i = int(np.argmax(bad))
        expected = f"a finite number ≥ {minimum:g}" if minimum is not None else "a finite number"
        raise ValueError(f"result row {i}, column {key!r}: expected {expected} or None, found {values[i]!r}")
    return array


def _table(rows: Sequence[dict]) -> _Table:
    if not isinstance(rows, Sequence):
        raise ValueError(f"expected the result rows as a list of dicts, found {type(rows).__name__}")
    item, items = _codes(_column(rows, "item"), "item")
    detector, detectors = _codes(_column(rows, "detector"), "detector")
    estimator, estimators = _codes([e or "" for e in _column(rows, "estimator")], "estimator")
    subset, subsets = _codes([s or "" for s in _column(rows, "subset")], "subset")
    ok_values = _column(rows, "ok")
    if not set(map(type, ok_values)) <= {bool, np.bool_}:
        i = next(i for i, v in enumerate(ok_values) if not isinstance(v, (bool, np.bool_)))
        raise ValueError(f"result row {i}, column 'ok': expected True or False, found {ok_values[i]!r}")
    table = _Table(
        item=item,
        detector=detector,
        estimator=estimator,
        subset=subset,
        items=items,
        detectors=detectors,
        estimators=estimators,
        subsets=subsets,
        ok=np.array(ok_values, dtype=bool),
        rot=_numbers(_column(rows, "rot_err_deg"), "rot_err_deg"),
        crlb=_numbers(_column(rows, "crlb_rot_deg", None), "crlb_rot_deg"),
        n_points=_numbers(_column(rows, "n_points", None), "n_points"),
        reasons=[r or "" for r in _column(rows, "reason", "")],
        photometric=_numbers(_column(rows, "photometric_crlb_rot_deg", None), "photometric_crlb_rot_deg"),
    )
    key = ((table.item * len(detectors) + detector) * len(estimators) + estimator) * len(subsets) + subset
    unique, first, counts = np.unique(key, return_index=True, return_counts=True)
    if len(unique) < len(key):
        i = int(first[np.argmax(counts > 1)])
        raise ValueError(
            f"result row {i}: expected one row per (item, detector, estimator, subset), found "
            f"{int(counts.max())} rows of item {items[item[i]]!r}, detector {detectors[detector[i]]!r}, "
            f"estimator {estimators[estimator[i]]!r}, subset {subsets[subset[i]]!r}"
        )
    return table


# ----------------------------------------------------------------------------------------------- numbers


def _deg(value: float) -> str:
    return f"{value:.3g}°"


def _times(value: float) -> str:
    return f"{value:.3g}×"


def percent(rate: float) -> str:
    """A fraction in [0, 1] as a percentage to 2 significant digits, in fixed notation ("100 %", "33 %",
    "0.4 %", "0.0012 %"), never rounded to 0 % or 100 % unless it is exactly so (99.96 % is "99.96 %")."""
    value = 100 * rate
    if value in (0, 100):
        return f"{value:.0f} %"
    decimals = max(0, 1 - math.floor(math.log10(value)))
    while True:
        text = f"{value:.{decimals}f}"
        if 0 < float(text) < 100:
            return f"{text.rstrip('0').rstrip('.') if '.' in text else text} %"
        decimals += 1


def _plural(n: int, word: str, plural: str | None = None) -> str:
    return f"{n:,} {word if n == 1 else plural or word + 's'}"


def _names(names: list[str], more: str = "") -> str:
    """ "a, b and c", or "a, b, c and 3 more …" with ``more`` ("3 more …")."""
    if more:
        return ", ".join([*names, ""])[:-2] + f" and {more}" if names else more
    return ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else "".join(names)


def _short(value: float, limit: float | None = None, digits: int = 2, zeros: bool = True) -> str:
    """``value`` to ``digits`` significant digits, trailing zeros kept ("2.0", "0.97", "12") unless not
    ``zeros``; with ``limit``, as many more digits as it takes to read above a ``value`` that is above it
    (1.504 → "1.504", not "1.5")."""
    for shown in range(digits, 7):
        if abs(value) >= 10 ** (shown - 1):
            text = f"{value:.0f}"  # whole numbers: never "1.2e+02"
        else:
            text = f"{value:{'#' if zeros else ''}.{shown}g}"
            text = text.rstrip(".") if "e" not in text else f"{value:.{shown}g}"
        if limit is None or not value > limit or float(text) > limit:
            return text
    return f"{value:.12g}"


def _span(values: Sequence[float], limit: float | None = None) -> str:
    """ "3.3" when the values read alike (:func:`_short`), else "the smallest–the largest"."""
    low, high = _short(min(values), limit), _short(max(values), limit)
    return low if low == high else f"{low}–{high}"


def _seed_keyword(function) -> str:
    """scipy ≥ 1.15 takes the generator as ``rng``, earlier versions as ``random_state``."""
    return "rng" if "rng" in inspect.signature(function).parameters else "random_state"


def _bootstrap(
    samples: Sequence[NDArray[np.float64]], ratios: Sequence[tuple[int | None, int]], seed: int, resamples: int
) -> list[tuple[float, float] | None]:
    """95 % expanded percentile intervals of mean(samples[b]) / mean(samples[a]) for each (a, b) of ``ratios``
    (a None for the plain mean of b), the samples (all of one length n) resampled together: paired over the n
    items. None for an interval that is not finite.

    The interval is scipy's percentile interval at the level of
    :func:`checkerpose.eval.bootstrap.expanded_confidence` for the units resampled (the items, or the blocks
    below): as wide as a t-interval at few items (the plain percentile interval of a ratio of 8 items' means
    covers ~87 % at 95 %, the expanded ~94 %), the plain one at many.

    Above :data:`BOOTSTRAP_UNITS` items, the items are dealt at random (seeded) into that many blocks of
    sizes differing by at most one, and the blocks are resampled: every mean is then the resample's sum over
    the resample's item count, so each statistic is the same ratio of sums; for independent items the
    bootstrap distribution has the same centre and spread as resampling items, at a cost that does not grow
    with n.
    """
    from scipy import stats

    n = len(samples[0])
    generator = np.random.default_rng(seed)
    units = min(n, BOOTSTRAP_UNITS)
    if units < n:
        block = np.empty(n, dtype=np.intp)
        block[generator.permutation(n)] = np.arange(n) % units
        counts = np.bincount(block, minlength=units).astype(np.float64)
        samples = [np.bincount(block, sample, minlength=units) for sample in samples]
    else:
        counts = np.ones(n)
    pairs = [(0 if a is None else a + 1, b + 1) for a, b in ratios]

    def statistic(*resampled: NDArray[np.float64], axis: int = -1) -> NDArray[np.float64]:
        means = [np.mean(sample, axis=axis) for sample in resampled]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([means[b] / means[a] for a, b in pairs])

    result = stats.bootstrap(
        (counts, *samples),
        statistic,
        n_resamples=resamples,
        paired=True,
        vectorized=True,
        confidence_level=expanded_confidence(units, CONFIDENCE),
        method="percentile",
        **{_seed_keyword(stats.bootstrap): generator},
    )
    low, high = np.atleast_1d(result.confidence_interval.low), np.atleast_1d(result.confidence_interval.high)
    return [(float(a), float(b)) if math.isfinite(a) and math.isfinite(b) else None for a, b in zip(low, high)]


# ----------------------------------------------------------------------------------------------- parts


@dataclass(frozen=True)
class _Scores:
    """Per item (columns, global item codes) of one detector × estimator × subset."""

    ok: NDArray[np.bool_]  # a successful row
    err: NDArray[np.float64]  # its δθ, NaN where not scored (failed, no row, no truth)
    crlb: NDArray[np.float64]  # its CRLB, NaN where none


def _scores(table: _Table, rows: NDArray[np.bool_]) -> _Scores:
    n = len(table.items)
    ok, err, crlb = np.zeros(n, dtype=bool), np.full(n, np.nan), np.full(n, np.nan)
    good = rows & table.ok
    ok[table.item[good]] = True
    err[table.item[good]] = table.rot[good]
    crlb[table.item[good]] = table.crlb[good]
    return _Scores(ok, err, crlb)


def _code(names: list[str], name: str) -> int:
    return names.index(name) if name in names else -1


def _universe(table: _Table) -> NDArray[np.bool_]:
    """(detectors, items): whether the detector has any row of the item (a detection that gave nothing too)."""
    universe = np.zeros((len(table.detectors), len(table.items)), dtype=bool)
    universe[table.detector, table.item] = True
    return universe


def _mean_crlb(crlb: NDArray[np.float64]) -> float | None:
    return float(np.mean(crlb)) if len(crlb) and not np.isnan(crlb).any() else None


def _efficiency(mean: float, crlb: float | None) -> float | None:
    return mean / crlb if crlb else None


def _claim(table: _Table, d: int, universe: NDArray[np.bool_], seed: int, resamples: int) -> PaperClaim | str:
    """The claim of detector ``d``, or why there is none."""
    name = table.detectors[d]
    subset = _code(table.subsets, CLAIM_SUBSET)
    on_detector = (table.detector == d) & (table.subset == subset)
    rows = {method: on_detector & (table.estimator == _code(table.estimators, method)) for method in METHODS}
    absent = [method for method in METHODS if not rows[method].any()]
    if absent:
        return (
            f"The paper's claim cannot be said for the detector {isolate(name)}: it has no {' or '.join(absent)} "
            f"results on the 4 corners ({CLAIM_SUBSET})."
        )
    scores = {method: _scores(table, rows[method]) for method in METHODS}
    p, q = scores[PERSPECTIVE], scores[PROJECTIVE]
    paired = ~np.isnan(p.err) & ~np.isnan(q.err)
    failed = {method: int((universe[d] & ~scores[method].ok).sum()) for method in METHODS}
    unscored = {method: int((scores[method].ok & np.isnan(scores[method].err)).sum()) for method in METHODS}
    if not paired.any() and any(unscored.values()):
        why = "no ground truth (no true pose, so no error)"
        return (
            f"The paper's claim cannot be said for the detector {isolate(name)}: no item has both a perspective and a "
            f"projective error on the 4 corners; {unscored[PERSPECTIVE]:,} perspective and "
            f"{unscored[PROJECTIVE]:,} projective results succeeded but have {why}; "
            + (
                f"{failed[PERSPECTIVE]:,} and {failed[PROJECTIVE]:,} failed."
                if any(failed.values())
                else "none failed."
            )
        )
    if not paired.any():
        return (
            f"The paper's claim cannot be said for the detector {isolate(name)}: no item has both a perspective and a "
            f"projective error on the 4 corners ({failed[PERSPECTIVE]:,} perspective and "
            f"{failed[PROJECTIVE]:,} projective items failed)."
        )
    pe, qe, pc, qc = p.err[paired], q.err[paired], p.crlb[paired], q.crlb[paired]
    p_mean, q_mean = float(np.mean(pe)), float(np.mean(qe))
    p_crlb, q_crlb = _mean_crlb(pc), _mean_crlb(qc)
    n = int(paired.sum())
    ratio = q_mean / p_mean if p_mean > 0 else None
    intervals: list[tuple[float, float] | None] = [None] * 5
    note = ""
    if ratio is None:
        note = "the perspective mean error is 0"
    elif n < 2:
        note = "only 1 paired item"
    elif np.ptp(pe) == 0 and np.ptp(qe) == 0:
        note = f"all {n} paired items have the same two errors, so every resample is alike"
    elif n < FEWEST_ITEMS:
        note = _too_few_note(n)
    else:
        samples, ratios = [pe, qe], [(0, 1), (None, 0), (None, 1)]
        if p_crlb and q_crlb:  # the two CRLBs of one detection are one (resampled once)
            samples += [pc] if np.array_equal(pc, qc) else [pc, qc]
            ratios += [(2, 0), (len(samples) - 1, 1)]
        intervals[: len(ratios)] = _bootstrap(samples, ratios, seed, resamples)
        if intervals[0] is None:
            note = "a resample's perspective mean error is 0, so the interval is not finite"
    ratio_ci, p_ci, q_ci, pe_ci, qe_ci = ((None, None) if i is None else i for i in intervals)
    return PaperClaim(
        detector=name,
        subset=CLAIM_SUBSET,
        n_items=n,
        perspective_mean_deg=p_mean,
        projective_mean_deg=q_mean,
        perspective_crlb_deg=p_crlb,
        projective_crlb_deg=q_crlb,
        perspective_efficiency=_efficiency(p_mean, p_crlb),
        projective_efficiency=_efficiency(q_mean, q_crlb),
        ratio=ratio,
        ratio_low=ratio_ci[0],
        ratio_high=ratio_ci[1],
        perspective_failed=failed[PERSPECTIVE],
        projective_failed=failed[PROJECTIVE],
        perspective_low=p_ci[0],
        perspective_high=p_ci[1],
        projective_low=q_ci[0],
        projective_high=q_ci[1],
        perspective_efficiency_low=pe_ci[0],
        perspective_efficiency_high=pe_ci[1],
        projective_efficiency_low=qe_ci[0],
        projective_efficiency_high=qe_ci[1],
        interval_note=note,
    )


def _too_few_note(n: int) -> str:
    """Why ``n`` paired items (2 ≤ n < :data:`~checkerpose.eval.bootstrap.FEWEST_ITEMS`) get no interval."""
    return (
        f"only {n} paired items: below {FEWEST_ITEMS} no 95 % interval holds without assuming how the errors are "
        f"distributed ({FEWEST_ITEMS - 1} items all on one side give a sign test only p = "
        f"{2 * 0.5 ** (FEWEST_ITEMS - 1):.2g})"
    )


def _too_few(claim: PaperClaim) -> bool:
    """Whether ``claim`` has no interval because it has too few paired items (:func:`_too_few_note`)."""
    return claim.ratio is not None and claim.interval_note == _too_few_note(claim.n_items)


def _claim_sentence(claim: PaperClaim) -> str:
    def beside(method: str, mean: float, crlb: float | None, efficiency: float | None) -> str:
        if crlb is None:
            return f"{method} {_deg(mean)} (no CRLB to compare)"
        if efficiency is None:
            return f"{method} {_deg(mean)} (CRLB {_deg(crlb)})"
        return f"{method} {_deg(mean)} ({_times(efficiency)} its CRLB {_deg(crlb)})"

    p = beside(PERSPECTIVE, claim.perspective_mean_deg, claim.perspective_crlb_deg, claim.perspective_efficiency)
    q = beside(PROJECTIVE, claim.projective_mean_deg, claim.projective_crlb_deg, claim.projective_efficiency)
    counts = (claim.perspective_failed, claim.projective_failed)
    failed = [f"{count:,} {method}" for method, count in zip(METHODS, counts) if count]
    over = f"over {_plural(claim.n_items, 'item')} where both succeeded" + (
        f" ({' and '.join(failed)} failed)" if failed else ""
    )
    if claim.ratio is None:
        return f"On the 4 corners with {isolate(claim.detector)}, {over}: {p}, {q}; no ratio: {claim.interval_note}."
    head = f"On the 4 corners with {isolate(claim.detector)}, the projective error is {_times(claim.ratio)}"
    if _too_few(claim):
        return f"{head} the perspective error {over}: {q}, {p}; {_JUDGEMENTS['few']}: {claim.interval_note}."
    if claim.ratio_low is None or claim.ratio_high is None:
        return f"{head} the perspective error {over} (no interval: {claim.interval_note}): {q}, {p}."
    interval = f"(95 % CI {claim.ratio_low:.3g}–{claim.ratio_high:.3g})"
    if claim.ratio_low > 1:
        judgement = "as the paper says, the projective method is the worse"
    elif claim.ratio_high < 1:
        judgement = "contrary to the paper, the projective method is the better"
    else:
        judgement = "the interval includes 1, so this data cannot tell the two methods apart"
    return f"{head} {interval} the perspective error {over}: {q}, {p}; {judgement}."


#: The short claim's judgement of each kind (:func:`_judgement`).
_JUDGEMENTS = {
    "says": "as the paper says",
    "contrary": "contrary to the paper: the projective method is the better",
    "undecided": "but the interval includes 1: this data cannot tell the two methods apart",
    "few": "too few items to tell",
}


def _judgement(claim: PaperClaim) -> str:
    """The kind of a claim's verdict: ``says``, ``contrary``, ``undecided``, ``few`` (too few paired items for
    an interval: fewer than :data:`~checkerpose.eval.bootstrap.FEWEST_ITEMS`), ``no ratio`` or
    ``no interval: …``."""
    if claim.ratio is None:
        return "no ratio"
    if _too_few(claim):
        return "few"
    if claim.ratio_low is None or claim.ratio_high is None:
        return f"no interval: {claim.interval_note}"
    if claim.ratio_low > 1:
        return "says"
    return "contrary" if claim.ratio_high < 1 else "undecided"


def _short_claims(claims: list[PaperClaim]) -> list[str]:
    """The claim in one sentence per kind of verdict (:func:`_judgement`), the most detectors first: the
    detectors named only when the kinds differ ("all 3 detectors" else), each number the range over them."""
    groups: dict[str, list[PaperClaim]] = {}
    for claim in claims:
        groups.setdefault(_judgement(claim), []).append(claim)
    sentences: list[str] = []
    said_ratio = False  # a later sentence of a ratio says "With c, it is …"
    for kind, members in sorted(groups.items(), key=lambda group: -len(group[1])):
        names = _names([isolate(c.detector) for c in members])
        who = f"with {names}" if len(groups) > 1 else f"all {len(members)} detectors" if len(members) > 1 else names
        low, high = min(c.n_items for c in members), max(c.n_items for c in members)
        items = f"{low}–{high} items" if low != high else _plural(low, "item")
        if kind == "no ratio":
            projective = _span([c.projective_mean_deg for c in members])
            sentences.append(
                f"On the 4 corners with {names}, the perspective mean error is 0 over {items}, so there is no ratio "
                f"(projective {projective}°)."
            )
            continue
        ratio = _span([c.ratio for c in members])
        if kind == "few":
            interval = "no interval"
            judgement = (
                f", {_JUDGEMENTS['few']}: below {FEWEST_ITEMS} paired items no 95 % interval holds without assuming "
                f"how the errors are distributed"
            )
        elif kind.startswith("no interval"):
            interval, judgement = kind, ""
        else:
            lows, highs = [c.ratio_low for c in members], [c.ratio_high for c in members]
            alike = _span(lows) == _short(min(lows)) and _span(highs) == _short(min(highs))
            interval = f"95 % CI{'' if alike else 's within'} {_short(min(lows))}–{_short(max(highs))}"
            judgement = f", {_JUDGEMENTS[kind]}"
        bounded = [c for c in members if c.perspective_efficiency and c.projective_efficiency]
        unbounded = [isolate(c.detector) for c in members if not (c.perspective_efficiency and c.projective_efficiency)]
        crlb = ""
        if bounded:
            crlb = (
                f"; projective is {_span([c.projective_efficiency for c in bounded])}× the CRLB, perspective "
                f"{_span([c.perspective_efficiency for c in bounded])}×"
            )
        if unbounded:
            crlb += f"; {'no' if not bounded else 'and no'} CRLB with {_names(unbounded)}"
        if said_ratio:
            head = f"{who[0].upper()}{who[1:]}, it is {ratio}× ({interval}, {items})"
        else:
            head = f"On the 4 corners the projective error is {ratio}× the perspective ({interval}; {who}, {items})"
        said_ratio = True
        sentences.append(f"{head}{judgement}{crlb}.")
    return sentences


def _ranking_subset(table: _Table, estimates: NDArray[np.bool_]) -> int | None:
    """The subset whose estimates have the most points (mean n_points); ties and missing counts by row count."""
    if not estimates.any():
        return None
    codes = table.subset[estimates]
    rows = np.bincount(codes, minlength=len(table.subsets))
    points = np.where(np.isnan(table.n_points[estimates]), 0.0, table.n_points[estimates])
    counted = np.bincount(codes, ~np.isnan(table.n_points[estimates]), minlength=len(table.subsets))
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_points = np.where(counted > 0, np.bincount(codes, points, minlength=len(table.subsets)) / counted, -1)
    order = np.lexsort((-rows, -mean_points))
    return int(order[0])


def _no_ranking(why: str) -> tuple[None, None, str, str, int]:
    return None, None, "", f"The best and worst detector × estimator cannot be said: {why}.", 0


def _rank(table: _Table, universe: NDArray[np.bool_]) -> tuple[Ranked | None, Ranked | None, str, str, int]:
    """Best, worst, the subset ranked on, why there is no ranking ("" when there is one) and how many pairs
    were ranked."""
    estimates = table.estimator != _code(table.estimators, "")
    subset = _ranking_subset(table, estimates)
    if subset is None:
        return _no_ranking("no estimator ran")
    on = estimates & (table.subset == subset)
    combo = table.detector[on] * len(table.estimators) + table.estimator[on]
    combos, index = np.unique(combo, return_inverse=True)
    shape = (len(combos), len(table.items))
    ok, err, crlb = np.zeros(shape, dtype=bool), np.full(shape, np.nan), np.full(shape, np.nan)
    photometric = np.full(shape, np.nan)
    good = table.ok[on]
    items = table.item[on]
    ok[index[good], items[good]] = True
    err[index[good], items[good]] = table.rot[on][good]
    crlb[index[good], items[good]] = table.crlb[on][good]
    photometric[index[good], items[good]] = table.photometric[on][good]
    scored = ~np.isnan(err)
    detectors = combos // len(table.estimators)
    expected = universe[detectors]
    failure = (expected & ~ok).sum(axis=1) / expected.sum(axis=1)
    name = table.subsets[subset] or "(no subset)"

    def label(c: int) -> tuple[str, str]:
        return table.detectors[combos[c] // len(table.estimators)], table.estimators[combos[c] % len(table.estimators)]

    def ranked(c: int, over: NDArray[np.bool_]) -> Ranked:
        over = over & scored[c]
        mean = float(np.mean(err[c, over])) if over.any() else None
        bounded = over & ~np.isnan(photometric[c])
        pixels = float(np.mean(photometric[c, bounded])) if bounded.any() else None
        return Ranked(
            *label(c),
            subset=table.subsets[subset],
            n=int(over.sum()),
            mean_rot_err_deg=mean,
            efficiency=None if mean is None else _efficiency(mean, _mean_crlb(crlb[c, over])),
            failure_rate=float(failure[c]),
            pipeline_efficiency=None if pixels is None else _efficiency(float(np.mean(err[c, bounded])), pixels),
            n_photometric=int(bounded.sum()),
        )

    def pick(members: NDArray[np.intp], largest: bool) -> Ranked | None:
        common = scored[members].all(axis=0)
        if not common.any():  # ties broken by name only for the worst, which may have scored nothing
            return ranked(min(members, key=label), scored[min(members, key=label)]) if largest else None
        means = [float(np.mean(err[c, common])) for c in members]
        keys = [(-m if largest else m, *label(c)) for m, c in zip(means, members)]
        return ranked(members[min(range(len(members)), key=keys.__getitem__)], common)

    if len(combos) < 2:  # nothing to rank, but the one pipeline's figures (its photometric efficiency) still hold
        _, _, _, why, n = _no_ranking(f"only one ran on the subset {isolate(name)}")
        return ranked(0, scored[0]), None, name, why, n
    every = np.arange(len(combos))
    least = every[failure == failure.min()]
    most = every[failure == failure.max()]
    best, worst = pick(least, largest=False), pick(most, largest=True)
    if best is None:
        return _no_ranking(f"no item on the subset {isolate(name)} was scored by every one of those that failed least")
    return best, worst, name, "", len(combos)


def _pair(ranked: Ranked) -> str:
    """ "detector × estimator", each name isolated (:func:`isolate`)."""
    return f"{isolate(ranked.detector)} × {isolate(ranked.estimator)}"


def _ranked(ranked: Ranked) -> str:
    if ranked.mean_rot_err_deg is None:
        return f"{_pair(ranked)} ({percent(ranked.failure_rate)} failed, no item scored)"
    efficiency = "" if ranked.efficiency is None else f", {_times(ranked.efficiency)} the CRLB"
    return (
        f"{_pair(ranked)} ({_deg(ranked.mean_rot_err_deg)} mean δθ over "
        f"{_plural(ranked.n, 'item')}{efficiency}; {percent(ranked.failure_rate)} failed)"
    )


def _tie(best: Ranked, worst: Ranked) -> bool:
    """Whether the best and the worst tie: the same failure rate and mean δθ (then every pair between them
    does, as both are over the items every pair scored)."""
    return best.failure_rate == worst.failure_rate and best.mean_rot_err_deg == worst.mean_rot_err_deg


def _tie_sentence(tied: Ranked, subset: str, n_pairs: int, short: bool) -> str:
    """Every ranked pair ties at ``tied``'s failure rate and mean δθ."""
    at = f"{_short(tied.mean_rot_err_deg)}° mean δθ over {_plural(tied.n, 'item')}, {percent(tied.failure_rate)} failed"
    if short:
        return (
            f"On the subset {isolate(subset)}, all {n_pairs} detector × estimator pairs tie at {at}: no best or worst."
        )
    return (
        f"On the subset {isolate(subset)}, ranked by failure rate and then by mean δθ over the items every compared "
        f"pair scored, all {n_pairs} detector × estimator pairs tie at {at}: none is best or worst."
    )


def _rank_sentence(best: Ranked, worst: Ranked, subset: str) -> str:
    return (
        f"On the subset {isolate(subset)}, ranked by failure rate and then by mean δθ over the items every compared "
        f"pair scored, the best detector × estimator is {_ranked(best)} and the worst {_ranked(worst)}."
    )


def _short_rank(best: Ranked, worst: Ranked, subset: str) -> str:
    """The best and worst in a few words (the rule is in the details)."""

    def short(ranked: Ranked, first: bool) -> str:
        failed = f"{percent(ranked.failure_rate)} failed"
        if ranked.mean_rot_err_deg is None:
            return f"{_pair(ranked)} ({failed}, no item scored)"
        parts = [f"{'mean δθ ' if first else ''}{_short(ranked.mean_rot_err_deg)}°"]
        if ranked.efficiency is not None:
            parts.append(f"{_short(ranked.efficiency)}×{' the CRLB' if first else ''}")
        if ranked.failure_rate:
            parts.append(failed)
        return f"{_pair(ranked)} ({', '.join(parts)})"

    return f"Best on {isolate(subset)}: {short(best, True)}; worst: {short(worst, False)}."


def _above_bound(table: _Table, seed: int, resamples: int) -> tuple[list[Finding], list[str], list[str], str]:
    """Estimators above :data:`EFFICIENCY_LIMIT` × the CRLB: findings, the details' sentences, what lacks a
    CRLB (missing), and the paragraph's one sentence ("" when no group has a CRLB)."""
    estimates = (table.estimator != _code(table.estimators, "")) & table.ok & ~np.isnan(table.rot)
    bounded = estimates & ~np.isnan(table.crlb)
    n_e, n_s = len(table.estimators), len(table.subsets)
    group = (table.detector * n_e + table.estimator) * n_s + table.subset
    size = len(table.detectors) * n_e * n_s
    with_bound = np.bincount(group[bounded], minlength=size)
    rot = np.bincount(group[bounded], table.rot[bounded], minlength=size)
    crlb = np.bincount(group[bounded], table.crlb[bounded], minlength=size)
    with np.errstate(divide="ignore", invalid="ignore"):
        efficiency = np.where((with_bound > 0) & (crlb > 0), rot / crlb, np.nan)
    findings: list[Finding] = []
    expected_worst: dict[str, tuple[float, str]] = {}
    unexpected: list[str] = []
    flagged = np.flatnonzero(efficiency > EFFICIENCY_LIMIT)
    for g in flagged[np.argsort(-efficiency[flagged], kind="stable")]:  # the largest first
        detector, estimator = table.detectors[g // (n_e * n_s)], table.estimators[(g // n_s) % n_e]
        subset = table.subsets[g % n_s]
        where = f"{isolate(estimator)} with {isolate(detector)} on {isolate(subset)}"
        value = float(efficiency[g])
        if estimator in EXPECTED_ABOVE_BOUND:
            text = (
                f"{where} is {_times(value)} the CRLB (above {EFFICIENCY_LIMIT:g}×), as the paper expects of a "
                f"projective method."
            )
            findings.append(Finding("above_bound", text, expected=True))
            if value > expected_worst.get(estimator, (0.0, ""))[0]:
                expected_worst[estimator] = (value, f"{isolate(detector)}, {isolate(subset)}")
            continue
        rows = bounded & (group == g)
        interval = ""
        varied = np.ptp(table.rot[rows]) > 0 or np.ptp(table.crlb[rows]) > 0
        if len(unexpected) < FAILED_SHOWN and int(with_bound[g]) >= FEWEST_ITEMS and varied:  # the largest few
            bounds = _bootstrap([table.crlb[rows], table.rot[rows]], [(0, 1)], seed, resamples)[0]
            if bounds is not None:
                caveat = f", which includes {EFFICIENCY_LIMIT:g}" if bounds[0] <= EFFICIENCY_LIMIT else ""
                interval = f" (95 % CI {bounds[0]:.3g}–{bounds[1]:.3g}{caveat})"
        text = (
            f"{where} is {_short(value, EFFICIENCY_LIMIT, 3, zeros=False)}× the CRLB{interval}, above the limit of "
            f"{EFFICIENCY_LIMIT:g}×, over "
            f"{_plural(int(with_bound[g]), 'item')}."
        )
        findings.append(Finding("above_bound", text))
        unexpected.append(text)
    expected = [finding.text for finding in findings if finding.expected]
    rated = int(np.isfinite(efficiency).sum())
    details, short = list(unexpected), ""
    if expected_worst:
        parts = [f"{isolate(e)} up to {_times(v)} ({where})" for e, (v, where) in sorted(expected_worst.items())]
        details.append(f"As the paper expects, the projective methods are far above the CRLB: {_names(parts)}.")
        details += expected
    if unexpected:
        worst: dict[str, list[float]] = {}  # estimator → its groups' efficiencies, the largest first
        for g in flagged[np.argsort(-efficiency[flagged], kind="stable")]:
            estimator = table.estimators[(g // n_s) % n_e]
            if estimator not in EXPECTED_ABOVE_BOUND:
                worst.setdefault(estimator, []).append(float(efficiency[g]))
        named = [
            f"{isolate(estimator)} {_short(values[0], EFFICIENCY_LIMIT)}×"
            for estimator, values in list(worst.items())[:SHORT_SHOWN]
        ]
        more = f"{len(worst) - SHORT_SHOWN:,} more" if len(worst) > SHORT_SHOWN else ""
        short = (
            f"Above {EFFICIENCY_LIMIT:g}× the CRLB: {len(unexpected):,} of {rated:,} detector × estimator × subset "
            f"groups (worst {_names(named, more)})"
        )
        if expected:
            top = max(v for v, _ in expected_worst.values())
            short += f" and, as the paper expects, {len(expected):,} more of the projective methods ({_short(top)}×)"
        short += "."
    elif rated:
        other = " other" if expected_worst else ""
        details.append(f"No{other} estimator is above {EFFICIENCY_LIMIT:g}× the CRLB.")
        short = details[-1]
        if expected:
            top = max(v for v, _ in expected_worst.values())
            short = (
                f"No{other} estimator is above {EFFICIENCY_LIMIT:g}× the CRLB; the projective methods are "
                f"({_plural(len(expected), 'group')}, up to {_short(top)}×), as the paper expects."
            )
    missing = []
    no_bound = estimates & np.isnan(table.crlb)
    if no_bound.any():
        groups = np.unique(group[no_bound])
        more = f"{len(groups) - FAILED_SHOWN} more" if len(groups) > FAILED_SHOWN else ""
        named = [
            f"{isolate(table.estimators[(g // n_s) % n_e])} with {isolate(table.detectors[g // (n_e * n_s)])} on "
            f"{isolate(table.subsets[g % n_s])}"
            for g in groups[:FAILED_SHOWN]
        ]
        missing.append(
            f"{_plural(int(no_bound.sum()), 'scored result')} ha{'s' if no_bound.sum() == 1 else 've'} no CRLB, so "
            f"their distance from the bound cannot be said ({_names(named, more)})."
        )
    zero = (with_bound > 0) & ~(crlb > 0)
    if zero.any():
        missing.append(
            f"{_plural(int(zero.sum()), 'detector × estimator × subset')} ha{'s' if zero.sum() == 1 else 've'} a "
            f"CRLB of 0, so their efficiency cannot be said."
        )
    return findings, details, missing, short


def _bias(
    corners: dict[str, np.ndarray] | None, detectors: list[str]
) -> tuple[list[Finding], list[str], list[str], str]:
    """Detectors whose mean corner residual is above :data:`BIAS_LIMIT_PX`: findings, the details' sentences,
    missing, and the paragraph's one sentence ("" without residuals)."""
    if corners is None:
        return [], [], ["Detector bias cannot be said: no per-corner residuals (corner file) were given."], ""
    if not isinstance(corners, dict):
        raise ValueError(f"expected the corner residuals as a dict of arrays, found {type(corners).__name__}")
    for key in ("detector", "du", "dv"):
        if key not in corners:
            raise ValueError(f"corner residuals: expected the column {key!r}, found {sorted(map(str, corners))}")
    names = np.asarray(corners["detector"], dtype=object)
    try:
        du, dv = (np.asarray(corners[key], dtype=np.float64) for key in ("du", "dv"))
    except (TypeError, ValueError):
        raise ValueError("corner residuals: expected numbers (px) in the columns 'du' and 'dv'") from None
    if not (names.shape == du.shape == dv.shape and names.ndim == 1):
        raise ValueError(
            f"corner residuals: expected the columns 'detector', 'du' and 'dv' of one length, found shapes "
            f"{names.shape}, {du.shape} and {dv.shape}"
        )
    if not (np.isfinite(du).all() and np.isfinite(dv).all()):
        i = int(np.argmax(~(np.isfinite(du) & np.isfinite(dv))))
        raise ValueError(f"corner residuals, row {i}: expected finite du and dv (px), found {du[i]!r}, {dv[i]!r}")
    codes, found = _codes(names.tolist(), "detector")
    count = np.bincount(codes, minlength=len(found))
    mean_u = np.bincount(codes, du, minlength=len(found)) / np.maximum(count, 1)
    mean_v = np.bincount(codes, dv, minlength=len(found)) / np.maximum(count, 1)
    size = np.hypot(mean_u, mean_v)
    findings, sentences = [], []
    for i in np.argsort(-size, kind="stable"):
        if size[i] > BIAS_LIMIT_PX:
            text = (
                f"The detector {isolate(found[i])} is biased: its mean corner residual is ({mean_u[i]:+.3f}, "
                f"{mean_v[i]:+.3f}) px, {size[i]:.3f} px long, above {BIAS_LIMIT_PX:g} px, over "
                f"{_plural(int(count[i]), 'corner')}."
            )
            findings.append(Finding("bias", text))
            sentences.append(text)
    if not findings and len(found):
        i = int(np.argmax(size))
        sentences.append(
            f"No detector's mean corner residual is above {BIAS_LIMIT_PX:g} px (the largest: {isolate(found[i])}, "
            f"{size[i]:.3f} px)."
        )
    without = [d for d in detectors if d not in set(found)]
    pronoun = "it" if len(without) == 1 else "them"
    missing = (
        [f"The bias of {_names([isolate(d) for d in without])} cannot be said: no corner residual is of {pronoun}."]
        if without
        else []
    )
    order = np.argsort(-size, kind="stable")
    biased = [int(i) for i in order if size[i] > BIAS_LIMIT_PX]
    if len(biased) == 1:
        (i,) = biased
        short = (
            f"The detector {isolate(found[i])} is biased: its mean corner residual is {size[i]:.3f} px (above "
            f"{BIAS_LIMIT_PX:g} px)."
        )
    elif biased:
        named = [f"{isolate(found[i])} ({size[i]:.3f} px)" for i in biased[:SHORT_SHOWN]]
        more = f"{len(biased) - SHORT_SHOWN} more" if len(biased) > SHORT_SHOWN else ""
        short = f"{len(biased)} detectors are biased above {BIAS_LIMIT_PX:g} px: {_names(named, more)}."
    elif len(found):
        i = int(order[0])
        short = f"No detector's bias is above {BIAS_LIMIT_PX:g} px (largest: {isolate(found[i])}, {size[i]:.3f} px)."
    else:
        short = ""
    return findings, sentences, missing, short


def _failures(table: _Table) -> tuple[int, tuple[tuple[str, str], ...], int, list[Finding], list[str], str]:
    """Failed rows: their count, the first (item, reason), the items, findings, the details' sentences, and
    the paragraph's one sentence (the first failed item and how many more)."""
    failed = ~table.ok
    n, total = int(failed.sum()), len(table.ok)
    if not total:
        return 0, (), 0, [], ["There are no results."], "There are no results."
    if not n:
        return 0, (), 0, [], [f"No result failed (of {total:,})."], f"No result failed (of {total:,})."
    first: dict[tuple[str, str], None] = {}
    for i in np.flatnonzero(failed):
        first.setdefault((table.items[table.item[i]], table.reasons[i] or "(no reason)"), None)
        if len(first) > FAILED_SHOWN:
            break
    shown = tuple(first)[:FAILED_SHOWN]
    n_items = len(np.unique(table.item[failed]))
    detections = int((failed & (table.estimator == _code(table.estimators, ""))).sum())
    rest = int(failed[: i + 1].sum()) if len(first) > FAILED_SHOWN else n  # rows up to the first not shown
    more = f"{_plural(n - rest + 1, 'more failed result')}" if len(first) > FAILED_SHOWN else ""
    listed = _names([f"{isolate(item)} ({isolate(reason)})" for item, reason in shown], more)
    head = f"{n:,} of {total:,} results failed ({percent(n / total)}), on {_plural(n_items, 'item')}: "
    text = head + listed + (f"; {_detections(detections)}" if detections else "") + "."
    (item, reason), *_ = shown
    if n_items == 1:
        short = (
            f"{n:,} of {total:,} results failed ({percent(n / total)}), all of item {isolate(item)}: {isolate(reason)}."
        )
    else:
        short = head + f"{isolate(item)} ({isolate(reason)}) and {n_items - 1:,} more."
    return n, shown, n_items, [Finding("failed", text)], [text], short


def _inliers(rows: Sequence[dict]) -> tuple[list[Finding], list[str], str]:
    """With injected outliers, the robust estimators' classification: findings, the details' one sentence,
    and the paragraph's ("" when every robust group scored every row, kept ≥ 99.9 % of its true inliers and
    no outlier, or without outlier injection). A robust estimator's failed row is a shortfall too: it kept
    nothing (:func:`~checkerpose.eval.report_views.short_of_perfect`)."""
    from checkerpose.eval.report_views import (
        PRECISION_LIMIT,
        RECALL_LIMIT,
        inlier_groups,
        short_of_perfect,
        shortfall,
    )

    groups = [g for g in inlier_groups(rows) if g.robust]
    if not groups:
        return [], [], ""
    short = short_of_perfect(groups)
    if not short:
        text = (
            f"On the injected outliers every robust estimator scored every row and kept at least "
            f"{percent(RECALL_LIMIT)} of the true inliers and no outlier "
            f"({_plural(len(groups), 'detector × estimator × subset group')})."
        )
        return [], [text], ""

    def named(g) -> str:
        return shortfall(g, f"{isolate(g.estimator)} with {isolate(g.detector)} on {isolate(g.subset)}")

    more = f"{len(short) - FAILED_SHOWN:,} more" if len(short) > FAILED_SHOWN else ""
    listed = _names([named(g) for g in short[:FAILED_SHOWN]], more)
    text = (
        f"On the injected outliers {_plural(len(short), 'robust detector × estimator × subset group')} of "
        f"{len(groups):,} {'falls' if len(short) == 1 else 'fall'} short (a failed row, recall below "
        f"{RECALL_LIMIT:g} or precision below {PRECISION_LIMIT:g}): {listed}."
    )
    worst = short[0]
    brief = (
        f"Short on the injected outliers (a failed row, recall below {RECALL_LIMIT:g} or precision below "
        f"{PRECISION_LIMIT:g}): {len(short):,} of {len(groups):,} robust groups (lowest {isolate(worst.estimator)} "
        f"with {isolate(worst.detector)} on {isolate(worst.subset)})."
    )
    return [Finding("inliers", text)], [text], brief


#: How many reasons for items without a photometric bound a sentence names before "and N more".
PHOTOMETRIC_REASONS_SHOWN = 3


def photometric_reasons_text(coverage: PhotometricCoverage) -> str:
    """The items without a photometric bound counted per reason (the most common first, at most
    :data:`PHOTOMETRIC_REASONS_SHOWN`): "6 items: the sensor has no noise …; 1 item: …"; "" when every item has
    one."""
    shown = [f"{_plural(count, 'item')}: {isolate(reason)}" for reason, count in coverage.reasons]
    more = len(shown) - PHOTOMETRIC_REASONS_SHOWN
    text = "; ".join(shown[:PHOTOMETRIC_REASONS_SHOWN])
    return text + (f"; and {_plural(more, 'other reason')}" if more > 0 else "")


def _photometric(
    rows: Sequence[dict], best: Ranked | None, alone: bool = False
) -> tuple[list[str], list[str], list[str]]:
    """The sentence (short paragraph), the detail and what cannot be said of the best pipeline's efficiency
    against the photometric bound. Results without the bound's columns (written before they existed) say so in
    the details only: there is nothing wrong with them."""
    coverage = photometric_coverage(rows)
    if not coverage.recorded:
        return [], ["These results carry no photometric bound (no photometric_crlb_rot_deg column, or all empty)."], []
    why = photometric_reasons_text(coverage)
    if not coverage.with_bound:
        return [], [], [f"The photometric bound is absent: no item has one ({why})."]
    if best is None or best.pipeline_efficiency is None:
        which = "there is no best pipeline" if best is None else f"none of the items {_pair(best)} is ranked on has one"
        return (
            [],
            [],
            [f"The best pipeline's efficiency against the photometric bound cannot be said: {which} ({why})."],
        )
    corner = (
        ""
        if best.efficiency is None
        else f" (corner-based efficiency {_short(best.efficiency, digits=3, zeros=False)})"
    )
    over = "" if best.n_photometric == best.n else f" over the {best.n_photometric} of its {best.n} items with one"
    sentence = (
        f"{'The one pipeline' if alone else 'Best pipeline'}: {_pair(best)} at "
        f"{_short(best.pipeline_efficiency, digits=3, zeros=False)}× the photometric bound{over}{corner}."
    )
    detail = (
        f"{sentence[:-1]}: its mean δθ over the mean photometric bound of the same items (the least mean δθ any "
        "unbiased detector and estimator can reach on the raw pixels, on average over the noise; 1 is all the "
        "information in the image)." + (f" Items without a bound: {why}." if why else "")
    )
    sentences = [sentence]
    # below the bound beyond sampling error (the mean of n errors of an efficient estimator has a relative standard
    # error of about 0.42/√n, E‖x‖ of a 3-D Gaussian): the image model does not describe these images
    reach = 1.0 + 3.0 * 0.42 / np.sqrt(max(best.n_photometric, 1))
    if best.pipeline_efficiency * reach < 1.0:
        efficiency = _short(best.pipeline_efficiency, digits=3, zeros=False)
        sentences.append(
            f"That is below the photometric bound beyond sampling error ({efficiency}× over {best.n_photometric} "
            "items): the bound's image model does not describe these images, or the "
            "pipeline is biased towards the truth — a finding to look into, not a result."
        )
    return sentences, [detail], []


def _detections(n: int) -> str:
    if n == 1:
        return "1 of them is a detection that gave nothing to estimate from"
    return f"{n:,} of them are detections that gave nothing to estimate from"


def _no_truth(table: _Table) -> list[Finding]:
    unscored = table.ok & np.isnan(table.rot) & (table.estimator != _code(table.estimators, ""))
    if not unscored.any():
        return []
    return [
        Finding(
            "no_truth",
            f"{_plural(int(unscored.sum()), 'successful estimate')} ha{'s' if unscored.sum() == 1 else 've'} no "
            f"error against the truth (no ground truth?), so {'it is' if unscored.sum() == 1 else 'they are'} "
            f"in no mean.",
        )
    ]


# ----------------------------------------------------------------------------------------------- verdict


def find_verdict(
    rows: list[dict], corners: dict[str, np.ndarray] | None = None, *, seed: int = 0, resamples: int = 2000
) -> Verdict:
    """The verdict of a run's results: the paper's claim, the best and worst, failures, anything abnormal.

    **The paper's claim**, per detector: on the 4 corners (:data:`CLAIM_SUBSET`), the mean δθ of
    :data:`PROJECTIVE` and of :data:`PERSPECTIVE` over the items where both succeeded with an error against the
    truth (paired), and their ratio (projective / perspective, a ratio of means) with a 95 % bootstrap interval
    resampling the paired items (``scipy.stats.bootstrap``, ``paired=True``, seeded with ``seed``; the
    expanded percentile interval of :mod:`checkerpose.eval.bootstrap`, as the comparison's); the intervals
    of both means and both efficiencies (mean δθ / mean CRLB) come from the same resamples. Fewer than 2
    pairs, or pairs all alike, give no interval, and the sentence says so.

    **Below 6 paired items** (:data:`checkerpose.eval.bootstrap.FEWEST_ITEMS`) there is no interval and the
    judgement is "too few items to tell", with the reason: no 95 % interval holds there without assuming how
    the errors are distributed. The percentile intervals cannot reach beyond the most extreme resample (at 3
    items they exclude 1 whenever the three items agree); a test free of assumptions cannot reach 95 % (5
    items all on one side: the sign test's p = 0.0625); and the t forms that assume normality judge a true
    ratio of 1 "as the paper says" far too often on skewed errors (the paired t-interval ~17 %, the delta
    method's on the log ratio ~8–10 %, at 3 and 5 items). The unexpected groups above the bound get no
    interval below 6 items either.

    Above :data:`BOOTSTRAP_UNITS` pairs, random blocks of pairs are resampled (the same interval for
    independent items, at a bounded cost).

    **Best and worst** (one rule): on the subset with the most points (mean ``n_points``, normally ``all``),
    pairs are ranked by failure rate first (the fraction of their detector's items with no successful row),
    then by mean δθ over the items that every pair of the same failure rate scored. The best is the lowest
    mean among the pairs that failed least; the worst the highest mean among those that failed most (one that
    scored nothing is named with no mean). Failing thus ranks before any error: a pair never looks better
    because its failures were left out of its mean, and all compared means are over the same items.

    **Abnormal**: an estimator × detector × subset whose mean δθ is above :data:`EFFICIENCY_LIMIT` × its
    mean CRLB (over the scored rows with a CRLB; the projective methods of :data:`EXPECTED_ABOVE_BOUND` are
    expected there and marked so; the five largest others get a bootstrap interval), a detector whose mean
    corner residual ‖(mean du, mean dv)‖ is above :data:`BIAS_LIMIT_PX` (needs ``corners``), failed results,
    successful rows without an error against the truth. A failed row is never an error of 0: only rows with
    ``ok`` and an error count in a mean.

    Parameters
    ----------
    rows : list of dict
        Result rows as :func:`checkerpose.eval.results.read_results` returns them (``ok`` a bool, numbers
        float or None, ``estimator`` "" on a detection that gave nothing to estimate from).
    corners : dict of str to ndarray, optional
        Per-corner residuals as :func:`checkerpose.eval.results.read_corners` returns them (``detector``,
        ``du``, ``dv`` of one length N, px). Without them the bias is said to be missing.
    seed : int
        Seed of the bootstrap resampling.
    resamples : int
        Bootstrap resamples per interval (≥ 100).

    Returns
    -------
    Verdict

    Raises
    ------
    ValueError
        Rows that are not dicts with the columns above, a cell of the wrong type, a NaN, infinite or negative
        error, two rows of one (item, detector, estimator, subset), malformed corners, or too few resamples.
    """
    if isinstance(resamples, bool) or not isinstance(resamples, (int, np.integer)) or resamples < 100:
        raise ValueError(f"expected resamples to be an integer ≥ 100, found {resamples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"expected seed to be an integer, found {seed!r}")
    table = _table(rows)
    universe = _universe(table)
    claims, details, missing = [], [], []
    on_claim = table.subset == _code(table.subsets, CLAIM_SUBSET)
    absent = [m for m in METHODS if not (on_claim & (table.estimator == _code(table.estimators, m))).any()]
    if absent:
        missing.append(
            f"The paper's claim cannot be said: there are no {' or '.join(absent)} results on the 4 corners "
            f"({CLAIM_SUBSET})."
        )
    else:
        for d in range(len(table.detectors)):
            claim = _claim(table, d, universe, seed, resamples)
            if isinstance(claim, str):
                missing.append(claim)
            else:
                claims.append(claim)
                details.append(_claim_sentence(claim))
    sentences = _short_claims(claims)
    best, worst, subset, why, n_pairs = _rank(table, universe)
    only = best if worst is None else None  # the one pipeline that ran: not a "best", but its efficiency is said
    if worst is None:
        best = None
    if why:
        missing.append(why)
    elif _tie(best, worst):
        details.append(_tie_sentence(best, subset, n_pairs, short=False))
        sentences.append(_tie_sentence(best, subset, n_pairs, short=True))
    else:
        details.append(_rank_sentence(best, worst, subset))
        sentences.append(_short_rank(best, worst, subset))
    photometric_sentences, photometric_details, no_photometric = _photometric(rows, best or only, only is not None)
    sentences += photometric_sentences
    details += photometric_details
    missing += no_photometric
    n_failed, failed_items, n_failed_items, failed, failed_details, failed_short = _failures(table)
    details += failed_details
    sentences.append(failed_short)
    above, above_details, no_bound, above_short = _above_bound(table, seed, resamples)
    details += above_details
    sentences += [above_short] if above_short else []
    missing += no_bound
    biased, bias_details, no_bias, bias_short = _bias(corners, table.detectors)
    details += bias_details
    sentences += [bias_short] if bias_short else []
    missing += no_bias
    inliers, inlier_details, inlier_short = _inliers(rows)
    details += inlier_details
    sentences += [inlier_short] if inlier_short else []
    no_truth = [finding.text for finding in _no_truth(table)]
    total = len(table.ok)
    return Verdict(
        claims=tuple(claims),
        best=best,
        worst=worst,
        n_estimates=total,
        n_failed=n_failed,
        failure_rate=n_failed / total if total else 0.0,
        failed_items=failed_items,
        abnormal=tuple(above + biased + failed + inliers + _no_truth(table)),
        sentences=tuple(sentences + no_truth + missing),
        missing=tuple(missing),
        n_failed_items=n_failed_items,
        details=tuple(details + no_truth + missing),
    )


# ----------------------------------------------------------------------------------------------- figure


def _title(claims: tuple[PaperClaim, ...]) -> str:
    ratios = [c for c in claims if c.ratio is not None]
    if not ratios:
        return "projective vs perspective error on 4 corners: no ratio (a perspective mean error is 0)"
    if len(ratios) == 1:
        c = ratios[0]
        interval = f" (no interval: {c.interval_note})" if c.ratio_low is None else ""
        interval = f" (too few items for an interval: {c.n_items})" if _too_few(c) else interval
        interval = interval or f" (95 % CI {c.ratio_low:.3g}–{c.ratio_high:.3g})"
        return f"projective is {_times(c.ratio)}{interval} the perspective error on 4 corners"
    return (
        f"projective is {_span([c.ratio for c in ratios])}× the perspective error on 4 corners "
        f"({len(ratios)} detectors, 95 % CIs below)"
    )


def verdict_figure(verdict: Verdict) -> str:
    """The paper's claim as one inline SVG: per detector, the 4-corner perspective and projective mean δθ
    with their 95 % intervals, each beside its CRLB (a black bar), on a log axis; the title says the ratio.

    Returns "" when there is no claim (``verdict.claims`` empty).
    """
    from checkerpose.eval.figures import PALETTE, literal, log_scale, new_figure, svg, svg_context

    if not verdict.claims:
        return ""
    colours = {PERSPECTIVE: PALETTE[4], PROJECTIVE: PALETTE[5]}
    with svg_context():
        figure = new_figure(figsize=(2.2 + 1.6 * len(verdict.claims), 3.6))
        ax = figure.subplots()
        labels, plotted = [], []
        for x, claim in enumerate(verdict.claims):
            for offset, method in ((-0.17, PERSPECTIVE), (0.17, PROJECTIVE)):
                mean = getattr(claim, f"{method}_mean_deg")
                low, high = getattr(claim, f"{method}_low"), getattr(claim, f"{method}_high")
                crlb = getattr(claim, f"{method}_crlb_deg")
                if mean > 0:
                    error = None if low is None else [[max(mean - low, 0.0)], [max(high - mean, 0.0)]]
                    ax.errorbar(
                        [x + offset],
                        [mean],
                        yerr=error,
                        fmt="o",
                        color=colours[method],
                        capsize=4,
                        label=f"{method} mean δθ (95 % CI)" if x == 0 else None,
                    )
                    plotted += [v for v in (mean, low, high) if v]
                if crlb:
                    ax.hlines(
                        crlb,
                        x + offset - 0.13,
                        x + offset + 0.13,
                        colors=PALETTE[7],
                        linewidth=2,
                        label="CRLB (the bound)" if x == 0 and method == PERSPECTIVE else None,
                    )
                    plotted.append(crlb)
            ratio = "no ratio" if claim.ratio is None else _times(claim.ratio)
            if claim.ratio is not None:
                interval = "no CI" if claim.ratio_low is None else f"{claim.ratio_low:.3g}–{claim.ratio_high:.3g}"
                ratio += f" ({interval})"
            labels.append(literal(f"{claim.detector}\n{ratio}\n{_plural(claim.n_items, 'item')}"))
        ax.set_xticks(range(len(verdict.claims)), labels, fontsize=8)
        ax.set_xlim(-0.6, len(verdict.claims) - 0.4)
        if plotted:
            log_scale(ax, "y")
            low, high = math.log10(min(plotted) / 1.3), math.log10(max(plotted) * 1.3)
            ax.set_ylim(10 ** math.floor(low), 10 ** math.ceil(high))  # whole decades: labelled ticks at both ends
        ax.set_ylabel("mean attitude error δθ (deg, log scale)")
        ax.set_title(literal(_title(verdict.claims)), fontsize=9)
        ax.grid(axis="y", which="both", linewidth=0.3, alpha=0.5)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
        figure.tight_layout()
        return svg(figure)
