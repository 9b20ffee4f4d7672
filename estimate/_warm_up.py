"""Compile every estimator kernel once, so later processes load them from numba's cache.

``python -m checkerpose.estimate._warm_up`` (the Makefile's install step runs it) calls each
estimator with a compiled kernel on a small exact problem. The kernels are ``cache=True``: numba
writes the machine code beside the installed sources (``__pycache__``, or the directory
``NUMBA_CACHE_DIR`` names), keyed by the source file, so a fresh process then loads each kernel in
milliseconds instead of compiling it for seconds. A source edit invalidates the entry; numba
recompiles on the next call.
"""

from __future__ import annotations

import numpy as np

from checkerpose import Camera, Pose
from checkerpose.estimate.batch import perspective_batch, projective_batch
from checkerpose.estimate.church import church, church4
from checkerpose.estimate.perspective import perspective
from checkerpose.estimate.projective import projective
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["warm_up"]


def warm_up() -> None:
    """Call every estimator that runs a compiled kernel once (single and batched forms).

    The problem: a 3 × 3 grid (40 mm pitch) seen from 600 mm, tilted 0.3 rad, by a 640 × 480
    camera (f = 800 px) — N = 9 for the general solvers, its four corners (three of them) for the
    square-system start and Church's methods, two trials for the batches.
    """
    camera = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, width=640, height=480)
    pose = Pose(matrix_from_rotation_vector(np.array([0.3, -0.2, 0.1])), np.array([10.0, -5.0, 600.0]))
    grid = np.array([[x, y] for y in (-40.0, 0.0, 40.0) for x in (-40.0, 0.0, 40.0)])
    image = project(grid, pose, camera)
    corners = [0, 2, 6, 8]  # the grid's four corners: no three on a line
    for subset in (slice(None), corners):
        perspective(grid[subset], image[subset], camera)
        projective(grid[subset], image[subset], camera)
    church(grid[corners[:3]], image[corners[:3]], camera)
    church4(grid[corners], image[corners], camera)
    trials = np.stack([image, image])
    perspective_batch(grid, trials, camera)
    projective_batch(grid, trials, camera)


if __name__ == "__main__":
    warm_up()
