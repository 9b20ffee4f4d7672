"""What an estimator is, beside its function: :class:`EstimatorSpec`.

An estimator states its point counts and its kind once, where it is defined,
with :func:`estimator_metadata`; the decorator stores them as attributes of
the function (``min_points``, ``exact_points``, ``planar_only``,
``several_exact_fits``, ``method``) — the same optional attributes a user's
own ``module:function`` may carry. The function checks its input against
those attributes, and :mod:`checkerpose.estimate.registry` builds every
:class:`EstimatorSpec` from them, so the counts live in one place. Its
docstring's entries for the parameters every estimator shares
(``object_points``, ``image_points``, ``camera``, ``max_rms_px``) are written
from them too (:func:`estimator_docstring`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = ["DEFAULT_MIN_POINTS", "EstimatorSpec", "estimator_docstring", "estimator_metadata", "spec_from_function"]

#: The fewest points assumed for a user's estimator that does not say (a pose has six unknowns).
DEFAULT_MIN_POINTS = 3

F = TypeVar("F", bound=Callable[..., Any])


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator and what the suite needs to know to call and score it.

    Attributes
    ----------
    name : str
        The registry key (or the ``module:function`` a user named).
    function : callable
        ``fn(object_points (N, 2|3) mm, image_points (N, 2) px, camera) -> Estimate``.
    min_points : int
        Fewest correspondences it accepts.
    exact_points : int or None
        The only count it accepts (``church`` 3, ``church4`` 4), None when any N ≥ ``min_points`` is.
    planar_only : bool
        It accepts only planar target points (z = 0).
    batched : callable or None
        Its vectorised form over B trials of one target,
        ``fn(object_points (N, 2|3), image_points (B, N, 2), camera) -> BatchEstimate``, with the
        single estimator's verdict trial by trial (:mod:`checkerpose.estimate.batch`). Both built-in
        batched forms start from the projective method, so they need N ≥ 4 even where the single
        estimator takes 3 (``perspective``).
    several_exact_fits : bool
        On a minimal set (three points) it returns several poses that fit the points exactly — P3P
        solutions — and its order among them carries no information (their RMS differ by rounding),
        rather than one pose it ranks best. ``church``, ``cv_ap3p`` and ``perspective`` (from
        Church's starts) return every solution; ``cv_sqpnp`` some, with at times a candidate that
        does not fit beside them.
    method : str
        One line: what it computes.
    """

    name: str
    function: Callable[..., Any]
    min_points: int
    exact_points: int | None
    planar_only: bool
    batched: Callable[..., Any] | None
    several_exact_fits: bool
    method: str

    def accepts(self, n_points: int) -> bool:
        """Whether the estimator takes ``n_points`` correspondences (exactly ``exact_points`` if set)."""
        if self.exact_points is not None:
            return n_points == self.exact_points
        return n_points >= self.min_points


def estimator_metadata(
    *,
    min_points: int,
    method: str,
    exact_points: int | None = None,
    planar_only: bool = True,
    several_exact_fits: bool = False,
) -> Callable[[F], F]:
    """Decorator: attach an estimator's point counts and kind to its function (see :class:`EstimatorSpec`),
    and document the shared parameters it takes from them (:func:`estimator_docstring`)."""
    if exact_points is not None and exact_points < min_points:
        raise ValueError(f"expected exact_points ≥ min_points = {min_points}, found {exact_points}")

    def attach(function: F) -> F:
        function.min_points = min_points  # type: ignore[attr-defined]
        function.exact_points = exact_points  # type: ignore[attr-defined]
        function.planar_only = planar_only  # type: ignore[attr-defined]
        function.several_exact_fits = several_exact_fits  # type: ignore[attr-defined]
        function.method = method  # type: ignore[attr-defined]
        return estimator_docstring(min_points=min_points, exact_points=exact_points, planar_only=planar_only)(function)

    return attach


def _shared_parameters(
    min_points: int, exact_points: int | None, planar_only: bool, trials: bool
) -> dict[str, list[str]]:
    """The numpydoc entries (name → lines) of the parameters every estimator takes, for these counts."""
    count = f"N = {exact_points}" if exact_points is not None else f"N ≥ {min_points}"
    points = "planar target points (z = 0)" if planar_only else "target points (planar or not)"
    points = f"The same {points} for every trial" if trials else points.capitalize()
    images = "Their images in each of B trials" if trials else "Their images"
    return {
        "object_points": ["object_points : array_like, shape (N, 2) or (N, 3)", f"    {points}, mm; {count}."],
        "image_points": [
            f"image_points : array_like, shape {'(B, N, 2)' if trials else '(N, 2)'}",
            f"    {images}, px (OpenCV convention).",
        ],
        "camera": ["camera : Camera", "    The intrinsics."],
        "max_rms_px": [
            "max_rms_px : float",
            "    A best pose whose reprojection RMS exceeds this (px) is a failure, not a success.",
        ],
    }


