"""Benchmark: end to end — render + the three detectors + every estimator — at 1 and 2 workers.

Each row makes a fresh dataset from the ``small`` preset (640×480, 16 spp) and
scores it with every detector and estimator, through ``generate`` and ``run``
with 1 worker (this process, all cores' threads) and 2 (a warm pool of
spawned processes, one thread each), in the steady state: caches compiled and
each pool worker's scene built by a first, untimed run. It also times each detector
per image, in this process. Run with ``make bench``.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import cv2

from checkerpose.detect import DETECTORS
from checkerpose.estimate import ESTIMATORS
from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.parallel import local_pool
from checkerpose.eval.run import run

ITEMS = 24


def end_to_end(folder: Path, executor=None) -> tuple[float, float, float]:
    config = load("dataset", "small").replace_count(ITEMS)
    start = time.perf_counter()
    generate(config, folder, executor=executor)
    rendered = time.perf_counter()
    run(find_items(folder), tuple(DETECTORS), tuple(ESTIMATORS), executor=executor)
    scored = time.perf_counter()
    return rendered - start, scored - rendered, scored - start


def main() -> None:
    root = Path(tempfile.mkdtemp(prefix="checkerpose-bench-"))
    pools = {1: local_pool(1), 2: local_pool(2)}
    try:
        end_to_end(root / "warm")  # compile caches (numba, Dr.Jit) before timing
        startup = {}
        for workers, pool in pools.items():  # each worker imports, compiles and builds its scene once
            start = time.perf_counter()
            end_to_end(root / f"warm{workers}", executor=pool)
            startup[workers] = time.perf_counter() - start
        print(
            f"end to end, {ITEMS} images of the small preset, every detector × estimator × subset "
            "(steady state: warm caches, warm pools):"
        )
        print(
            "| workers × threads | render (s) | detect + estimate (s) | total (s) | images/s |\n"
            "|---|---:|---:|---:|---:|"
        )
        totals = {}
        for label, executor in (("1 × 1 (pool)", pools[1]), ("2 × 1 (pool)", pools[2]), ("1 × 2 (this process)", None)):
            render_s, score_s, total = end_to_end(root / label.split()[0] / label.split()[2], executor)
            totals[label] = total
            print(f"| {label} | {render_s:.2f} | {score_s:.2f} | {total:.2f} | {ITEMS / total:.2f} |")
        print(
            f"speed-up 1 → 2 workers (one thread each): {totals['1 × 1 (pool)'] / totals['2 × 1 (pool)']:.2f}×; "
            f"2 workers against 1 process with 2 threads: "
            f"{totals['1 × 2 (this process)'] / totals['2 × 1 (pool)']:.2f}×"
        )
        print(
            f"(the first run through a fresh pool, start-up included: {startup[1]:.1f} s with 1 worker, "
            f"{startup[2]:.1f} s with 2)"
        )

        items = find_items(root / "warm")
        images = [cv2.imread(item.image_path, cv2.IMREAD_UNCHANGED) for item in items]
        print("\ndetector time per 640×480 image (this process):")
        print("| detector | ms/image |\n|---|---:|")
        for name, detector in DETECTORS.items():
            detector(images[0], items[0].target)
            start = time.perf_counter()
            for image, item in zip(images, items):
                detector(image, item.target)
            print(f"| {name} | {1000 * (time.perf_counter() - start) / len(images):.1f} |")
    finally:
        for pool in pools.values():
            pool.shutdown()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
