"""The reports' one rule for a bootstrap interval of a mean of few items: the *expanded* percentile interval.

The plain percentile interval of a bootstrap of n items is too narrow at small n: it is about as wide as
z · s/√n with the plug-in s (divisor n), where the t-interval is t_{n−1} · s/√n with s of divisor n − 1. At
8 items it flags ~11 % of no-change comparisons at 95 % and covers a ratio of means ~86 % of the time.
Hesterberg (2015, "What teachers should know about the bootstrap: resampling in the undergraduate
statistics curriculum", The American Statistician 69(4), §5.1) reads the bootstrap distribution instead at
the percentiles of the normal tail that matches √(n/(n−1)) · t_{n−1}: the interval then is as wide as the
t-interval's (5–7 % flagged, ~95 % covered at 8 items), and at hundreds of items it is the plain one.

:func:`expanded_confidence` gives the confidence level to pass to a percentile bootstrap (for example
``scipy.stats.bootstrap(..., method="percentile", confidence_level=expanded_confidence(n, 0.95))``);
:func:`expanded_percentiles` the two percentiles to read from a bootstrap distribution (``numpy.percentile``).

Below :func:`fewest_items` (6 at 95 %) neither rule decides at the stated level: the percentiles never reach
beyond the most extreme resample (at 3 items the percentile interval excludes a value whenever the three
items agree on its side), and no test that assumes nothing of the errors' distribution can: n items all on
one side have the sign test's two-sided p = 2 · 0.5ⁿ, 0.0625 at 5 items. The comparison
(:mod:`checkerpose.eval.compare`) uses the rule's t form there; the verdict (:mod:`checkerpose.eval.verdict`)
gives no interval and says so.
"""

from __future__ import annotations

import math
import operator

#: The fewest items at the reports' 95 % level (:func:`fewest_items` of 0.95): 6.
FEWEST_ITEMS = 6


def fewest_items(confidence: float) -> int:
    """The fewest items from which an interval or test at ``confidence`` can decide without assuming how the
    values are distributed: the fewest n whose sign test of n items all of one sign has the two-sided
    p = 2 · 0.5ⁿ ≤ 1 − ``confidence`` (6 at 0.95: p = 0.031; 5 items give 0.0625).

    Parameters
    ----------
    confidence : float
        The confidence level, in (0, 1).

    Returns
    -------
    int
        ⌈log₂(2 / (1 − ``confidence``))⌉, at least 2.

    Raises
    ------
    ValueError
        Where ``confidence`` is not in (0, 1).
    """
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 < confidence < 1:
        raise ValueError(f"confidence: expected a level strictly between 0 and 1 (0.95 for 95 %), found {confidence!r}")
    alpha = 1.0 - float(confidence)
    n = max(2, math.ceil(math.log2(2.0 / alpha)))
    while n > 2 and 2.0 * 0.5 ** (n - 1) <= alpha * (1 + 1e-12):  # rounding of log2 at an exact power of 2
        n -= 1
    return n


def expanded_confidence(n: int, confidence: float) -> float:
    """The confidence level whose plain percentile interval is the *expanded* percentile interval.

    Two-sided: 1 − 2 · Φ(−√(n/(n−1)) · t_{n−1, 1−α/2}) with α = 1 − ``confidence`` (Hesterberg 2015, §5.1).

    Parameters
    ----------
    n : int
        The number of items the bootstrap resamples (the sample size of the mean), at least 2.
    confidence : float
        The interval's nominal confidence level, in (0, 1) (0.95 for a 95 % interval).

    Returns
    -------
    float
        The expanded level, in [``confidence``, 1): larger than ``confidence`` at small n (≈ 0.9885 for 95 %
        at 8 items), ``confidence`` as n → ∞.

    Raises
    ------
    ValueError
        Where ``n`` is not an integer ≥ 2 or ``confidence`` is not in (0, 1).
    """
    try:
        count = None if isinstance(n, bool) else operator.index(n)
    except TypeError:
        count = None
    if count is None or count < 2:
        raise ValueError(f"n: expected an integer number of items ≥ 2 (no interval from fewer), found {n!r}")
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 < confidence < 1:
        raise ValueError(f"confidence: expected a level strictly between 0 and 1 (0.95 for 95 %), found {confidence!r}")
    from scipy import stats

    alpha = 1.0 - float(confidence)
    z = math.sqrt(count / (count - 1)) * float(stats.t.ppf(1.0 - alpha / 2.0, count - 1))
    return 1.0 - 2.0 * float(stats.norm.sf(z))


def expanded_percentiles(n: int, confidence: float) -> tuple[float, float]:
    """The lower and upper percentiles of the *expanded* percentile interval (:func:`expanded_confidence`).

    Parameters
    ----------
    n : int
        The number of items the bootstrap resamples, at least 2.
    confidence : float
        The interval's nominal confidence level, in (0, 1).

    Returns
    -------
    (float, float)
        The percentiles, in percent (0–100, as ``numpy.percentile`` takes them), symmetric about 50: read the
        interval as ``numpy.percentile(distribution, expanded_percentiles(n, confidence))``. For 95 % they
        are (2.5, 97.5) as n → ∞ and ≈ (0.574, 99.426) at 8 items.

    Raises
    ------
    ValueError
        Where ``n`` is not an integer ≥ 2 or ``confidence`` is not in (0, 1).
    """
    tail = (1.0 - expanded_confidence(n, confidence)) / 2.0 * 100.0
    return tail, 100.0 - tail
