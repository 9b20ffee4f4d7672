"""Benchmark: the photometric bound's image Jacobian, by the exact oracle and by Mitsuba's differentiable rendering.

The items: the ``small`` dataset preset's item 0 (640 × 480, f = 800 px, a 9 × 8 board of 20 mm squares, its
drawn pose: ~680 mm, ~24° tilt; its render radiances and its sensor, noise "low", PSF σ = 1 px, 8 bits), and with
``--horn`` the horn1999 Monte Carlo preset's board and pose (1280 × 1024, 8 × 7 squares of 28 mm, 60° tilt,
1600 mm; its ``[images]`` sensor). Per item and method, on the bound's own window (the board plus the PSF's
margin):

* the oracle Jacobian of the six pose parameters (:func:`checkerpose.render.image_jacobian.oracle_jacobian`:
  central differences of the exact coverage oracle, 12 oracle images; numba, one thread);
* Mitsuba's forward-mode Jacobian (:func:`checkerpose.render.ad_jacobian.mitsuba_jacobian`, ``direct_projective``)
  at each ``--spp``: one primal render and one forward pass per parameter (Dr.Jit's LLVM backend, all its threads);
* the bound end to end (:func:`checkerpose.eval.photometric.photometric_bound`, the oracle's derivatives: the
  Jacobian, the sensor's linear response with the PSF, the noise, the inverse, the expected mean errors), and the
  bound from a given Jacobian alone (:func:`~checkerpose.eval.photometric.bound_from_jacobian`).

Columns: the median wall time of ``--rounds`` runs after a warm-up (numba's compilation, Dr.Jit's kernels; Mitsuba
``--mitsuba-rounds``, default 1: a run takes minutes) — one method per subprocess, so each one's peak resident
memory (``getrusage`` max RSS, which sees Dr.Jit's buffers that ``tracemalloc`` does not) is its own, printed with
the process's RSS before the work (imports and the model); the methods therefore run one after another, not in
round-robin rounds: the load average is printed before and after —
and the accuracy against the oracle (the reference: exact up to the central differences' ~1e-9): the relative
Frobenius error of J over all six parameters, and the relative error of the bound's mean attitude error δθ and of
its mean translation error. Mitsuba's error is Monte Carlo noise (it falls like 1/√spp), its cost grows like spp.

horn1999's pose (the board centred on the principal point, cx = 639.5) puts the board's middle vertical edge exactly
on a pixel boundary, where the image has two one-sided derivatives: the oracle's central difference takes their
mean (half of the edge's derivative in each of the two columns), Mitsuba's splat puts most of it on one side. That,
not noise, is most of Mitsuba's J error there (~5 %, the same at every spp; ~3 % at 64 spp without those two
columns), and the bound's δθ differs by ~0.5 %.

Run: ``.venv/bin/python bench/bench_photometric.py --horn`` (defaults ``--spp 64 256 --rounds 3 --mitsuba-rounds
1``; without ``--horn`` the small item alone).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _machine  # bench/_machine.py (the scripts run from bench/)
import numpy as np

#: Mitsuba's samples per pixel of the warm-up run (compiles the kernels; its cost does not depend on spp).
WARM_UP_SPP = 4


def _item(name: str):
    """(model, sensor) of the named item: "small" (the dataset preset's item 0) or "horn1999"."""
    from checkerpose.eval.config import load
    from checkerpose.eval.sampling import item_pose
    from checkerpose.render.image_jacobian import ImageModel

    if name == "small":
        config = load("dataset", "small")
        pose = item_pose(config, 0)
        return ImageModel.from_settings(config.camera, config.target, pose, config.render), config.sensor
    scenario = load("montecarlo", "horn1999")
    from checkerpose.render.scene import RenderSettings

    model = ImageModel.from_settings(scenario.camera, scenario.board, scenario.pose, RenderSettings())
    return model, scenario.images.sensor()


def _max_rss_mib() -> float:
    """This process's peak resident memory so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _worker(item: str, method: str, spp: int, rounds: int, out: Path) -> None:
    """Time one method on one item in this process; write its Jacobian (.npz) and print its figures (JSON)."""
    from checkerpose.eval.photometric import _margin_px, bound_from_jacobian, photometric_bound
    from checkerpose.render.ad_jacobian import mitsuba_jacobian
    from checkerpose.render.image_jacobian import oracle_jacobian

    model, sensor = _item(item)
    window = model.window(_margin_px(sensor))
    before = _max_rss_mib()
    if method == "oracle":
        run = lambda: oracle_jacobian(model, window=window)  # noqa: E731
        warm_up = run
    elif method == "mitsuba":
        run = lambda: mitsuba_jacobian(model, window=window, spp=spp, seed=0)  # noqa: E731
        warm_up = lambda: mitsuba_jacobian(model, window=window, spp=WARM_UP_SPP, seed=1)  # noqa: E731
    else:  # the bound end to end, with the oracle's derivatives
        run = lambda: photometric_bound(model, sensor=sensor, derivatives="oracle")  # noqa: E731
        warm_up = run
    warm_up()
    seconds = []
    for _ in range(rounds):
        start = time.perf_counter()
        result = run()
        seconds.append(time.perf_counter() - start)
    figures = {"seconds": seconds, "rss_before_mib": before, "max_rss_mib": _max_rss_mib(), "window": list(window)}
    if method == "bound":
        figures["mean_attitude_error_deg"] = result.mean_attitude_error_deg
    else:
        start = time.perf_counter()
        bound = bound_from_jacobian(result, sensor, model.camera, model.target, model.pose, model.occluder)
        figures["bound_from_jacobian_s"] = time.perf_counter() - start
        figures["mean_attitude_error_deg"] = bound.mean_attitude_error_deg
        figures["mean_translation_error_mm"] = bound.mean_translation_error_mm
        np.savez(out, jacobian=result.jacobian, mean=result.mean)
    print(json.dumps(figures))


def _run_worker(item: str, method: str, spp: int, rounds: int, folder: Path) -> tuple[dict, Path]:
    """:func:`_worker` in a fresh process: (its figures, its Jacobian's file)."""
    out = folder / f"{item}-{method}-{spp}.npz"
    command = [sys.executable, __file__, "--worker", item, method, str(spp), str(rounds), str(out)]
    done = subprocess.run(command, capture_output=True, text=True, check=False, env=dict(os.environ))
    if done.returncode != 0:
        raise RuntimeError(f"the {method} worker failed on {item}:\n{done.stderr[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1]), out


def _table(item: str, rows: list[dict]) -> list[str]:
    lines = [
        f"{'method':<16} {'median s':>9} {'spread':>7} {'RSS before':>11} {'peak RSS':>9} "
        f"{'J rel err':>10} {'δθ rel err':>11} {'δt rel err':>11} {'δθ deg':>10}"
    ]
    for row in rows:
        seconds = np.array(row["seconds"])
        median = float(np.median(seconds))
        spread = (seconds.max() - seconds.min()) / median if len(seconds) > 1 else float("nan")
        lines.append(
            f"{row['label']:<16} {median:9.2f} {spread:7.2f} {row['rss_before_mib']:8.0f} MiB "
            f"{row['max_rss_mib']:5.0f} MiB {row.get('j_error', float('nan')):10.2e} "
            f"{row.get('theta_error', float('nan')):11.2e} {row.get('t_error', float('nan')):11.2e} "
            f"{row['mean_attitude_error_deg']:10.3e}"
        )
    return [f"item {item}, window {rows[0]['window']} (x, y, w, h)", *lines]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spp", type=int, nargs="+", default=[64, 256], help="Mitsuba's samples per pixel")
    parser.add_argument("--rounds", type=int, default=3, help="timed runs per method (median)")
    parser.add_argument("--mitsuba-rounds", type=int, default=1, help="timed runs of Mitsuba (minutes each)")
    parser.add_argument("--horn", action="store_true", help="also the horn1999 item (1280 × 1024)")
    parser.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        item, method, spp, rounds, out = args.worker
        _worker(item, method, int(spp), int(rounds), Path(out))
        return
    import drjit
    import mitsuba

    print(
        f"machine: {_machine.machine(f'mitsuba {mitsuba.__version__}', f'drjit {drjit.__version__}')}; "
        f"{_machine.load_average()}; Dr.Jit threads {drjit.thread_count()}"
    )
    with tempfile.TemporaryDirectory() as folder:
        for item in ["small", "horn1999"] if args.horn else ["small"]:
            rows = []
            oracle, oracle_file = _run_worker(item, "oracle", 0, args.rounds, Path(folder))
            reference = np.load(oracle_file)["jacobian"]
            rows.append({"label": "oracle J", **oracle, "j_error": 0.0, "theta_error": 0.0, "t_error": 0.0})
            bound, _ = _run_worker(item, "bound", 0, args.rounds, Path(folder))
            rows.append({"label": "bound (oracle)", **bound})
            for spp in args.spp:
                figures, path = _run_worker(item, "mitsuba", spp, args.mitsuba_rounds, Path(folder))
                jacobian = np.load(path)["jacobian"]
                figures["j_error"] = float(np.linalg.norm(jacobian - reference) / np.linalg.norm(reference))
                figures["theta_error"] = figures["mean_attitude_error_deg"] / oracle["mean_attitude_error_deg"] - 1
                figures["t_error"] = figures["mean_translation_error_mm"] / oracle["mean_translation_error_mm"] - 1
                rows.append({"label": f"mitsuba J {spp} spp", **figures})
            print("\n".join(_table(item, rows)))
            print(
                f"bound_from_jacobian alone: {oracle['bound_from_jacobian_s']:.2f} s; Mitsuba's time per pass "
                + ", ".join(
                    f"{spp} spp {np.median(row['seconds']) / 7:.1f} s"
                    for spp, row in zip(args.spp, rows[2:], strict=True)
                )
                + " (7 passes: the mean and six derivatives)"
            )
    print(f"{_machine.load_average()} at the end")


if __name__ == "__main__":
    main()
