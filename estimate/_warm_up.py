"""Compile every estimator kernel once, so later processes load them from numba's cache.

``python -m checkerpose.estimate._warm_up`` calls each estimator with a compiled kernel on a small
exact problem. The kernels are ``cache=True``: numba writes the machine code beside the imported
sources (``__pycache__``, or the directory ``NUMBA_CACHE_DIR`` names), keyed by the source file's
content, the numba version, the CPU and the signature, so a fresh process then loads each kernel in
milliseconds instead of compiling it for seconds. A source edit invalidates the entry; numba
recompiles on the next call.

Two routes run it: the Makefile after ``pip install -e`` (the caches land in the checkout), and
``setup.py``'s ``build_py`` while a wheel is built (``pip wheel``, ``pip install .``): there the
caches land in the build tree and ship in the wheel. It imports only :mod:`checkerpose.estimate`
(numpy, scipy, numba): no OpenCV, Mitsuba or the evaluation stage.

:func:`cached_kernels` finds the kernels in the package's modules rather than by name, so a kernel
added later is listed; :func:`main` names any the warm-up leaves uncompiled, :func:`kernel_report`
says per kernel what was compiled, loaded from the cache, and where its cache index is.
"""

from __future__ import annotations

import contextlib
import dis
import importlib
import os
import pkgutil
import sys
import time
from types import CodeType, FunctionType, ModuleType

import numpy as np
from numba.core.caching import NullCache
from numba.core.dispatcher import Dispatcher

import checkerpose.estimate
from checkerpose import Camera, Pose
from checkerpose.estimate.batch import perspective_batch, projective_batch
from checkerpose.estimate.church import church, church4, leg_lengths_batch
from checkerpose.estimate.perspective import perspective
from checkerpose.estimate.projective import projective
from checkerpose.estimate.ransac import ransac
from checkerpose.projection import project
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["cached_kernels", "kernel_report", "main", "warm_up"]


def warm_up() -> None:
    """Call every estimator that runs a compiled kernel once (single and batched forms).

    The problem: a 3 × 3 grid (40 mm pitch) seen from 600 mm, tilted 0.3 rad, by a 640 × 480
    camera (f = 800 px) — N = 9 for the general solvers, its four corners (three of them) for the
    square-system start and Church's methods, two trials for the batches and for Church's vectorised
    leg lengths (:func:`~checkerpose.estimate.church.leg_lengths_batch`, public, no estimator calls it).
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
    ransac(grid, image, camera)  # random draws (N > 6) …
    ransac(grid[corners], image[corners], camera)  # … and every triple (N ≤ 6)
    church4(grid[corners], image[corners], camera)
    trials = np.stack([image, image])
    perspective_batch(grid, trials, camera)
    projective_batch(grid, trials, camera)
    rays = np.column_stack([camera.normalise(image[corners[:3]]), np.ones(3)])  # towards three image points
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    leg_lengths_batch(np.stack([rays, rays]), np.column_stack([grid[corners[:3]], np.zeros(3)]))


def cached_kernels() -> dict[str, Dispatcher]:
    """Every ``cache=True`` numba kernel defined in a module of :mod:`checkerpose.estimate`.

    Returns
    -------
    dict
        ``"module.qualname"`` → its dispatcher, each module of the package imported; a kernel that
        a module re-exports is listed once, under the module that defines it. ``inline="always"``
        helpers (compiled into their callers, never cached on their own) are not listed.
    """
    kernels: dict[str, Dispatcher] = {}
    for module_info in pkgutil.iter_modules(checkerpose.estimate.__path__, f"{checkerpose.estimate.__name__}."):
        module = importlib.import_module(module_info.name)
        for value in vars(module).values():
            if isinstance(value, Dispatcher) and not isinstance(value._cache, NullCache):
                kernels.setdefault(f"{value.py_func.__module__}.{value.py_func.__qualname__}", value)
    return kernels


def _loaded(function: FunctionType) -> list[object]:
    """What ``function``'s code (nested functions' too) loads: its globals by name, ``module.attribute``
    (a module global, then one attribute), its closure cells."""
    values = []
    for cell in function.__closure__ or ():
        with contextlib.suppress(ValueError):  # an empty cell
            values.append(cell.cell_contents)
    codes = [function.__code__]
    while codes:
        code = codes.pop()
        codes += [constant for constant in code.co_consts if isinstance(constant, CodeType)]
        module = None
        for instruction in dis.get_instructions(code):
            if module is not None and instruction.opname in ("LOAD_ATTR", "LOAD_METHOD"):
                values.append(getattr(module, instruction.argval, None))
            module = None
            if instruction.opname == "LOAD_GLOBAL":
                values.append(value := function.__globals__.get(instruction.argval))
                module = value if isinstance(value, ModuleType) else None
    return values


def _callees(kernel: Dispatcher, kernels: dict[int, str]) -> list[str]:
    """The kernels of ``kernels`` (``id`` → name) that ``kernel``'s code calls, through ``inline`` helpers too.

    Read from the code (:func:`_loaded`), not from numba: a kernel another one calls is compiled into
    its caller and, in a process that loaded its caller from the cache, has no signature of its own.
    """
    found, seen, pending = set(), {id(kernel)}, [kernel]
    while pending:
        for value in _loaded(pending.pop().py_func):
            if isinstance(value, Dispatcher) and id(value) not in seen:
                seen.add(id(value))
                pending.append(value)
                if id(value) in kernels:
                    found.add(kernels[id(value)])
    return sorted(found)


def kernel_report() -> dict[str, dict[str, object]]:
    """What this process compiled and loaded of each kernel of :func:`cached_kernels`, and its cache index.

    Returns
    -------
    dict
        ``"module.qualname"`` → ``{"signatures": compiled or loaded in this process, "misses": compiled
        here (numba's cache misses), "hits": loaded from the cache, "index": the path of its cache index
        (``.nbi``) where one exists, else None, "calls": the kernels its code calls}``. A kernel another
        one calls is loaded within its caller's cached code: it has an index but no signature of its
        own in a process that compiled nothing.
    """
    report = {}
    kernels = cached_kernels()
    names = {id(kernel): name for name, kernel in kernels.items()}
    for name, kernel in kernels.items():
        index = getattr(getattr(kernel._cache, "_cache_file", None), "_index_path", "")  # numba's, not public
        report[name] = {
            "signatures": len(kernel.signatures),
            "misses": sum(kernel.stats.cache_misses.values()),
            "hits": sum(kernel.stats.cache_hits.values()),
            "index": index if index and os.path.exists(index) else None,
            "calls": _callees(kernel, names),
        }
    return report


def main() -> int:
    """Run :func:`warm_up` and say in a line what was compiled, loaded and cached where (a second line names
    any kernel left to compile on first use).

    Returns
    -------
    int
        0: the exit status. A kernel neither compiled nor cached is named, not an error: it compiles
        on its first call, as without a warm-up.
    """
    start = time.perf_counter()
    warm_up()
    report = kernel_report()
    folders = sorted({os.path.dirname(entry["index"]) for entry in report.values() if entry["index"]})
    print(
        f"checkerpose: numba kernels warmed up in {time.perf_counter() - start:.1f} s: "
        f"{sum(entry['misses'] for entry in report.values())} compiled, "
        f"{sum(entry['hits'] for entry in report.values())} loaded from the cache, "
        f"{sum(bool(entry['index']) for entry in report.values())} of {len(report)} cached in {', '.join(folders)}"
    )
    if left := sorted(name for name, entry in report.items() if not entry["index"]):
        print(f"checkerpose: not compiled by the warm-up (they compile on first use): {', '.join(left)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
