"""First call of each estimator in a fresh environment: a new process with an empty numba cache.

Each entry point runs once in its own interpreter with ``NUMBA_CACHE_DIR`` set to a new empty folder,
so it compiles every kernel it needs (what a user pays after a plain ``pip install .``; ``make install``
compiles them at install, after which a first call takes ~0.1 s). Run with ``make bench`` (or
``python bench/bench_first_call.py``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

from _machine import load_average, machine

ENTRY_POINTS = ("perspective", "projective", "church", "perspective_batch", "projective_batch")

_ONE_CALL = """
import time, numpy as np
from checkerpose.eval.config import load
from checkerpose.projection import project
from checkerpose.estimate import ESTIMATORS, perspective_batch, projective_batch
scenario = load("montecarlo", "horn1999")
obj = np.column_stack([scenario.object_points, np.zeros(len(scenario.object_points))])
img = project(obj, scenario.pose, scenario.camera)
name = {name!r}
start = time.perf_counter()
batches = {{"perspective_batch": perspective_batch, "projective_batch": projective_batch}}
if name in batches:
    batches[name](obj, img[None], scenario.camera)
elif name == "church":
    ESTIMATORS[name](obj[:3], img[:3], scenario.camera)
else:
    ESTIMATORS[name](obj, img, scenario.camera)
print(time.perf_counter() - start)
"""


def first_call_seconds(name: str) -> float:
    """Seconds of ``name``'s first call in a new interpreter with an empty numba cache (imports excluded)."""
    with tempfile.TemporaryDirectory() as cache:
        result = subprocess.run(
            [sys.executable, "-c", _ONE_CALL.format(name=name)],
            env={**os.environ, "NUMBA_CACHE_DIR": cache},
            capture_output=True,
            text=True,
            check=True,
        )
    return float(result.stdout.strip().splitlines()[-1])


def main() -> None:
    print(f"machine: {machine()}; {load_average()}")
    print("| entry point | first call, empty numba cache (s) |")
    print("|---|---:|")
    for name in ENTRY_POINTS:
        print(f"| {name} | {first_call_seconds(name):.1f} |")


if __name__ == "__main__":
    main()
