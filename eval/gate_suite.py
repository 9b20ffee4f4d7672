"""The gate's own suite keys: the seeds the baseline's run-to-run spread is measured at, and tolerances
that are a multiple of that spread.

A suite file may add, beside the keys :func:`~checkerpose.eval.config.parse_suite` reads:

- ``spread_seeds`` (top level, an integer in [:data:`MIN_SPREAD_SEEDS`, :data:`MAX_SPREAD_SEEDS`], default
  :data:`DEFAULT_SPREAD_SEEDS`): how many seeds a new baseline is measured at (:func:`spread_seeds`);
- ``spread`` in any metric's tolerance (``[tolerances]`` or a scenario's ``tolerances``): a multiple ``k`` of
  the baseline's spread σ, added to the limit. A metric's limit is ``baseline · (1 + rtol) + atol + k · σ``;
  any of the three may be left out (0), at least one is given.

:func:`load_suite` reads a suite with these keys: it takes them off the parsed TOML and hands the rest to
:func:`~checkerpose.eval.config.parse_suite`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from checkerpose.eval.config import ConfigError, DatasetConfig, SuiteConfig, parse_dataset, parse_suite, read_toml
from checkerpose.io import is_finite_number

__all__ = [
    "DEFAULT_SPREAD_SEEDS",
    "GateKeys",
    "Tolerance",
    "load_suite",
    "reseeded",
    "split_gate_keys",
    "spread_seeds",
]

#: Seeds a baseline's spread is measured at unless the suite's ``spread_seeds`` says otherwise.
DEFAULT_SPREAD_SEEDS = 3
MIN_SPREAD_SEEDS = 3
MAX_SPREAD_SEEDS = 20


@dataclass(frozen=True)
class Tolerance:
    """How much worse than its baseline a metric may be: ``baseline · (1 + rtol) + atol + spread · σ``.

    Attributes
    ----------
    rtol, atol : float
        Relative (fraction of the baseline) and absolute (the metric's unit) terms, ≥ 0.
    spread : float
        The multiple of the baseline's run-to-run spread σ (the metric's sample standard deviation over the
        baseline's seeds), ≥ 0.
    """

    rtol: float = 0.0
    atol: float = 0.0
    spread: float = 0.0

    def margin(self, baseline: float, sigma: float | None) -> float:
        """``baseline · rtol + atol + spread · σ`` (σ None, unknown: its term is 0)."""
        spread_term = self.spread * sigma if sigma is not None else 0.0
        return baseline * self.rtol + self.atol + spread_term


@dataclass(frozen=True)
class GateKeys:
    """The gate's own keys of one suite (see the module's text).

    Attributes
    ----------
    spread_seeds : int
        Seeds a new baseline is measured at (the suite's own first).
    spread : dict of str to float
        ``[tolerances]``'s spread multiples by metric (0 where a metric gives none).
    scenario_spread : dict of str to dict of str to float
        Each scenario's ``tolerances``: the spread multiples of the metrics it names (0 where it gives none).
    """

    spread_seeds: int = DEFAULT_SPREAD_SEEDS
    spread: dict[str, float] = field(default_factory=dict)
    scenario_spread: dict[str, dict[str, float]] = field(default_factory=dict)

    def tolerances_of(self, suite: SuiteConfig, scenario: str) -> dict[str, Tolerance]:
        """``scenario``'s :class:`Tolerance` by metric: a scenario's own entry replaces the suite's whole."""
        own = self.scenario_spread.get(scenario, {})
        return {
            metric: Tolerance(rtol, atol, own[metric] if metric in own else self.spread.get(metric, 0.0))
            for metric, (rtol, atol) in suite.tolerances_of(scenario).items()
        }


def _take_spread(table: object, label: str, source: str) -> tuple[object, dict[str, float]]:
    """A tolerances table without its ``spread`` keys (rtol and atol 0 where only ``spread`` was given), and
    the multiples by metric; anything else is left for :func:`parse_suite` to judge."""
    if not isinstance(table, dict):
        return table, {}
    rest, multiples = {}, {}
    for metric, entry in table.items():
        if not isinstance(entry, dict) or "spread" not in entry:
            rest[metric] = entry
            continue
        value = entry["spread"]
        if not (is_finite_number(value) and value >= 0):
            raise ConfigError(
                f"{source}: expected {label} {metric}.spread to be a non-negative number (a multiple of the "
                f"baseline's run-to-run spread), found {value!r:.80}"
            )
        multiples[metric] = float(value)
        rest[metric] = {"rtol": 0.0, "atol": 0.0} | {k: v for k, v in entry.items() if k != "spread"}
    return rest, multiples


def split_gate_keys(raw: dict, source: str = "") -> tuple[dict, GateKeys]:
    """The parsed TOML of a suite without the gate's own keys, and those keys.

    Raises
    ------
    ConfigError
        ``spread_seeds`` not an integer in range, or a ``spread`` that is not a non-negative number; the
        message names ``source`` and the key.
    """
    raw = dict(raw)
    seeds = raw.pop("spread_seeds", DEFAULT_SPREAD_SEEDS)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not MIN_SPREAD_SEEDS <= seeds <= MAX_SPREAD_SEEDS:
        raise ConfigError(
            f"{source}: expected spread_seeds to be an integer in [{MIN_SPREAD_SEEDS}, {MAX_SPREAD_SEEDS}] (the "
            f"seeds a baseline's run-to-run spread is measured at), found {seeds!r:.80}"
        )
    raw["tolerances"], spread = _take_spread(raw.get("tolerances"), "[tolerances]", source)
    if raw["tolerances"] is None:
        del raw["tolerances"]
    scenario_spread = {}
    if isinstance(raw.get("scenarios"), list):
        scenarios = []
        for entry in raw["scenarios"]:
            if isinstance(entry, dict) and "tolerances" in entry:
                label = f"[[scenarios]] {entry.get('name')} tolerances"
                tolerances, multiples = _take_spread(entry["tolerances"], label, source)
                entry = dict(entry, tolerances=tolerances)
                if isinstance(tolerances, dict):
                    scenario_spread[str(entry.get("name"))] = {m: multiples.get(m, 0.0) for m in tolerances}
            scenarios.append(entry)
        raw["scenarios"] = scenarios
    return raw, GateKeys(seeds, spread, scenario_spread)


def load_suite(name_or_path: str | Path) -> tuple[SuiteConfig, GateKeys]:
    """A suite preset (by name) or file, with the gate's own keys (:func:`split_gate_keys`).

    Raises
    ------
    ConfigNotFound, ConfigError
        As :func:`checkerpose.eval.config.load` does, and for a bad gate key.
    """
    raw, source = read_toml("suite", name_or_path)
    rest, keys = split_gate_keys(raw, source)
    path = None if source.startswith("preset ") else Path(name_or_path)
    return parse_suite(rest, source, path, default_name=Path(name_or_path).stem), keys


def spread_seeds(seed: int, count: int) -> list[int]:
    """``count`` seeds: ``seed`` itself, then ``SeedSequence([seed, k]).generate_state(1)[0]`` for k = 1, 2, …
    (32-bit, deterministic: the same suite seed gives the same seeds everywhere)."""
    derived = (int(np.random.SeedSequence([seed, k]).generate_state(1, dtype=np.uint32)[0]) for k in range(1, count))
    return [int(seed), *derived]


def reseeded(suite: SuiteConfig, k: int, count: int) -> SuiteConfig:
    """``suite`` with each of its datasets at its ``k``-th spread seed (:func:`spread_seeds`; k = 0: the suite
    as it is). Its datasets keep their other keys, so they render into cache folders of their own."""
    if k == 0:
        return suite

    def at_seed(dataset: DatasetConfig) -> DatasetConfig:
        return parse_dataset(dict(dataset.raw, seed=spread_seeds(dataset.seed, count)[k]))

    return dataclasses.replace(
        suite,
        dataset=at_seed(suite.dataset),
        scenario_datasets={name: at_seed(dataset) for name, dataset in suite.scenario_datasets.items()},
    )
