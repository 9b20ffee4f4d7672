"""Fair timing for the bench scripts: warm-up, round-robin rounds, medians (shared by the bench scripts).

Every contender is warmed up first (compilation, caches, lazy imports), then timed over the same
problems in ``rounds`` rounds of round-robin order — A, B, C, A, B, C, … — so that a slow spell of
the machine (another process, a frequency change) falls on every contender alike; each contender's
figure is the median of its rounds.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MIN_ROUNDS", "Contender", "Timing", "round_robin"]

#: Fewest rounds a median is taken over.
MIN_ROUNDS = 3


def _nothing() -> None:
    return None


@dataclass(frozen=True)
class Contender:
    """One method to time.

    Attributes
    ----------
    label : str
        Its name in the tables.
    solve_all : callable () -> object
        The timed call: solves every problem (a bare loop or one batch call) and returns the raw results,
        converted only after timing.
    warm_up : callable () -> object
        The same on a few problems, untimed, before the first round.
    prepare : callable () -> None
        Untimed, before each of its timed calls (e.g. setting a thread count).
    """

    label: str
    solve_all: Callable[[], object]
    warm_up: Callable[[], object]
    prepare: Callable[[], None] = field(default=_nothing)


@dataclass(frozen=True)
class Timing:
    """A contender's rounds.

    Attributes
    ----------
    label : str
    seconds : ndarray, shape (rounds,), s
        Wall time of each round, in round order.
    output : object
        What its last round's ``solve_all`` returned.
    """

    label: str
    seconds: np.ndarray
    output: object

    @property
    def median(self) -> float:
        """The median of the rounds, s."""
        return float(np.median(self.seconds))


def round_robin(
    contenders: Sequence[Contender], rounds: int, clock: Callable[[], float] = time.perf_counter
) -> list[Timing]:
    """Warm every contender up, then time ``rounds`` rounds in round-robin order.

    Parameters
    ----------
    contenders : sequence of Contender
        At least one, with distinct labels.
    rounds : int
        At least :data:`MIN_ROUNDS`.
    clock : callable () -> float, s
        The timer (a monotonic clock).

    Returns
    -------
    list of Timing
        One per contender, in the contenders' order.
    """
    if rounds < MIN_ROUNDS:
        raise ValueError(f"expected at least {MIN_ROUNDS} rounds for a median, found {rounds}")
    labels = [contender.label for contender in contenders]
    if not labels or len(set(labels)) != len(labels):
        raise ValueError(f"expected at least one contender and distinct labels, found {labels}")
    for contender in contenders:
        contender.prepare()
        contender.warm_up()
    seconds = np.empty((len(contenders), rounds))
    outputs: list[object] = [None] * len(contenders)
    for round_index in range(rounds):
        for index, contender in enumerate(contenders):
            contender.prepare()
            start = clock()
            outputs[index] = contender.solve_all()
            seconds[index, round_index] = clock() - start
    return [Timing(label, seconds[index], outputs[index]) for index, label in enumerate(labels)]
