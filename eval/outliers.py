"""Outlier injection: some image points moved far from where they belong, and how well an estimator found them.

Real detectors mislabel corners. :func:`inject_outliers` imitates that on a set of image points: it moves
exactly ``round(fraction · N)`` of them (rounded half up), each by a uniformly random direction and a
distance uniform in ``[min, max]`` pixels, and says which. The Monte Carlo
(:func:`checkerpose.eval.montecarlo.run_monte_carlo`) applies it to every trial's noisy image, ``run``
(:func:`checkerpose.eval.run.run`) to the detected corners of each item × detector; both then score a robust
estimator's kept points (:attr:`checkerpose.estimate.Estimate.inliers`) against the injected mask
(:func:`inlier_scores`).

:class:`OutlierSettings` is the one validated form of the settings (fraction, distance range, seed), with the
random stream of each trial or item × detector derived from the seed (:meth:`OutlierSettings.rng`), so that
results do not depend on the order or the number of workers.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_PX_RANGE",
    "RUN_MAX_FRACTION",
    "InlierScores",
    "OutlierSettings",
    "check_fraction",
    "check_leaves_inliers",
    "check_px_range",
    "check_run_fraction",
    "count_caption",
    "inject_outliers",
    "inlier_scores",
    "outlier_count",
]

#: Default distance range of a moved point, pixels (the issue's 5–50 px).
DEFAULT_PX_RANGE = (5.0, 50.0)


def _finite(value: object) -> float | None:
    """``value`` as a float when it is a finite real number (a Python or numpy number, not a bool), else None."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def check_fraction(fraction: object) -> float:
    """``fraction`` as a float in [0, 1); ValueError naming it otherwise."""
    value = _finite(fraction)
    if value is None or not 0.0 <= value < 1.0:
        raise ValueError(f"expected fraction (the share of points moved) to be a number in [0, 1), found {fraction!r}")
    return value


def check_px_range(px_range: object) -> tuple[float, float]:
    """``px_range`` as ``(min, max)`` floats with ``0 < min ≤ max``, both finite (a move of 0 px is no
    outlier); ValueError naming it otherwise."""
    try:
        low, high = px_range  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ValueError(f"expected px_range to be two numbers (min, max) in pixels, found {px_range!r}") from None
    for name, value in (("min", low), ("max", high)):
        if _finite(value) is None:
            raise ValueError(f"expected px_range's {name} to be a finite number of pixels, found {value!r}")
    low, high = float(low), float(high)
    if not 0.0 < low <= high:
        raise ValueError(f"expected px_range (min, max) with 0 < min ≤ max pixels, found ({low!r}, {high!r})")
    return low, high


def outlier_count(fraction: float, n_points: int) -> int:
    """How many of ``n_points`` :func:`inject_outliers` moves: ``round(fraction · n_points)``, half up."""
    return min(int(n_points), math.floor(check_fraction(fraction) * int(n_points) + 0.5))


def check_leaves_inliers(fraction: float, n_points: int) -> int:
    """:func:`outlier_count` of ``n_points``, refused (ValueError naming fraction) when it is every point: with
    nothing left unmoved there is no inlier to find."""
    count = outlier_count(fraction, n_points)
    if n_points and count >= n_points:
        raise ValueError(
            f"expected fraction (the share of points moved) to leave at least one of the {n_points} points "
            f"unmoved, found {fraction:g}, which moves round({fraction:g}·{n_points}) = {count} of {n_points}"
        )
    return count


#: The largest fraction a run (whose detections find a varying number of corners) takes: below it,
#: ``round(fraction · N) < N`` for every N ≥ 4, the fewest corners a pose is estimated from.
RUN_MAX_FRACTION = 0.875


def check_run_fraction(fraction: float) -> float:
    """``fraction`` for a run: in [0, :data:`RUN_MAX_FRACTION`), so that every detection of 4 or more corners
    keeps at least one unmoved (``round(0.875 · 4) = 4``); ValueError naming it otherwise."""
    value = check_fraction(fraction)
    if value >= RUN_MAX_FRACTION:
        raise ValueError(
            f"expected fraction (the share of points moved) below {RUN_MAX_FRACTION:g}, so that a detection of "
            f"4 corners (the fewest a pose takes) keeps one unmoved, found {value:g}"
        )
    return value


def count_caption(fraction: float, n_points: int) -> str:
    """``"1 of 4 points (fraction 0.25)"``: what :func:`inject_outliers` moves of ``n_points``, said plainly;
    ``"0 of 4 points (fraction 0.1: round(0.1·4) = 0, no outliers)"`` when it moves none."""
    count = outlier_count(fraction, n_points)
    if count == 0 and fraction > 0:
        return f"0 of {n_points} points (fraction {fraction:g}: round({fraction:g}·{n_points}) = 0, no outliers)"
    return f"{count} of {n_points} points (fraction {fraction:g})"


