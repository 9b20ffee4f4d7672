"""Benchmark: end to end — render + the three detectors + every estimator — per stage, and at 1 and 2 workers.

First, where the time goes, in this process (all cores' threads), each stage warmed up and timed in
round-robin rounds (bench/_timing.py), medians:

* render: ``generate`` of the ``small`` preset (640×480, 16 spp) into a fresh folder;
* detect: each detector on every rendered image;
* estimate: each estimator on every item's true corners, on every point subset whose point count it
  accepts (``all``, ``outer4``, ``three``), as ``run`` calls it.

Then the whole run: each row makes a fresh dataset of the same preset and scores it with every detector
and estimator, through ``generate`` and ``run`` with 1 worker (this process, all cores' threads) and 2 (a
warm pool of spawned processes, one thread each), in the steady state: caches compiled and each pool
worker's scene built by a first, untimed run. Run with ``make bench``
(or ``.venv/bin/python bench/bench_e2e.py [--items N] [--rounds R]``).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import cv2
from _machine import load_average, machine, version
from _timing import MIN_ROUNDS, Contender, Timing, round_robin

from checkerpose.detect import DETECTORS
from checkerpose.estimate import ESTIMATOR_SPECS, ESTIMATORS
from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import Item, find_items
from checkerpose.eval.parallel import local_pool
from checkerpose.eval.run import methods, run
from checkerpose.subsets import SUBSETS, subset_indices

ITEMS = 24
ROUNDS = MIN_ROUNDS
#: checkerpose's own detectors for a checker and its own estimators (`run`'s defaults: the peers' are not ours).
OUR_DETECTORS, OUR_ESTIMATORS = (tuple(names) for names in methods(None, None, ["checker"]))
PRESET = "small"


def end_to_end(folder: Path, items: int, executor=None) -> tuple[float, float, float]:
    """Render ``items`` images of :data:`PRESET` into ``folder``, then score them all; (render, score, total) s."""
    config = load("dataset", PRESET).replace_count(items)
    start = time.perf_counter()
    generate(config, folder, executor=executor)
    rendered = time.perf_counter()
    run(find_items(folder), OUR_DETECTORS, OUR_ESTIMATORS, executor=executor)
    scored = time.perf_counter()
    return rendered - start, scored - rendered, scored - start


def accepted_subsets(items: list[Item], name: str) -> list[str]:
    """The point subsets (:data:`~checkerpose.subsets.SUBSETS`) of the first item's board that ``name`` accepts."""
    corners = items[0].target.corners()
    whole = [subset for subset in SUBSETS if subset != "visible"]  # the benchmark's boards are wholly in view
    return [subset for subset in whole if ESTIMATOR_SPECS[name].accepts(len(subset_indices(corners, subset)))]


def estimate_problems(items: list[Item], name: str) -> list[tuple]:
    """``(object_points, image_points, camera)`` of every item × subset estimator ``name`` accepts (true corners)."""
    problems = []
    for item in items:
        for subset in accepted_subsets(items, name):
            index = subset_indices(item.target.corners(), subset)
            problems.append((item.target.corners()[index], item.corners[index], item.camera))
    return problems


def call_all(function, problems: list[tuple]) -> int:
    """Call ``function(*problem)`` on every problem; how many it refused (a ValueError)."""
    refused = 0
    for problem in problems:
        try:
            function(*problem)
        except ValueError:
            refused += 1
    return refused


def stage_timings(root: Path, items: int, rounds: int) -> tuple[list[Timing], list[Timing], list[Timing]]:
    """Render, detect (per detector) and estimate (per estimator) timings, each over ``items`` images."""
    config = load("dataset", PRESET).replace_count(items)
    folders = iter(range(10**6))
    render = round_robin(
        [
            Contender(
                f"render ({PRESET} preset)",
                solve_all=lambda: generate(config, root / f"render{next(folders)}"),
                warm_up=lambda: generate(config.replace_count(1), root / "render-warm"),
            )
        ],
        rounds,
    )
    generate(config, root / "stages")
    dataset = find_items(root / "stages")
    images = [cv2.imread(item.image_path, cv2.IMREAD_UNCHANGED) for item in dataset]

    def detect_all(detector) -> list:
        return [detector(image, item.target) for image, item in zip(images, dataset)]

    detect = round_robin(
        [
            Contender(
                name,
                solve_all=lambda detector=detector: detect_all(detector),
                warm_up=lambda detector=detector: detector(images[0], dataset[0].target),
            )
            for name, detector in ((name, DETECTORS[name]) for name in OUR_DETECTORS)
        ],
        rounds,
    )
    problems = {name: estimate_problems(dataset, name) for name in OUR_ESTIMATORS}
    estimate = round_robin(
        [
            Contender(
                f"{name} on {', '.join(accepted_subsets(dataset, name))}",
                solve_all=lambda function=function, name=name: call_all(function, problems[name]),
                warm_up=lambda function=function, name=name: call_all(function, problems[name][:3]),
            )
            for name, function in ((name, ESTIMATORS[name]) for name in OUR_ESTIMATORS)
        ],
        rounds,
    )
    return render, detect, estimate


