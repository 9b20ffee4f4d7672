"""A baseline run against a candidate run: each metric's change with its bootstrap confidence interval.

:func:`compare_results` compares two sets of result rows (:func:`checkerpose.eval.results.read_results`) per
detector × estimator × subset, metric by metric (:data:`METRICS`; lower is better for all of them):

A combination's *universe* in a run is the items its detector has any row of there (a detection that gave
nothing is a row): an item the detector never saw is not its failure, as in :mod:`checkerpose.eval.verdict`.

- **Paired** where both runs scored the same items (the usual case: one dataset, two versions of the
  code; an item is the same in both when its name is and, where the rows hold it, its true pose): the
  difference of the means over the items in both runs that the detector saw in both. Errors are compared
  over the items scored ok in *both* runs (a failed estimate has no error); the failure rate over every
  such item (an item without an ok row for the combination failed there: its detection may have given a
  detection row only).
- **Unpaired** where the runs have no item in common (different datasets): the difference of each run's
  mean over its own ok rows (errors) or its universe (failure rate), and a note saying so.

The interval comes from the bootstrap of the *items* (the experimental unit). Each of ``resamples``
resamples draws n items with replacement from the n of the universe (paired: each item bringing its
baseline and its candidate rows together; unpaired: each run's universe on its own), and a comparison's
mean on it is its mean over the drawn items it compares (Σ count·value / Σ count). For a metric over every
item these are the resamples of :func:`scipy.stats.bootstrap` with ``paired=True`` (unpaired:
``paired=False``). The interval is their *expanded* percentile interval (Hesterberg 2015,
:mod:`checkerpose.eval.bootstrap`, the reports' one rule): the percentiles at the tail that makes the
interval as wide as the t-interval's √(n/(n−1)) · t_{n−1}, so that a suite of few items is not flagged more
often than the confidence says (the plain percentile interval flags 10–15 % of no-change comparisons of 5 to
10 items at 95 %, the expanded one 5–7 %, as the t-interval does); at hundreds of items the two are the same.
Below the items a sign test needs (6 at 95 %, :func:`checkerpose.eval.bootstrap.fewest_items`, the verdict's
threshold too) an error's interval is the same rule's t form,
Δ ± √(n/(n−1)) · t_{n−1} · SE (SE: the bootstrap's), since percentiles never reach beyond the most extreme
item (at 3 items the percentile interval excludes 0 whenever all three differences have one sign: a quarter
of the comparisons without any change).
The comparisons over the same universe share the resamples, and a universe's resamples come from the seed
alone, so an interval does not depend on what else is compared. They are computed as count matrices times
value matrices: the cost grows with resamples × items, not rows (two runs of 100 000 rows, 20 combinations
of 5000 items, compare in under a second; one combination of 100 000 items in about 4 s).

A change is *significant* (``correction="none"``, the default) when

- an error's interval excludes 0; its p-value follows the same rule (the smallest 1 − confidence whose
  expanded interval excludes 0, read from the bootstrap distribution: :func:`_bootstrap_p`, or the t form's
  :func:`_t_p`), so the interval excludes 0 exactly where p ≤ 1 − ``confidence``;
- a failure rate's exact test gives p ≤ 1 − ``confidence`` (paired: McNemar's exact test, the binomial test
  of the items failing in one run only; unpaired: Fisher's exact test); a rate of few items is too coarse
  for its bootstrap interval to decide (2 items failing in the candidate only: the interval has no spread,
  McNemar's p = 0.5). The interval is still the bootstrap's.

With ``correction="holm"``, Holm's step-down over those p-values at the family-wise level 1 − ``confidence``,
rejecting only changes significant without it: Holm never flags more than the uncorrected rule. Without a
correction, of m comparisons with no real change about (1 − ``confidence``) · m are flagged by chance; the
headline says how many that is.

Degenerate comparisons give no interval and a note, never NaN and never an exception: no item with a value
in both runs, a single item, or no spread. Without spread (the same difference on every item, up to 1e-12 of
the values' largest magnitude) a difference within that rounding tolerance on every item is no change
("identical up to rounding"); a larger one is tested exactly: paired, the sign test of the items whose
difference exceeds rounding (the others are ties), so k items all of one sign have p = 2 · 0.5ᵏ, significant
at 95 % from 6 items (0.031; 5 items: 0.0625); unpaired (every value the same within each run),
p = 2 / C(n_b + n_c, n_b), the chance of so complete a separation.

:func:`comparison_section` reads the baseline file (one with no result row is a
:class:`~checkerpose.eval.report_files.ReportError`, as the candidate's would be) and returns what the report's
partial ``_comparison.html.j2`` renders: the headline sentences, a figure and the table's rows. Names in the
sentences are direction-isolated where they hold right-to-left text (:func:`checkerpose.eval.verdict.isolate`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from checkerpose.eval.bootstrap import expanded_percentiles, fewest_items
from checkerpose.eval.figures import PALETTE, literal, new_figure, svg, svg_context
from checkerpose.eval.report_files import ReportError, read_table
from checkerpose.eval.results import POSE_COLUMNS, read_results
from checkerpose.eval.verdict import isolate

__all__ = [
    "CORRECTIONS",
    "METRICS",
    "TESTS",
    "Change",
    "Comparison",
    "compare_results",
    "comparison_section",
]


@dataclass(frozen=True)
class Metric:
    """One compared metric: the result column it averages (None: the failure rate), its label and unit."""

    column: str | None
    label: str
    unit: str


#: The compared metrics, in table order. Lower is better for all of them. ``corner_rms_px`` is a detector's
#: (one value per item × detector): its changes carry estimator "" and subset "".
METRICS: dict[str, Metric] = {
    "mean_rot_err_deg": Metric("rot_err_deg", "mean δθ", "°"),
    "mean_trans_err_mm": Metric("trans_err_mm", "mean ‖Δt‖", "mm"),
    "failure_rate": Metric(None, "failure rate", ""),
    "corner_rms_px": Metric("corner_rms_px", "corner RMS", "px"),
}
#: The ways of deciding significance (module docstring).
CORRECTIONS = ("none", "holm")
#: What decides a change's significance without a correction (:attr:`Change.test`), in words.
TESTS = {
    "interval": "the bootstrap interval (p by its rule)",
    "mcnemar": "McNemar's exact test",
    "fisher": "Fisher's exact test",
    "sign": "the sign test (no spread)",
    "separation": "the exact test of a complete separation (no spread)",
}
#: Bootstrap resamples × items held in memory at once.
_BATCH_ELEMENTS = 4_000_000
#: The figure draws at most this many combinations (the largest changes).
FIGURE_ROWS = 40


@dataclass(frozen=True)
class Change:
    """One metric of one detector × estimator × subset, baseline against candidate.

    Attributes
    ----------
    detector, estimator, subset : str
        The combination ("" estimator and subset for a detector's ``corner_rms_px``).
    metric : str
        A key of :data:`METRICS`.
    baseline, candidate : float or None
        The metric over the compared items (paired: those with a value in both runs) or over each run's
        rows (unpaired); where nothing is compared, each run's own (``delta`` None); None without any.
    delta : float or None
        ``candidate − baseline`` (positive: worse).
    low, high : float or None
        The interval of ``delta`` at the comparison's confidence; None where there is none (see ``note``).
    n_baseline, n_candidate : int
        Values compared from each run (equal when paired).
    paired : int
        Items in common used for a paired interval (0: unpaired).
    significant : bool
        The change is not noise at the comparison's confidence (module docstring).
    direction : str
        ``"worse"`` or ``"better"`` for a significant change, ``"same"`` otherwise.
    p_value : float or None
        Two-sided: an error's from its bootstrap distribution by the interval rule, or without spread the
        exact sign test's; a failure rate's from its exact test (module docstring). None where there is no
        test (nothing compared, identical runs, too few resamples with a value).
    relative : float or None
        ``delta / baseline`` (None where the baseline is 0 or missing).
    note : str
        Why there is no interval ("" where there is one).
    test : str
        What gave ``p_value`` and decides ``significant`` (:data:`TESTS`), "" without a test.
    """

    detector: str
    estimator: str
    subset: str
    metric: str
    baseline: float | None
    candidate: float | None
    delta: float | None
    low: float | None
    high: float | None
    n_baseline: int
    n_candidate: int
    paired: int
    significant: bool
    direction: str
    p_value: float | None = None
    relative: float | None = None
    note: str = ""
    test: str = ""

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.detector, self.estimator, self.subset)


@dataclass(frozen=True)
class Comparison:
    """The comparison of two runs.

    Attributes
    ----------
    changes : tuple of Change
        Sorted by (detector, estimator, subset, metric order).
    only_baseline, only_candidate : tuple of (detector, estimator, subset)
        Combinations scored in one run only (not compared).
    notes : tuple of str
        Items not in common, unpaired comparisons, comparisons without an interval.
    sentences : tuple of str
        The headline in plain text.
    confidence : float
        Of every interval.
    correction : str
        How significance was decided (:data:`CORRECTIONS`).
    failures : ((int, int), (int, int))
        The baseline's and the candidate's (failed, total) estimation rows, over all their items.
    items : (int, int, int)
        Items in both runs (paired), only in the baseline, only in the candidate.
    """

    changes: tuple[Change, ...]
    only_baseline: tuple[tuple[str, str, str], ...]
    only_candidate: tuple[tuple[str, str, str], ...]
    notes: tuple[str, ...]
    sentences: tuple[str, ...]
    confidence: float = 0.95
    correction: str = "none"
    failures: tuple[tuple[int, int], tuple[int, int]] = ((0, 0), (0, 0))
    items: tuple[int, int, int] = (0, 0, 0)

    @property
    def significant(self) -> tuple[Change, ...]:
        return tuple(c for c in self.changes if c.significant)

    @property
    def tested(self) -> int:
        """Comparisons with a test (a p-value): those that could be flagged by chance."""
        return sum(1 for c in self.changes if c.p_value is not None)


# ----------------------------------------------------------------------------------------------- the runs


@dataclass
class _Run:
    items: set[str]
    detector_items: dict[str, set[str]]  # detector → the items it has any row of (a detection that gave nothing too)
    combos: dict[tuple[str, str, str], dict[str, dict]]  # (detector, estimator, subset) → item → row
    corners: dict[str, dict[str, float]]  # detector → item → corner RMS (px)
    run_ids: set[str]
    truths: dict[str, tuple[float, ...]]  # item → its true pose (where the rows hold it)


def _index(rows: list[dict]) -> _Run:
    items: set[str] = set()
    detector_items: dict[str, set[str]] = defaultdict(set)
    combos: dict[tuple[str, str, str], dict[str, dict]] = defaultdict(dict)
    corners: dict[str, dict[str, float]] = defaultdict(dict)
    run_ids: set[str] = set()
    truths: dict[str, tuple[float, ...]] = {}
    for row in rows:
        items.add(row["item"])
        detector_items[row["detector"]].add(row["item"])
        if row["item"] not in truths:
            pose = tuple(row.get(column) for column in POSE_COLUMNS["true"])
            if None not in pose:
                truths[row["item"]] = pose
        run_ids.add(str(row.get("run_id") or ""))
        if row["estimator"]:
            combos[(row["detector"], row["estimator"], row["subset"])][row["item"]] = row
        if row.get("corner_rms_px") is not None:
            corners[row["detector"]].setdefault(row["item"], float(row["corner_rms_px"]))
    return _Run(items, dict(detector_items), dict(combos), dict(corners), run_ids, truths)


def _common_items(base: _Run, cand: _Run) -> tuple[list[str], list[str]]:
    """The items of both runs that are the same item (sorted): the same name and, where both runs hold it,
    the same true pose; and the names in both runs whose true poses differ (other datasets' items)."""
    same, differ = [], []
    for item in sorted(base.items & cand.items):
        a, b = base.truths.get(item), cand.truths.get(item)
        if a is None or b is None or all(math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9) for x, y in zip(a, b)):
            same.append(item)
        else:
            differ.append(item)
    return same, differ


@dataclass
class _Samples:
    """One metric of one combination in both runs, each run's values on its resampled items (its universe).

    A universe is the items of the combination's detector (:func:`_universes`): paired, both are those in
    both runs (sorted) and the masks equal; unpaired, each is its run's. ``baseline`` and ``candidate`` hold
    the values (0 where the mask is False: not compared, e.g. an estimate not ok in both runs).
    """

    key: tuple[str, str, str]
    metric: str
    paired: bool
    universes: tuple[tuple[str, ...], tuple[str, ...]]  # the baseline's and the candidate's items
    baseline: np.ndarray
    candidate: np.ndarray
    baseline_mask: np.ndarray
    candidate_mask: np.ndarray
    own: tuple[float | None, float | None] = (None, None)  # each run's mean over all its values

    def compared(self, side: str) -> np.ndarray:
        """The values compared of ``side`` ("baseline" or "candidate")."""
        return getattr(self, side)[getattr(self, f"{side}_mask")]


def _error(row: dict | None, column: str) -> float | None:
    if row is None or not row["ok"]:
        return None
    value = row.get(column)
    return None if value is None else float(value)


def _failed(row: dict | None) -> float:
    return 0.0 if row is not None and row["ok"] else 1.0


def _vector(values: list[float | None]) -> tuple[np.ndarray, np.ndarray]:
    """Values (None: not compared) as an array (0 where None) and its mask."""
    mask = np.array([v is not None for v in values], dtype=bool)
    return np.array([0.0 if v is None else v for v in values], dtype=np.float64), mask


def _metric_values(metric: str, rows: dict[str, dict], universe: tuple[str, ...]) -> list[float | None]:
    """One run's values of ``metric`` (not ``corner_rms_px``) on the items of ``universe``."""
    column = METRICS[metric].column
    if column is None:  # the failure rate: every item the detector saw, one without an estimate failed
        return [_failed(rows.get(item)) for item in universe]
    return [_error(rows.get(item), column) for item in universe]


def _samples(key, metric, base_values, cand_values, paired: bool, universes) -> _Samples:
    baseline, baseline_mask = _vector(base_values)
    candidate, candidate_mask = _vector(cand_values)
    own = tuple(
        _finite(np.mean(v[m])) if m.any() else None for v, m in ((baseline, baseline_mask), (candidate, candidate_mask))
    )
    if paired:  # compared where both runs have a value
        baseline_mask = candidate_mask = baseline_mask & candidate_mask
        baseline, candidate = baseline * baseline_mask, candidate * candidate_mask
    return _Samples(key, metric, paired, universes, baseline, candidate, baseline_mask, candidate_mask, own)


def _universes(base: _Run, cand: _Run, common: list[str], detector: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The items a comparison of ``detector``'s results is over, in each run: those it has any row of (an item
    it never saw is not its failure); paired, those of ``common`` it has a row of in both runs."""
    seen_b, seen_c = base.detector_items.get(detector, set()), cand.detector_items.get(detector, set())
    if common:
        both = tuple(item for item in common if item in seen_b and item in seen_c)
        return both, both
    return tuple(sorted(seen_b)), tuple(sorted(seen_c))


def _all_samples(base: _Run, cand: _Run, common: list[str]) -> list[_Samples]:
    """Every comparison of the combinations and detectors of both runs: paired over ``common`` if any."""
    paired = bool(common)
    samples = []
    for key in sorted(base.combos.keys() & cand.combos.keys()):
        universes = _universes(base, cand, common, key[0])
        for metric in METRICS:
            if metric != "corner_rms_px":
                base_values = _metric_values(metric, base.combos[key], universes[0])
                cand_values = _metric_values(metric, cand.combos[key], universes[1])
                samples.append(_samples(key, metric, base_values, cand_values, paired, universes))
    for detector in sorted(base.corners.keys() & cand.corners.keys()):
        universes = _universes(base, cand, common, detector)
        base_values = [base.corners[detector].get(item) for item in universes[0]]
        cand_values = [cand.corners[detector].get(item) for item in universes[1]]
        samples.append(_samples((detector, "", ""), "corner_rms_px", base_values, cand_values, paired, universes))
    return samples


# ----------------------------------------------------------------------------------------------- statistics


def _resampled_means(values: np.ndarray, masks: np.ndarray, rng: np.random.Generator, resamples: int) -> np.ndarray:
    """The bootstrap of the items: on each resample (n items drawn with replacement from the n of the
    universe), every column's mean over its masked items.

    Parameters
    ----------
    values, masks : ndarray, shape (n, k)
        Each column's values on the universe's items (0 where masked out) and its mask (1.0 or 0.0).
    rng : numpy.random.Generator
    resamples : int

    Returns
    -------
    ndarray, shape (resamples, k)
        NaN where a resample drew none of a column's items.
    """
    n = len(values)
    out = np.empty((resamples, values.shape[1]))
    weighted = values * masks
    step = max(1, min(resamples, _BATCH_ELEMENTS // n))
    counts = np.empty((step, n))
    for start in range(0, resamples, step):
        size = min(step, resamples - start)
        for row in range(size):  # one resample's counts at a time: its n counters stay in the cache
            counts[row] = np.bincount(rng.integers(0, n, size=n), minlength=n)
        total, count = counts[:size] @ weighted, counts[:size] @ masks  # per resample: Σ count·value, Σ count
        with np.errstate(invalid="ignore", divide="ignore"):
            out[start : start + size] = np.where(count > 0, total / np.where(count > 0, count, 1.0), np.nan)
    return out


def _bootstrap_deltas(samples: list[_Samples], seed: int, resamples: int) -> np.ndarray:
    """The bootstrap distribution of every sample's delta, shape (resamples, len(samples)) (NaN where a
    resample drew none of its compared items). All are paired (each universe resampled with both runs' values)
    or all unpaired (each run's universe resampled on its own). Samples over the same universes share their
    resamples, and every universe's come from ``seed`` alone: the same n items drawn whatever else is compared."""
    out = np.empty((resamples, len(samples)))
    groups: dict[tuple, list[int]] = defaultdict(list)
    for column, s in enumerate(samples):
        groups[s.universes].append(column)
    for columns in groups.values():
        group = [samples[c] for c in columns]
        base_rng, cand_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        masks_b = np.stack([s.baseline_mask for s in group], axis=1).astype(np.float64)
        if group[0].paired:
            differences = np.stack([s.candidate - s.baseline for s in group], axis=1)
            out[:, columns] = _resampled_means(differences, masks_b, base_rng, resamples)
            continue
        masks_c = np.stack([s.candidate_mask for s in group], axis=1).astype(np.float64)
        baseline = _resampled_means(np.stack([s.baseline for s in group], axis=1), masks_b, base_rng, resamples)
        candidate = _resampled_means(np.stack([s.candidate for s in group], axis=1), masks_c, cand_rng, resamples)
        out[:, columns] = candidate - baseline
    return out


def _interval(distribution: np.ndarray, confidence: float, n: int) -> tuple[float, float, float] | None:
    """The expanded percentile interval (:func:`checkerpose.eval.bootstrap.expanded_percentiles`, ``n`` items)
    and the standard error of one bootstrap distribution; None where more than a tenth of the resamples drew
    none of the compared items."""
    finite = distribution[np.isfinite(distribution)]
    if len(finite) < 0.9 * len(distribution):
        return None
    low, high = np.percentile(finite, expanded_percentiles(n, confidence))
    return float(low), float(high), float(np.std(finite, ddof=1))


def _t_interval(delta: float, distribution: np.ndarray, confidence: float, n: int) -> tuple[float, float, float] | None:
    """The expanded interval in its t form, for fewer items than a sign test needs (:func:`_fewest_of_one_sign`):
    ``delta`` ± √(n/(n−1)) · t_{n−1} · SE, SE the bootstrap distribution's standard deviation (the t-interval
    of the mean, since the bootstrap's SE is the plug-in s/√n). The percentiles cannot give it: they never
    reach beyond the most extreme item, so at 3 items the percentile interval excludes 0 whenever all three
    differences have one sign (a quarter of the comparisons without any change). None as :func:`_interval`."""
    from scipy import stats

    finite = distribution[np.isfinite(distribution)]
    if len(finite) < 0.9 * len(distribution):
        return None
    error = float(np.std(finite, ddof=1))
    half = math.sqrt(n / (n - 1)) * float(stats.t.ppf(1 - (1 - confidence) / 2, n - 1)) * error
    return delta - half, delta + half, error


def _t_p(delta: float, error: float, n: int) -> float:
    """Two-sided p-value of :func:`_t_interval`'s rule: the smallest 1 − confidence whose interval excludes 0."""
    return _p_of_z(abs(delta) / error, n)


def _p_of_z(z: float, n: int) -> float:
    """The 1 − confidence whose expanded interval of ``n`` items reaches just to ``z`` standard errors:
    2 · T_{n−1}(−z / √(n/(n−1)))."""
    from scipy import stats

    return min(1.0, 2.0 * float(stats.t.sf(z / math.sqrt(n / (n - 1)), n - 1)))


def _zero_level(sorted_values: np.ndarray) -> float:
    """The percentile (in percent, 0–50) at which ``numpy.percentile``'s linear interpolation of the sorted
    bootstrap distribution reaches 0 from the side of 0 that holds fewer resamples: the tail an interval must
    exceed to exclude 0. Lower side: the largest q with percentile(q) ≤ 0 (0 where every resample is above
    0); upper side: 100 minus the smallest q with percentile(q) ≥ 0."""
    count = len(sorted_values)

    def level(before: int) -> float:  # the percentile where the interpolation passes 0 after ``before`` values
        if before in (0, count):
            return 100.0 * before / count
        x0, x1 = float(sorted_values[before - 1]), float(sorted_values[before])  # x0 ≤ 0 ≤ x1, x0 < x1
        return 100.0 * (before - 1 + (0.0 - x0) / (x1 - x0)) / (count - 1)

    low, high = level(int(np.sum(sorted_values <= 0))), level(int(np.sum(sorted_values < 0)))
    return min(low, 100.0 - high)


def _bootstrap_p(distribution: np.ndarray, n: int, alpha: float) -> float:
    """Two-sided p-value of a change by the interval rule: the smallest 1 − confidence whose expanded
    percentile interval (``n`` items, :func:`checkerpose.eval.bootstrap.expanded_percentiles`) excludes 0.

    The interval of level 1 − α' reads the distribution at the tail Φ(−√(n/(n−1)) · t_{n−1, 1−α'/2}); it
    excludes 0 exactly where that tail exceeds the percentile q at which the distribution's interpolation
    reaches 0 (:func:`_zero_level`). Inverting the mapping, p = 2 · T_{n−1}(−Φ⁻¹(1 − q) / √(n/(n−1))): the
    interval at ``alpha`` excludes 0 if and only if p < ``alpha`` (equality only at a tie of measure zero).

    Where no resample lies beyond 0 (q = 0) the interval excludes 0 at every level and the resamples resolve
    no p: it is then read from the distribution's normal approximation (its mean over its standard
    deviation), never above the p of a tail of one resample's spacing nor above ``alpha``.
    """
    from scipy import stats

    finite = np.sort(distribution[np.isfinite(distribution)])
    level = _zero_level(finite)
    if level > 0:
        return _p_of_z(float(stats.norm.isf(level / 100.0)), n)
    spread = float(np.std(finite, ddof=1))
    normal = _p_of_z(abs(float(np.mean(finite))) / spread, n) if spread > 0 else 0.0
    one_spacing = _p_of_z(float(stats.norm.isf(1.0 / (len(finite) - 1))), n)
    return min(normal, one_spacing, alpha)


def _failure_p(s: _Samples) -> float:
    """Two-sided exact p-value of a failure rate's change: paired, McNemar's exact test (the binomial test at
    1/2 of the items failing in the candidate only among those failing in one run only); unpaired, Fisher's
    exact test of the 2 × 2 table run × (failed, ok). 1 where no item fails in one run only (paired)."""
    from scipy import stats

    b, c = s.compared("baseline") > 0.5, s.compared("candidate") > 0.5
    if s.paired:
        worse, better = int(np.sum(c & ~b)), int(np.sum(b & ~c))
        return float(stats.binomtest(worse, worse + better, 0.5).pvalue) if worse + better else 1.0
    table = [[int(c.sum()), int((~c).sum())], [int(b.sum()), int((~b).sum())]]
    return float(stats.fisher_exact(table).pvalue)


def _signs(s: _Samples) -> tuple[int, int, int]:
    """Paired: the items whose difference candidate − baseline is above rounding (:func:`_rounding`), higher
    and lower, and those identical up to rounding: (higher, lower, tied)."""
    b, c = s.compared("baseline"), s.compared("candidate")
    difference, tolerance = c - b, _rounding(b, c)
    higher, lower = int(np.sum(difference > tolerance)), int(np.sum(difference < -tolerance))
    return higher, lower, len(difference) - higher - lower


def _no_spread_p(s: _Samples) -> float:
    """Two-sided exact p-value of a non-zero difference without spread. Paired: the sign test of the items
    whose difference is above rounding (:func:`_signs`), the binomial test at 1/2 of the higher among them
    (2 · 0.5ᵏ where all k share a sign; 1 where none is above rounding). Unpaired, every candidate value
    beyond every baseline value: the chance of so complete a separation when the runs do not differ (the
    exact Mann–Whitney test), 2 / C(n_b + n_c, n_b)."""
    from scipy import stats

    if s.paired:
        higher, lower, _ = _signs(s)
        return float(stats.binomtest(higher, higher + lower, 0.5).pvalue) if higher + lower else 1.0
    n_b, n_c = len(s.compared("baseline")), len(s.compared("candidate"))
    return min(1.0, 2.0 / math.comb(n_b + n_c, n_b))


def _within_rounding(s: _Samples) -> bool:
    """Whether a comparison without spread differs only by rounding (:func:`_rounding`): paired, every item's
    difference; unpaired, the difference of the two runs' (constant) values."""
    b, c = s.compared("baseline"), s.compared("candidate")
    if s.paired:
        higher, lower, _ = _signs(s)
        return higher + lower == 0
    return abs(float(np.mean(c)) - float(np.mean(b))) <= _rounding(b, c)


def _fewest_of_one_sign(alpha: float) -> int:
    """The fewest items all of one sign that a sign test finds significant at ``alpha`` (6 at 0.05):
    :func:`checkerpose.eval.bootstrap.fewest_items`, the threshold the verdict uses too."""
    return fewest_items(1.0 - alpha)


def _holm(p_values: list[float], alpha: float) -> list[bool]:
    """Holm's step-down: which hypotheses are rejected at family-wise level ``alpha``."""
    order = sorted(range(len(p_values)), key=lambda i: p_values[i])
    rejected = [False] * len(p_values)
    m = len(p_values)
    for rank, index in enumerate(order):
        if p_values[index] > alpha / (m - rank):
            break
        rejected[index] = True
    return rejected


def _holm_flags(changes: list[Change], alpha: float) -> list[bool]:
    """Each change's significance by Holm's step-down over every change with a p-value. Only a change
    significant without the correction can be rejected: the others enter with p = 1 (raising p-values only
    takes rejections away, so the family-wise level holds), which keeps Holm's flags a subset of the
    uncorrected ones. Since an uncorrected change is significant exactly where its p ≤ 1 − confidence
    (:func:`_bootstrap_p`), Holm over a single comparison flags what the uncorrected rule flags."""
    tested = [i for i, change in enumerate(changes) if change.p_value is not None]
    p_values = [changes[i].p_value if changes[i].significant else 1.0 for i in tested]
    flags = dict(zip(tested, _holm(p_values, alpha)))
    return [flags.get(i, False) for i in range(len(changes))]


#: The note of a comparison whose differences are all rounding (:func:`_within_rounding`).
_ROUNDED = "identical up to rounding"

#: A difference at most this fraction of the compared values' largest magnitude is rounding, not a change.
_ROUNDING = 1e-12


def _rounding(*values: np.ndarray) -> float:
    """The rounding tolerance of differences of ``values``: :data:`_ROUNDING` times their largest magnitude
    (at least the smallest normal float, so that values all 0 tolerate no difference but rounding)."""
    scale = max((float(np.max(np.abs(x))) for x in values if len(x)), default=0.0)
    return _ROUNDING * max(scale, float(np.finfo(float).tiny))


def _constant(values: np.ndarray, *scales: np.ndarray) -> bool:
    """Whether ``values`` are all the same up to rounding (:func:`_rounding` of ``scales``)."""
    return float(np.ptp(values)) <= _rounding(*scales)


def _degenerate(s: _Samples) -> tuple[str, bool] | None:
    """Why ``s`` has no interval and whether it has no spread (a non-zero difference then is tested
    exactly); None if it has one."""
    b, c = s.compared("baseline"), s.compared("candidate")
    if not len(b) or not len(c):
        reason = "no item with a value in both runs" if s.paired else "no value in one of the runs"
        return f"{reason} (none scored ok, or no ground truth)", False
    if s.paired:
        if len(b) < 2:
            return "a single item in common", False
        if _constant(c - b, b, c):
            return "the same difference on every item (no spread)", True
        return None
    if len(b) < 2 or len(c) < 2:
        return "a single value in one of the runs", False
    if _constant(b, b, c) and _constant(c, b, c):
        return "every value the same within each run (no spread)", True
    return None


def _finite(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def compare_results(
    baseline_rows: list[dict],
    candidate_rows: list[dict],
    *,
    seed: int = 0,
    resamples: int = 2000,
    confidence: float = 0.95,
    correction: str = "none",
) -> Comparison:
    """Compare two runs' result rows per detector × estimator × subset and metric (module docstring).

    Parameters
    ----------
    baseline_rows, candidate_rows : list of dict
        Rows as :func:`checkerpose.eval.results.read_results` returns them.
    seed : int
        Of the bootstrap's resamples, which the comparisons over the same items share: an interval depends
        on the seed and on its own items' values, not on what else is compared.
    resamples : int
        Bootstrap resamples (≥ 100).
    confidence : float
        Of every interval, in (0, 1).
    correction : str
        ``"none"`` (significant: the interval excludes 0) or ``"holm"`` (Holm's step-down across all
        comparisons at family-wise level 1 − ``confidence``).

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        ``resamples``, ``confidence`` or ``correction`` out of range (a programming error, not the data's).
    """
    if isinstance(resamples, bool) or not (isinstance(resamples, (int, np.integer)) and resamples >= 100):
        raise ValueError(f"resamples: expected an integer ≥ 100, found {resamples!r}")
    if not (0 < confidence < 1):
        raise ValueError(f"confidence: expected a number in (0, 1), found {confidence!r}")
    if correction not in CORRECTIONS:
        raise ValueError(f"correction: expected one of {list(CORRECTIONS)}, found {correction!r}")
    base, cand = _index(baseline_rows), _index(candidate_rows)
    common, differ = _common_items(base, cand)
    samples = _all_samples(base, cand, common)
    only_baseline = tuple(sorted(base.combos.keys() - cand.combos.keys()))
    only_candidate = tuple(sorted(cand.combos.keys() - base.combos.keys()))

    problems = [_degenerate(s) for s in samples]
    bootstrapped = [index for index, problem in enumerate(problems) if problem is None]
    intervals: dict[int, tuple[float, float, float] | None] = {}
    p_values: dict[int, float] = {}
    if bootstrapped:  # one bootstrap of the items for all: each comparison's columns of the same resamples
        distributions = _bootstrap_deltas([samples[i] for i in bootstrapped], seed, int(resamples))
        for column, index in enumerate(bootstrapped):
            s = samples[index]
            n = min(len(s.compared("baseline")), len(s.compared("candidate")))
            distribution = distributions[:, column]
            if s.metric != "failure_rate" and n < _fewest_of_one_sign(1 - confidence):
                delta = float(np.mean(s.compared("candidate")) - np.mean(s.compared("baseline")))
                intervals[index] = _t_interval(delta, distribution, confidence, n)
                if intervals[index] is not None and intervals[index][2] > 0:
                    p_values[index] = _t_p(delta, intervals[index][2], n)
                continue
            intervals[index] = _interval(distribution, confidence, n)
            if intervals[index] is not None and s.metric != "failure_rate":
                p_values[index] = _bootstrap_p(distribution, n, 1 - confidence)
    alpha = 1 - confidence
    changes = [_change(s, problems[i], intervals.get(i), p_values.get(i), alpha) for i, s in enumerate(samples)]
    if correction == "holm":
        changes = [_replace(c, significant=flag) for c, flag in zip(changes, _holm_flags(changes, alpha))]
    order = {metric: k for k, metric in enumerate(METRICS)}
    changes = sorted(
        (_replace(change, direction=_direction(change)) for change in changes),
        key=lambda c: (c.key, order[c.metric]),
    )

    notes = _item_notes(base, cand, common, differ) + _degenerate_notes(changes)
    if base.run_ids == cand.run_ids and base.run_ids != {""} and baseline_rows:
        notes.append(f"Both files are the same run (run_id {', '.join(sorted(base.run_ids))}).")
    failures = (_failure_counts(baseline_rows), _failure_counts(candidate_rows))
    items = (len(common), len(base.items) - len(common), len(cand.items) - len(common))
    comparison = Comparison(
        tuple(changes), only_baseline, only_candidate, tuple(notes), (), confidence, correction, failures, items
    )
    return _replace(comparison, sentences=tuple(_sentences(comparison)))


def _failure_counts(rows: list[dict]) -> tuple[int, int]:
    """(failed, total) of a run's estimation rows (those with an estimator)."""
    estimated = [row for row in rows if row["estimator"]]
    return sum(1 for row in estimated if not row["ok"]), len(estimated)


def _change(
    s: _Samples,
    problem: tuple[str, bool] | None,
    interval: tuple[float, float, float] | None,
    bootstrap_p: float | None,
    alpha: float,
) -> Change:
    """The :class:`Change` of one comparison, its significance without a correction: an error's where its
    interval excludes 0 (``bootstrap_p``, :func:`_bootstrap_p`, agrees) or, without spread, by an exact test
    (:func:`_no_spread_p`); a failure rate's by its exact test (:func:`_failure_p`), whatever its interval."""
    compared_b, compared_c = s.compared("baseline"), s.compared("candidate")
    b = _finite(np.mean(compared_b)) if len(compared_b) else None
    c = _finite(np.mean(compared_c)) if len(compared_c) else None
    delta = None if b is None or c is None else c - b
    if delta is None:  # nothing compared: each run's own mean, where it has one
        b, c = s.own
    failure = s.metric == "failure_rate"
    low = high = p_value = None
    note, significant = "", False
    if problem is not None:
        note, no_spread = problem
        if no_spread and delta == 0:
            note = "identical in both runs"
        elif no_spread and not failure and delta is not None and _within_rounding(s):
            note = f"{_ROUNDED} (every difference within {_ROUNDING:.0e} of the values' largest magnitude)"
        elif no_spread and delta:
            p_value = _failure_p(s) if failure else _no_spread_p(s)
            note = f"{note}; {_exact_words(s, p_value, alpha)}"
        elif failure and delta is not None:
            p_value = _failure_p(s)
    elif interval is None:
        note = "too few items compared for an interval (more than a tenth of the resamples draw none of them)"
        p_value = _failure_p(s) if failure else None
    elif interval[2] > 0:
        low, high, _ = interval
        p_value = _failure_p(s) if failure else bootstrap_p
        significant = not (low <= 0 <= high)
    else:
        note = "no spread in the bootstrap"
        p_value = _failure_p(s) if failure else None
    if failure or (problem is not None and p_value is not None):  # decided by an exact test
        significant = p_value is not None and p_value <= alpha
    if p_value is None:
        test = ""
    elif failure:
        test = "mcnemar" if s.paired else "fisher"
    elif problem is not None:
        test = "sign" if s.paired else "separation"
    else:
        test = "interval"
    return Change(
        *s.key,
        s.metric,
        b,
        c,
        delta,
        low,
        high,
        n_baseline=len(compared_b),
        n_candidate=len(compared_c),
        paired=len(compared_b) if s.paired else 0,
        significant=significant,
        direction="same",
        p_value=p_value,
        relative=delta / b if delta is not None and b else None,
        note=note,
        test=test,
    )


def _exact_words(s: _Samples, p_value: float, alpha: float) -> str:
    """The exact test of a comparison without an interval, in words (for its note)."""
    n_b, n_c = len(s.compared("baseline")), len(s.compared("candidate"))
    if s.metric == "failure_rate":
        test = "McNemar's exact test" if s.paired else "Fisher's exact test"
        return f"{test}: p = {p_value:.2g}" + ("" if p_value <= alpha else ", not significant")
    if s.paired:
        higher, lower, tied = _signs(s)
        signed = higher + lower
        if not lower or not higher:
            text = f"a sign test of {signed} items of one sign"
            formula = f"2 · 0.5^{signed} = "
        else:
            text = f"a sign test of {higher} items higher and {lower} lower"
            formula = ""
        if tied:
            text += f" ({tied} other(s) identical up to rounding)"
        text += f": p = {formula}{p_value:.2g}"
        fewest = _fewest_of_one_sign(alpha)
        if p_value > alpha:
            text += f", not significant (at {_percent(1 - alpha)} it takes {fewest} or more items of one sign)"
        return text
    text = f"an exact test of every candidate value beyond every baseline value: p = 2 / C({n_b + n_c}, {n_b})"
    return text + f" = {p_value:.2g}" + ("" if p_value <= alpha else ", not significant")


def _replace(instance, **changes):
    from dataclasses import replace

    return replace(instance, **changes)


def _direction(change: Change) -> str:
    if not change.significant or change.delta is None or change.delta == 0:
        return "same"
    return "worse" if change.delta > 0 else "better"


def _names(keys, limit: int = 3) -> str:
    shown = ", ".join(" × ".join(isolate(part) for part in key if part) for key in list(keys)[:limit])
    return shown + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def _item_notes(base: _Run, cand: _Run, common: list[str], differ: list[str]) -> list[str]:
    notes = []
    if differ:
        notes.append(
            f"{len(differ)} item name(s) in both runs have different true poses (e.g. "
            f"{isolate(repr(differ[0]))}): other datasets' items, not paired."
        )
    if not common and base.items and cand.items:
        notes.append(
            "The runs have no item in common (different datasets?): each comparison is unpaired, every run "
            "resampled on its own, so the intervals are wider than a paired comparison's would be."
        )
    elif common:
        only_b, only_c = len(base.items) - len(common), len(cand.items) - len(common)
        if only_b or only_c:
            notes.append(
                f"{only_b} item(s) only in the baseline and {only_c} only in the candidate are not compared; the "
                f"comparison is paired over the {len(common)} items in both."
            )
        for detector in sorted(base.detector_items.keys() & cand.detector_items.keys()):
            seen_b, seen_c = base.detector_items[detector], cand.detector_items[detector]
            once = sum(1 for item in common if (item in seen_b) != (item in seen_c))
            if once:
                notes.append(
                    f"{once} item(s) in both runs have rows of the detector {isolate(detector)} in one run only: not "
                    f"compared for it."
                )
    if not base.items:
        notes.append("The baseline has no result rows.")
    if not cand.items:
        notes.append("The candidate has no result rows.")
    return notes


def _degenerate_notes(changes: list[Change]) -> list[str]:
    by_reason: dict[str, list[Change]] = defaultdict(list)
    for change in changes:
        if change.note:
            by_reason[change.note].append(change)
    notes = []
    for reason, group in sorted(by_reason.items()):
        if reason == "identical in both runs":
            continue  # nothing to say beyond the zero delta
        shown = _names([(*c.key, METRICS[c.metric].label) for c in group])
        notes.append(f"No interval for {len(group)} comparison(s), {reason}: {shown}.")
    return notes


# ----------------------------------------------------------------------------------------------- words


def _percent(fraction: float) -> str:
    """0.95 as "95 %"."""
    return f"{fraction * 100:.3g} %"


def _number(value: float | None, metric: str, signed: bool = False) -> str:
    if value is None:
        return "—"
    if metric == "failure_rate":
        return f"{value * 100:+.2f} pp" if signed else f"{value * 100:.2f} %"
    return f"{value:+.4g}" if signed else f"{value:.4g}"


def _unit(metric: str) -> str:
    unit = METRICS[metric].unit
    return "" if not unit else unit if unit == "°" else f" {unit}"


def _describe(change: Change, confidence: float) -> str:
    name = " × ".join(isolate(part) for part in change.key if part)
    unit = "" if change.metric == "failure_rate" else _unit(change.metric)
    text = (
        f"{name}: {METRICS[change.metric].label} {_number(change.baseline, change.metric)}{unit} → "
        f"{_number(change.candidate, change.metric)}{unit} ({_number(change.delta, change.metric, True)}{unit}"
    )
    if change.relative is not None and change.metric != "failure_rate":
        text += f", {change.relative * 100:+.1f} %"
    if change.low is not None:
        text += (
            f"; {_percent(confidence)} CI {_number(change.low, change.metric, True)} to "
            f"{_number(change.high, change.metric, True)}{unit}"
        )
    return text + ")"


def _size(change: Change) -> float:
    """How large a change is, for ranking changes of different units: relative, a change from 0 first."""
    if change.relative is not None:
        return abs(change.relative)
    return math.inf if change.delta else 0.0


def _sentences(comparison: Comparison) -> list[str]:
    changes, confidence = comparison.changes, comparison.confidence
    combos = len({c.key for c in changes if c.estimator})
    significant = comparison.significant
    worse = [c for c in significant if c.direction == "worse"]
    better = [c for c in significant if c.direction == "better"]
    sentences = []
    if not changes:
        sentences.append("Nothing to compare: the runs share no detector × estimator × subset.")
    else:
        tested = comparison.tested
        if not tested:  # nothing could be flagged: nothing to say about chance
            chance = ""
        elif comparison.correction == "holm":
            chance = (
                f"; Holm's correction keeps the chance of any false flag among them below {_percent(1 - confidence)}"
            )
        else:
            chance = (
                f"; with no real change about {_percent(1 - confidence)} of the {tested} with a test "
                f"(≈ {(1 - confidence) * tested:.1f}) would be flagged by chance"
            )
        scope = f"{len(changes)} comparisons of {combos} detector × estimator × subset combinations"
        common, only_b, only_c = comparison.items
        partial = bool(only_b or only_c) and common > 0
        if partial:
            scope += (
                f" over the {common} items both runs scored ({only_c} only in the candidate, {only_b} only in the "
                f"baseline)"
            )
        (failed_b, total_b), (failed_c, total_c) = comparison.failures
        failures_differ = (failed_b, total_b) != (failed_c, total_c) and failed_b + failed_c > 0
        if significant:
            sentences.append(
                f"{len(significant)} significant change(s) in {scope}: {len(worse)} worse, {len(better)} "
                f"better{chance}."
            )
        elif failures_differ:
            sentences.append(
                f"No single comparison's change is significant in {scope}, with {common} paired item(s) "
                f"(no error's {_percent(confidence)} interval of candidate − baseline excludes 0, no exact test "
                f"gives p ≤ {1 - confidence:.2g}){chance}."
            )
        elif tested:
            sentences.append(
                f"No significant change in {scope} (no error's {_percent(confidence)} interval of candidate − "
                f"baseline excludes 0, no exact test gives p ≤ {1 - confidence:.2g}){chance}."
            )
        elif all(c.delta == 0 for c in changes):
            same = "identical" if not partial else "identical on the items both scored"
            sentences.append(f"No change in {scope}: the two runs' values are {same}.")
        elif all(c.delta == 0 or c.note.startswith(_ROUNDED) for c in changes):
            same = "identical" if not partial else "identical on the items both scored"
            sentences.append(f"No change in {scope}: the two runs' values are {same} up to rounding.")
        else:
            sentences.append(f"No significant change in {scope}; none has an interval or a test (see the notes).")
        if failures_differ:
            sentences.insert(
                0,
                f"The candidate failed {failed_c} of {total_c} results, the baseline {failed_b} of {total_b}.",
            )
    if worse:
        sentences.append("Largest worse: " + _describe(max(worse, key=_size), confidence) + ".")
    if better:
        sentences.append("Largest better: " + _describe(max(better, key=_size), confidence) + ".")
    for keys, where in ((comparison.only_baseline, "baseline"), (comparison.only_candidate, "candidate")):
        if keys:
            sentences.append(f"{len(keys)} combination(s) only in the {where}, not compared: {_names(keys)}.")
    return sentences


# ----------------------------------------------------------------------------------------------- the section

_SYMBOLS = {"worse": "▲", "better": "▼", "same": ""}
_COLOURS = {"worse": PALETTE[5], "better": PALETTE[4], "same": "#777777"}  # vermillion, blue, grey
_MARKERS = {"worse": "^", "better": "v", "same": "o"}


def _figure(comparison: Comparison) -> tuple[str, str]:
    """The deltas of mean δθ with their intervals as inline SVG, and a caption ("" and a reason if none)."""
    shown = [c for c in comparison.changes if c.metric == "mean_rot_err_deg" and c.delta is not None]
    if not shown:
        return "", "No mean δθ to compare in both runs."
    worse = sum(c.direction == "worse" for c in shown)
    better = sum(c.direction == "better" for c in shown)
    if worse or better:
        title = f"mean δθ: {worse} of {len(shown)} combinations significantly worse, {better} better"
    else:
        title = f"mean δθ: no significant change in {len(shown)} combinations"
    captions = []
    if len(shown) > FIGURE_ROWS:
        captions.append(f"The {FIGURE_ROWS} largest of {len(shown)} changes of mean δθ are drawn; the table has all.")
        largest = set(sorted(range(len(shown)), key=lambda i: -abs(shown[i].delta))[:FIGURE_ROWS])
        shown = [c for i, c in enumerate(shown) if i in largest]
    if any(c.low is None for c in shown):
        captions.append("A hollow marker has no interval (see the notes).")
    caption = " ".join(captions)
    shown = shown[::-1]  # the first at the top
    with svg_context():
        figure = new_figure(figsize=(7.0, 1.2 + 0.24 * len(shown)))
        ax = figure.add_subplot()
        ax.axvline(0.0, color="#000000", linewidth=0.8)
        for y, change in enumerate(shown):
            colour, marker = _COLOURS[change.direction], _MARKERS[change.direction]
            if change.low is not None:
                ax.plot([change.low, change.high], [y, y], color=colour, linewidth=1.6, solid_capstyle="butt")
            ax.plot(
                [change.delta],
                [y],
                marker=marker,
                markersize=7,
                color=colour,
                markerfacecolor=colour if change.low is not None else "white",
                linestyle="none",
            )
        ax.set_yticks(range(len(shown)))
        ax.set_yticklabels([literal(" × ".join(c.key)) for c in shown], fontsize=8)
        ax.set_ylim(-0.7, len(shown) - 0.3)
        ax.set_xlabel(f"candidate − baseline, mean δθ (°), {_percent(comparison.confidence)} interval")
        ax.set_title(literal(title), fontsize=10)
        ax.grid(axis="x", color="#dddddd", linewidth=0.6)
        handles = [
            ax.plot([], [], marker=_MARKERS[d], color=_COLOURS[d], linestyle="none", label=label)[0]
            for d, label in (("worse", "worse"), ("better", "better"), ("same", "no significant change"))
        ]
        ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        figure.tight_layout()
        return svg(figure), caption


def _cells(change: Change) -> dict:
    unit = METRICS[change.metric].unit
    ci = (
        f"[{_number(change.low, change.metric, True)}, {_number(change.high, change.metric, True)}]"
        if change.low is not None
        else "—"
    )
    n = f"{change.paired} paired" if change.paired else f"{change.n_baseline} / {change.n_candidate} unpaired"
    return {
        "key": (change.detector, change.estimator, change.subset),  # the raw names: the report's link to an item
        "detector": change.detector,
        "estimator": change.estimator or "—",
        "subset": change.subset or "—",
        "metric": METRICS[change.metric].label + (f" ({unit})" if unit else ""),
        "baseline": _number(change.baseline, change.metric),
        "candidate": _number(change.candidate, change.metric),
        "delta": _number(change.delta, change.metric, True),
        "ci": ci,
        "p": "—" if change.p_value is None else f"{change.p_value:.2g}",
        "test": TESTS.get(change.test, "no test"),
        "n": n,
        "css": change.direction if change.direction != "same" else "",
        "symbol": _SYMBOLS[change.direction],
        "note": change.note,
        "data": {
            "metric": change.metric,
            "baseline": _raw(change.baseline),
            "candidate": _raw(change.candidate),
            "delta": _raw(change.delta),
            "low": _raw(change.low),
            "high": _raw(change.high),
            "significant": "true" if change.significant else "false",
            "direction": change.direction,
            "p": _raw(change.p_value),
        },
        "sort": {  # the numbers the report's table sorting reads (a cell's data-sort)
            "baseline": _raw(change.baseline),
            "candidate": _raw(change.candidate),
            "delta": _raw(change.delta),
            "ci": _raw(change.low),
            "p": _raw(change.p_value),
            "n": str(change.n_baseline),
        },
    }


def _raw(value: float | None) -> str:
    return "" if value is None else repr(value)


def _meaning(comparison: Comparison) -> str:
    level, tested, alpha = _percent(comparison.confidence), comparison.tested, 1 - comparison.confidence
    text = (
        f"Each interval is a {level} bootstrap interval (expanded percentile) of candidate − baseline: paired "
        f"over the items both runs scored (errors over the items ok in both), unpaired where the runs share no "
        f"item. Lower is better for every metric: ▲ worse, ▼ better. "
    )
    rule = (
        f"Without a correction, an error's change is significant when its interval excludes 0; a failure rate's "
        f"when an exact test gives p ≤ {alpha:.2g} (paired: McNemar's, on the items failing in one run only; "
        f"unpaired: Fisher's), whatever its interval; and a difference without spread (the same on every item, "
        f"no interval) when a sign test does: {_fewest_of_one_sign(alpha)} or more items of one sign. "
    )
    if not tested:
        return text + rule + "No comparison here has an interval or a test, so none can be flagged."
    if comparison.correction == "holm":
        return (
            text
            + rule
            + (
                f"Here a change is significant by Holm's step-down over the p-values of all {tested} comparisons with "
                f"a test (family-wise error below {_percent(alpha)}), and only where it is without the correction: an "
                f"interval may exclude 0 without being flagged."
            )
        )
    return (
        text
        + rule
        + (
            f"With {tested} comparisons with a test and no real change, about {_percent(alpha)} of them "
            f"(≈ {alpha * tested:.1f}) would be flagged by chance: a lone small flag may be noise."
        )
    )


def comparison_section(
    baseline_path: Path | str,
    candidate_rows: list[dict],
    candidate_name: str,
    *,
    seed: int = 0,
    resamples: int = 2000,
    confidence: float = 0.95,
    correction: str = "none",
) -> dict:
    """What the partial ``_comparison.html.j2`` renders (its variable ``comparison``).

    Parameters
    ----------
    baseline_path : path
        The baseline's results file (read and checked as :func:`~checkerpose.eval.results.read_results`).
    candidate_rows : list of dict
        The report's rows.
    candidate_name : str
        How the candidate is named (its file's name).
    seed, resamples, confidence, correction
        As :func:`compare_results`.

    Returns
    -------
    dict
        ``baseline_name``, ``candidate_name``, ``sentences``, ``meaning`` (what significant means), ``figure``
        (inline SVG, "" if none), ``figure_caption``, ``rows`` (the table's: ``cells``… see :func:`_cells`;
        worse first, then better, then the rest), ``table_note`` (what those columns average where not every
        item is shared, else ""), ``notes``, ``n_significant``, ``comparison`` (the
        :class:`Comparison`).

    Raises
    ------
    checkerpose.eval.report_files.ReportError
        The baseline file is missing, not a results file, or has no result rows (the message names it).
    """
    baseline_path = Path(baseline_path)
    baseline_rows = read_table(read_results, baseline_path)
    if not baseline_rows:
        raise ReportError(f"{baseline_path}: expected result rows, found only the header")
    comparison = compare_results(
        baseline_rows, candidate_rows, seed=seed, resamples=resamples, confidence=confidence, correction=correction
    )
    figure, caption = _figure(comparison)
    order = {"worse": 0, "better": 1, "same": 2}
    never_failed = [c for c in comparison.changes if c.metric == "failure_rate" and c.baseline == c.candidate == 0]
    listed = [c for c in comparison.changes if not (c.metric == "failure_rate" and c.baseline == c.candidate == 0)]
    rows = [_cells(c) for c in sorted(listed, key=lambda c: order[c.direction])]
    notes = list(comparison.notes)
    if never_failed:  # an all-zero row is one sentence
        notes.append(
            f"No failure in either run for {len(never_failed)} combination(s): their failure rates (0 % and 0 %) "
            f"are not listed."
        )
    common, only_b, only_c = comparison.items
    table_note = (
        f"The baseline and candidate columns are the means over the {common} paired items both runs scored, not "
        f"each run's mean over all its items ({only_b} only in the baseline, {only_c} only in the candidate)."
        if common and (only_b or only_c)
        else ""
    )
    return {
        "table_note": table_note,
        "baseline_name": baseline_path.name,
        "candidate_name": str(candidate_name),
        "sentences": list(comparison.sentences),
        "meaning": _meaning(comparison),
        "figure": figure,
        "figure_caption": caption,
        "rows": rows,
        "notes": notes,
        "n_significant": len(comparison.significant),
        "confidence_label": _percent(confidence),
        "comparison": comparison,
    }