def _is_header(lines: list[str], index: int) -> bool:
    """Whether ``lines[index]`` is a numpydoc section title (a line of dashes under it)."""
    return (
        index + 1 < len(lines)
        and bool(lines[index].strip())
        and len(lines[index + 1].strip()) >= 3
        and set(lines[index + 1].strip()) == {"-"}
    )


def _complete_parameters(doc: str, first: list[str], last: list[str]) -> str:
    """``doc`` with the lines ``first`` at the start of its Parameters section and ``last`` at its end.

    Where it has no Parameters section, one is made before its first section (or at its end, followed by
    ``Returns: Estimate``).
    """
    lines = inspect.cleandoc(doc).splitlines()
    headers = [i for i in range(len(lines)) if _is_header(lines, i)]
    start = next((i for i in headers if lines[i].strip() == "Parameters"), None)
    if start is None:
        at = headers[0] if headers else len(lines)
        body, rest = lines[:at], lines[at:] or ["Returns", "-------", "Estimate"]
        while body and not body[-1].strip():
            body.pop()
        return "\n".join([*body, "", "Parameters", "----------", *first, *last, "", *rest])
    end = next((i for i in headers if i > start), len(lines))
    while end > start + 2 and not lines[end - 1].strip():
        end -= 1
    return "\n".join([*lines[: start + 2], *first, *lines[start + 2 : end], *last, *lines[end:]])


def estimator_docstring(
    *, min_points: int, exact_points: int | None = None, planar_only: bool = True, trials: bool = False
) -> Callable[[F], F]:
    """Decorator: the entries of the shared parameters a function takes and does not document itself —
    ``object_points``, ``image_points``, ``camera`` first and ``max_rms_px`` last — added to the Parameters
    section of its docstring (:func:`estimator_metadata` applies it).

    Parameters
    ----------
    min_points, exact_points, planar_only
        As in :func:`estimator_metadata`: the counts the entries state.
    trials : bool
        A batched estimator: ``image_points`` is (B, N, 2), B trials of one target.
    """

    def complete(function: F) -> F:
        if function.__doc__ is None:  # python -OO
            return function
        taken = inspect.signature(function).parameters
        documented = {line.split(" :")[0] for line in inspect.cleandoc(function.__doc__).splitlines()}
        entries = {
            name: lines
            for name, lines in _shared_parameters(min_points, exact_points, planar_only, trials).items()
            if name in taken and name not in documented
        }
        if entries:
            last = entries.pop("max_rms_px", [])
            function.__doc__ = _complete_parameters(
                function.__doc__, [line for e in entries.values() for line in e], last
            )
        return function

    return complete


def _attribute(function: Callable, name: str, expected: type | tuple[type, ...], default: object) -> Any:
    value = getattr(function, name, default)
    wrong_type = not isinstance(value, expected) or (isinstance(value, bool) and expected is not bool)
    if value is not default and wrong_type:
        label = getattr(function, "__qualname__", repr(function))
        kind = expected.__name__ if isinstance(expected, type) else " or ".join(t.__name__ for t in expected)
        raise ValueError(f"expected {label}.{name} to be {kind}, found {value!r}")
    return value


def spec_from_function(name: str, function: Callable, batched: Callable | None = None) -> EstimatorSpec:
    """The spec of an estimator from the attributes on its function (defaults where it has none).

    Defaults: ``min_points`` = :data:`DEFAULT_MIN_POINTS`, ``exact_points`` None,
    ``planar_only`` False (no claim), ``several_exact_fits`` False, ``method`` the first docstring line.

    Raises
    ------
    ValueError
        An attribute of the wrong type (e.g. ``min_points = "4"``) or a count below 1.
    """
    doc = (getattr(function, "__doc__", None) or "").strip()
    min_points = _attribute(function, "min_points", int, DEFAULT_MIN_POINTS)
    exact_points = _attribute(function, "exact_points", (int, type(None)), None)
    for label, count in (("min_points", min_points), ("exact_points", exact_points)):
        if count is not None and count < 1:
            raise ValueError(f"expected {name}'s {label} to be ≥ 1, found {count}")
    return EstimatorSpec(
        name=name,
        function=function,
        min_points=min_points,
        exact_points=exact_points,
        planar_only=_attribute(function, "planar_only", bool, False),
        batched=batched,
        several_exact_fits=_attribute(function, "several_exact_fits", bool, False),
        method=_attribute(function, "method", str, doc.splitlines()[0] if doc else name),
    )