def stage_row(stage: str, method: str, seconds: float, images: int) -> str:
    """One table row: images/s and ms/image of ``seconds`` spent on ``images`` images (3 figures: µs show)."""
    return f"| {stage} | {method} | {images / seconds:,.1f} | {1000 * seconds / images:.3g} |"


def print_stages(render: list[Timing], detect: list[Timing], estimate: list[Timing], items: int, rounds: int) -> None:
    print(
        f"\nper stage, {items} images of the {PRESET} preset, this process, "
        f"median of {rounds} round-robin rounds after a warm-up:"
    )
    print("| stage | method | images/s | ms/image |\n|---|---|---:|---:|")
    for timing in render:
        print(stage_row("render", timing.label, timing.median, items))
    for timing in detect:
        print(stage_row("detect", timing.label, timing.median, items))
    for timing in estimate:
        refused = f" ({timing.output} calls refused)" if timing.output else ""
        print(stage_row("estimate", timing.label + refused, timing.median, items))
    detect_s = sum(timing.median for timing in detect)
    estimate_s = sum(timing.median for timing in estimate)
    print(stage_row("detect", f"all {len(detect)} detectors", detect_s, items))
    print(stage_row("estimate", f"all {len(estimate)} estimators × subsets", estimate_s, items))
    print(
        stage_row(
            "whole", "render + detect + estimate (sum of the stages)", render[0].median + detect_s + estimate_s, items
        )
    )


def print_scaling(root: Path, items: int) -> None:
    pools = {1: local_pool(1), 2: local_pool(2)}
    try:
        startup = {}
        for workers, pool in pools.items():  # each worker imports, compiles and builds its scene once
            start = time.perf_counter()
            end_to_end(root / f"warm{workers}", items, executor=pool)
            startup[workers] = time.perf_counter() - start
        print(
            f"\nend to end, {items} images of the {PRESET} preset, every detector × estimator × subset "
            "(steady state: warm caches, warm pools; one run each):"
        )
        print(
            "| workers × threads | render (s) | detect + estimate (s) | total (s) | images/s |\n"
            "|---|---:|---:|---:|---:|"
        )
        totals = {}
        for label, executor in (("1 × 1 (pool)", pools[1]), ("2 × 1 (pool)", pools[2]), ("1 × 2 (this process)", None)):
            render_s, score_s, total = end_to_end(root / label.split()[0] / label.split()[2], items, executor)
            totals[label] = total
            print(f"| {label} | {render_s:.2f} | {score_s:.2f} | {total:.2f} | {items / total:.2f} |")
        print(
            f"speed-up 1 → 2 workers (one thread each): {totals['1 × 1 (pool)'] / totals['2 × 1 (pool)']:.2f}×; "
            f"2 workers against 1 process with 2 threads: "
            f"{totals['1 × 2 (this process)'] / totals['2 × 1 (pool)']:.2f}×"
        )
        print(
            f"(the first run through a fresh pool, start-up included: {startup[1]:.1f} s with 1 worker, "
            f"{startup[2]:.1f} s with 2)"
        )
    finally:
        for pool in pools.values():
            pool.shutdown()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--items", type=int, default=ITEMS, help=f"images per run (default {ITEMS})")
    parser.add_argument("--rounds", type=int, default=ROUNDS, help=f"round-robin rounds (default {ROUNDS})")
    parser.add_argument("--no-scaling", action="store_true", help="skip the 1 → 2 worker runs")
    args = parser.parse_args(argv)
    print(f"machine: {machine(version('mitsuba'), version('opencv-contrib-python-headless'))}; {load_average()}")
    root = Path(tempfile.mkdtemp(prefix="checkerpose-bench-"))
    try:
        end_to_end(root / "warm", args.items)  # compile caches (numba, Dr.Jit) before timing
        print_stages(*stage_timings(root, args.items, args.rounds), args.items, args.rounds)
        if not args.no_scaling:
            print_scaling(root, args.items)
        print(f"\n{load_average()} at the end")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