def inject_outliers(
    image_points: NDArray[np.float64],
    fraction: float,
    px_range: Sequence[float],
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Move ``round(fraction · N)`` of the image points far from where they belong.

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
        Image points, pixels; finite.
    fraction : float
        Share of the points to move, in [0, 1). The count is ``round(fraction · N)``, rounded half up.
    px_range : (float, float)
        ``(min, max)`` distance of a move, pixels, ``0 < min ≤ max``.
    rng : numpy.random.Generator
        The random stream. It draws, in this order: which points (``rng.choice(N, k, replace=False)``), the
        direction of each move (``rng.uniform(0, 2π, k)``, radians from the +u axis towards +v) and its
        distance (``rng.uniform(min, max, k)``).

    Returns
    -------
    moved : ndarray, shape (N, 2)
        A copy of ``image_points`` with the chosen points moved, pixels.
    outlier_mask : ndarray of bool, shape (N,)
        True for the moved points.

    Raises
    ------
    ValueError
        ``image_points`` not finite numbers of shape (N, 2), ``fraction`` or ``px_range`` out of range, or
        ``rng`` not a :class:`numpy.random.Generator`.
    """
    fraction = check_fraction(fraction)
    low, high = check_px_range(px_range)
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"expected rng to be a numpy.random.Generator, found {type(rng).__name__}")
    try:
        points = np.array(image_points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("expected image_points to be numbers of shape (N, 2) pixels") from None
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"expected image_points of shape (N, 2) pixels, found shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("expected image_points to be finite, found NaN or inf")
    n = len(points)
    count = outlier_count(fraction, n)
    mask = np.zeros(n, dtype=bool)
    if count == 0:
        return points, mask
    chosen = rng.choice(n, size=count, replace=False)
    direction = rng.uniform(0.0, 2.0 * math.pi, count)
    distance = rng.uniform(low, high, count)
    points[chosen] += distance[:, None] * np.column_stack([np.cos(direction), np.sin(direction)])
    mask[chosen] = True
    return points, mask


@dataclass(frozen=True)
class OutlierSettings:
    """Outlier injection as a run asks for it.

    Attributes
    ----------
    fraction : float
        Share of the points moved, in [0, 1).
    px_range : (float, float)
        Distance of a move, pixels, ``0 < min ≤ max``.
    seed : int
        Root seed (≥ 0) of every stream :meth:`rng` derives.
    """

    fraction: float
    px_range: tuple[float, float] = DEFAULT_PX_RANGE
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "fraction", check_fraction(self.fraction))
        object.__setattr__(self, "px_range", check_px_range(self.px_range))
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"expected seed to be an integer ≥ 0, found {seed!r}")
        object.__setattr__(self, "seed", int(seed))

    def rng(self, *keys: str) -> np.random.Generator:
        """The random stream named by ``keys`` (e.g. an item's name and a detector's), the same in every process:
        ``SeedSequence([seed, 1, *words])`` with ``words`` the SHA-256 of the keys (the 1 keeps it apart from
        the noise's ``SeedSequence(seed)``)."""
        digest = hashlib.sha256("\0".join(keys).encode()).digest()
        words = np.frombuffer(digest, dtype="<u4").tolist()  # little-endian: the same words on every machine
        return np.random.default_rng(np.random.SeedSequence([self.seed, 1, *words]))

    def inject(self, image_points: NDArray[np.float64], *keys: str) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """:func:`inject_outliers` on ``image_points`` with the stream :meth:`rng` ``(*keys)``."""
        return inject_outliers(image_points, self.fraction, self.px_range, self.rng(*keys))

    def to_dict(self) -> dict:
        """``{"fraction", "px_min", "px_max", "seed"}``: what provenance records."""
        return {"fraction": self.fraction, "px_min": self.px_range[0], "px_max": self.px_range[1], "seed": self.seed}


@dataclass(frozen=True)
class InlierScores:
    """An estimator's kept points against the injected outliers.

    Attributes
    ----------
    n_inliers : int
        Points kept.
    true_inliers_kept : int
        Kept points that were not moved.
    true_inliers : int
        Points not moved.
    outliers_rejected : int
        Moved points not kept.
    outliers : int
        Points moved.
    precision : float or None
        ``true_inliers_kept / n_inliers`` (None when nothing was kept).
    recall : float or None
        ``true_inliers_kept / true_inliers`` (None when every point was moved).
    """

    n_inliers: int
    true_inliers_kept: int
    true_inliers: int
    outliers_rejected: int
    outliers: int
    precision: float | None
    recall: float | None


def inlier_scores(inliers: NDArray[np.bool_], outlier_mask: NDArray[np.bool_]) -> InlierScores:
    """Score a kept-points mask ``inliers`` (N,) against the injected ``outlier_mask`` (N,)."""
    kept, moved = np.asarray(inliers, dtype=bool), np.asarray(outlier_mask, dtype=bool)
    if kept.shape != moved.shape or kept.ndim != 1:
        raise ValueError(f"expected inliers and outlier_mask of one shape (N,), found {kept.shape} and {moved.shape}")
    good = int(np.sum(kept & ~moved))
    n_kept, n_true = int(kept.sum()), int(np.sum(~moved))
    return InlierScores(
        n_inliers=n_kept,
        true_inliers_kept=good,
        true_inliers=n_true,
        outliers_rejected=int(np.sum(~kept & moved)),
        outliers=int(moved.sum()),
        precision=good / n_kept if n_kept else None,
        recall=good / n_true if n_true else None,
    )
