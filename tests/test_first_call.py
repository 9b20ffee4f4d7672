"""The first call in a fresh environment compiles only what it runs, once, and a cached kernel is not recompiled.

Each process here starts with its own numba cache directory (``NUMBA_CACHE_DIR``), as a fresh
install does. What is compiled is read from numba's dispatchers (their signatures and cache
statistics), not timed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

# A fresh process: one `perspective` call on an exact 3 × 3 grid seen from 600 mm, then, per kernel of
# checkerpose.estimate._kernels that holds compiled code, its signature count and numba's cache misses /
# hits (a miss compiles, a hit loads from the cache directory).
_FIRST_CALL = """
import json
import numpy as np
from checkerpose import Camera, Pose
from checkerpose.estimate import _kernels, perspective
from checkerpose.projection import project
camera = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)
pose = Pose(np.eye(3), np.array([10.0, -5.0, 600.0]))
grid = np.array([[x, y] for y in (-40.0, 0.0, 40.0) for x in (-40.0, 0.0, 40.0)])
assert perspective(grid, project(grid, pose, camera), camera)
kernels = {name: kernel for name, kernel in vars(_kernels).items() if hasattr(kernel, "signatures")}
print(json.dumps({
    name: [len(kernel.signatures), sum(kernel.stats.cache_misses.values()), sum(kernel.stats.cache_hits.values())]
    for name, kernel in kernels.items() if kernel.signatures
}))
"""

#: What a single `perspective` call runs (estimate/_kernels.py): the projective start (the partitioned
#: least squares of N > 4 points), Levenberg–Marquardt, and the check of the candidates.
PERSPECTIVE_ENTRY_KERNELS = {"projective_kernel", "perspective_kernel", "check_candidates_kernel"}
#: Kernels a single `perspective` call must not compile: the batches' parallel loops and Church's method.
NOT_PERSPECTIVE = {
    "projective_batch_kernel",
    "perspective_batch_kernel",
    "p3p_leg_lengths_kernel",
    "p3p_leg_lengths_batch_kernel",
}


def _first_call(cache_dir) -> dict[str, list[int]]:
    environment = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    done = subprocess.run(
        [sys.executable, "-c", _FIRST_CALL], env=environment, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_perspective_compiles_only_its_kernels_once_and_then_loads_them_from_the_cache(tmp_path):
    fresh = _first_call(tmp_path)
    assert PERSPECTIVE_ENTRY_KERNELS <= fresh.keys()
    assert not NOT_PERSPECTIVE & fresh.keys(), "a single call compiled a batch or Church kernel"
    for name in PERSPECTIVE_ENTRY_KERNELS:
        signatures, misses, hits = fresh[name]
        assert (signatures, misses, hits) == (1, 1, 0), f"{name}: one signature compiled, nothing cached yet"
    again = _first_call(tmp_path)  # a second fresh process, the same cache directory: an installed environment
    for name in PERSPECTIVE_ENTRY_KERNELS:
        signatures, misses, hits = again[name]
        assert (signatures, misses, hits) == (1, 0, 1), f"{name}: loaded from the cache, not recompiled"
