"""Benchmark: the detectors' corners against the truth on renders of the shipped presets, beside their peers.

For ``small`` (640×480, 9×8 board) and ``horn1999`` (1280×1024, 8×7 board at 55–65° tilt), the first
``--count`` poses of each preset (``item_pose``, the preset's own seed) are rendered once at the
preset's own spp (16 and 121; ``--spp`` overrides) and kept in ``--cache`` (.npy, keyed by preset,
seed, item, spp and the Mitsuba version), then photographed through four sensors and stored as the
datasets store them (a 16-bit PNG's range):

* ``clean``: no noise, no blur, the preset's bits (8 and 12);
* ``preset``: the preset's own sensor (low noise, blur σ = 1 px, 8 and 12 bits);
* ``high``: high noise, blur σ = 3 px, 12 bits;
* ``blur6``: high noise, blur σ = 6 px, 12 bits (beyond what the verification accepts on most of the
  boards: a blur over 0.2 of the corner spacing is not found).

Every detector sees the same images. Ours: every registered detector, and ``classic_cornersubpix``
(``classic`` without its X-junction fit, cornerSubPix on 8 bits: what ``classic`` reported before) for
the time ratio. The peers (the optional extra ``peers``; a missing one is skipped with one line):

* libcbdetect 1.0.5 (``libCBDetect.Checkerboard``: ``find_corners``, ``find_board_from_corners``,
  ``get_board_corners``) on the float64 image in [0, 1] (the full bit depth);
* chess-corners 1.6.0 (``chess_corners.Detector`` with the ChESS strategy and its saddle-point refiner)
  on the 8-bit image (it takes nothing else).

Scoring: ours report corners in ``Target.corners()`` order, scored against the truth as reported (a
corner in a wrong slot counts at its full distance). The peers report no target order (chess-corners
no grid at all), so each true corner is given its nearest peer corner, each peer corner at most once
(mutual nearest neighbours), and counted only within :data:`MATCH_PX` of it: a peer's wrong or extra
corners are left out of its RMS, which favours the peers. A board is found when every corner is (ours:
status ``ok``). The errors are against the exact projection of the target corners (the renderer's
truth, OpenCV's convention: pixel centres at integers), independent of every detector.

Columns: boards found, corners found (matched), RMS and largest distance to the truth, the bias (mean
signed error in x and y, and its norm), and ms per image. Timing: each detector's bare call on every
image (inputs converted to a peer's format before timing), warmed up on one image, then ``--rounds``
rounds in round-robin order (bench/_timing.py); ms per image is the median round over the image count.
The verification alone (:func:`checkerpose.detect._verify.verify_corners`) is also timed on the true
corners of every render. Run with ``make bench`` (or ``python bench/bench_detect.py``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import _machine  # bench/_machine.py (the scripts run from bench/)
import cv2
import numpy as np
from _timing import MIN_ROUNDS, Contender, round_robin

from checkerpose import Target
from checkerpose.detect import DETECTORS
from checkerpose.detect._detection import as_grey8, as_grey_float
from checkerpose.detect._verify import verify_corners
from checkerpose.detect.classic import classic_cornersubpix
from checkerpose.eval.config import load
from checkerpose.eval.run import default_detectors
from checkerpose.eval.sampling import item_pose
from checkerpose.projection import project
from checkerpose.render.sensor import SensorModel

#: A peer's corner counts for a true corner only within this distance of it, px.
MATCH_PX = 1.0
#: The default cache of the renders (the repository's out/, which git ignores).
CACHE = Path(__file__).resolve().parents[1] / "out" / "bench_detect"
#: name → (noise, blur σ px, bits; None: the preset's own).
SENSORS = {
    "clean": ("none", 0.0, None),
    "preset": (None, None, None),
    "high": ("high", 3.0, 12),
    "blur6": ("high", 6.0, 12),
}


@dataclass(frozen=True)
class Item:
    """One render: its radiance (H, W), target and true corners (N, 2) px."""

    radiance: np.ndarray
    target: Target
    truth: np.ndarray


def machine() -> str:
    return _machine.machine(f"OpenCV {cv2.__version__}")


def renders(preset: str, count: int, spp: int | None, cache: Path | None) -> list[Item]:
    """The preset's first ``count`` poses, rendered at ``spp`` (default: the preset's own) or read from ``cache``."""
    import mitsuba

    config = load("dataset", preset)
    spp = spp or config.render.spp
    out, scene = [], None
    for index in range(count):
        pose = item_pose(config, index)
        truth = project(config.target.corners(), pose, config.camera)
        path = cache / f"{preset}-{config.seed}-{index}-{spp}-mitsuba{mitsuba.__version__}.npy" if cache else None
        if path is not None and path.exists():
            radiance = np.load(path)
        else:
            if scene is None:
                import dataclasses

                from checkerpose.render import CheckerScene

                scene = CheckerScene(config.camera, config.target, dataclasses.replace(config.render, spp=spp))
            radiance = scene.render(pose, seed=index)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                np.save(path, radiance)
        out.append(Item(radiance, config.target, truth))
    return out


def sensor_for(preset: str, name: str) -> SensorModel:
    """The sensor ``name`` of :data:`SENSORS` for ``preset`` (``preset``: its own)."""
    own = load("dataset", preset).sensor
    noise, blur, bits = SENSORS[name]
    if noise is None:
        return own
    return SensorModel.from_names(noise, blur or "none", bits=bits or own.bits)


def _sensor_words(sensor: SensorModel) -> str:
    noise = (
        "no noise"
        if sensor.full_well_e is None
        else f"{sensor.full_well_e:g} e⁻ full well, {sensor.read_noise_e:g} e⁻ read"
    )
    return f"{noise}, blur {sensor.blur_sigma_px:g} px, {sensor.bits} bits"


def photograph(radiance: np.ndarray, sensor: SensorModel, seed: int) -> np.ndarray:
    """The 16-bit image a dataset stores: DN · 2^(16 − bits)."""
    return (sensor.apply(radiance, seed).astype(np.uint32) << (16 - sensor.bits)).astype(np.uint16)


@dataclass(frozen=True)
class Method:
    """A detector in the table: ``prepare`` converts an image to its input (untimed), ``call`` is the bare call,
    ``corners`` turns its output into (M, 2) px points and whether they are in target order."""

    label: str
    prepare: Callable[[np.ndarray], object]
    call: Callable[[object, object], object]
    ordered: bool


def _ours(label: str, detector: Callable) -> Method:
    return Method(label, lambda image: image, detector, True)


def _libcbdetect(module) -> Method:
    def call(image: np.ndarray, target) -> np.ndarray:
        board = module.Checkerboard()
        board.show_processing = False
        height, width = image.shape
        board.array_norm_to_image(image.ravel(), height, width)
        board.find_corners()
        board.find_board_from_corners()
        n = board.rows * board.cols
        u, v = np.zeros(n), np.zeros(n)
        board.get_board_corners(u, v)
        return np.column_stack([u, v])

    return Method("libcbdetect", lambda image: as_grey_float(image), call, False)


def _chess_corners(module) -> Method:
    config = module.DetectorConfig.chess()
    chess = config.strategy.chess
    chess.refiner = module.ChessRefiner.saddle_point()
    config.strategy = module.DetectionStrategy.from_chess(chess)
    detector = module.Detector(config)

    def call(image: np.ndarray, target) -> np.ndarray:
        return np.asarray(detector.detect(image).xy, dtype=np.float64)

    return Method("chess-corners (saddle)", lambda image: as_grey8(image), call, False)


def matched_errors(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Signed errors (K, 2) px of the true corners whose nearest point is mutually nearest, within :data:`MATCH_PX`."""
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) == 0:
        return np.empty((0, 2))
    distance = np.linalg.norm(truth[:, None] - points[None], axis=2)
    nearest_point = distance.argmin(axis=1)
    nearest_truth = distance.argmin(axis=0)
    mutual = nearest_truth[nearest_point] == np.arange(len(truth))
    close = distance[np.arange(len(truth)), nearest_point] <= MATCH_PX
    keep = mutual & close
    return points[nearest_point[keep]] - truth[keep]


def score(method: Method, outputs: list, items: list[Item]) -> tuple[int, int, np.ndarray]:
    """(boards found, boards found in part, signed errors (K, 2) px of every corner found)."""
    boards = partial = 0
    errors = []
    for output, item in zip(outputs, items):
        if method.ordered:
            boards += output.status == "ok"
            partial += output.status == "partial"
            error = output.corners[output.found] - item.truth[output.found]
        else:
            error = matched_errors(output, item.truth)
            boards += len(error) == len(item.truth)
            partial += 0 < len(error) < len(item.truth)
        errors.append(error)
    return boards, partial, np.concatenate(errors)


def row(preset: str, sensor: str, label: str, found: tuple[int, int, np.ndarray], items: list[Item], ms: float) -> str:
    boards, partial, errors = found
    n = len(items[0].truth) * len(items)
    if len(errors):
        distance = np.linalg.norm(errors, axis=1)
        bias = errors.mean(axis=0)
        figures = (
            f"{np.sqrt(np.mean(distance**2)):.4f} | {distance.max():.3f} | "
            f"{bias[0]:+.4f}, {bias[1]:+.4f} | {np.linalg.norm(bias):.4f}"
        )
    else:
        figures = "– | – | – | –"
    return (
        f"| {preset} | {sensor} | {label} | {boards}/{len(items)} | {partial} | {len(errors)}/{n} | {figures} | "
        f"{ms:.1f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=6, help="poses per preset")
    parser.add_argument("--spp", type=int, default=None, help="samples per pixel (default: each preset's own)")
    parser.add_argument("--presets", nargs="+", default=["small", "horn1999"])
    parser.add_argument("--sensors", nargs="+", default=list(SENSORS), choices=list(SENSORS))
    parser.add_argument("--rounds", type=int, default=MIN_ROUNDS)
    parser.add_argument("--cache", type=Path, default=CACHE, help="keep the renders here (.npy) between runs")
    parser.add_argument("--no-cache", action="store_true", help="render afresh and keep nothing")
    args = parser.parse_args()
    methods = [
        _ours(name, detector)
        for name, detector in sorted((name, DETECTORS[name]) for name in default_detectors(["checker"]))
    ]
    methods.append(_ours("classic_cornersubpix", classic_cornersubpix))
    libcbdetect = _machine.optional_peer("libCBDetect", "libcbdetect")
    chess_corners = _machine.optional_peer("chess_corners", "chess-corners")
    if libcbdetect is not None:
        methods.append(_libcbdetect(libcbdetect))
    if chess_corners is not None:
        methods.append(_chess_corners(chess_corners))
    print(f"machine: {machine()}; {_machine.load_average()}")
    print(
        "peers: "
        + ", ".join(
            _machine.version(name) if module is not None else f"{name} skipped"
            for name, module in (("libcbdetect", libcbdetect), ("chess-corners", chess_corners))
        )
    )
    print(
        f"{args.count} poses per preset at " + (f"{args.spp} spp" if args.spp else "each preset's own spp") + "; "
        f"ms per image: median of {args.rounds} round-robin rounds; a peer's corner counts within {MATCH_PX:g} px "
        "of its nearest true corner (mutual nearest neighbours)"
    )
    for preset in args.presets:
        config = load("dataset", preset)
        print(
            f"{preset}: {args.spp or config.render.spp} spp; "
            + "; ".join(f"{name} = {_sensor_words(sensor_for(preset, name))}" for name in args.sensors)
        )
    print(
        "\n| preset | sensor | detector | boards | partial | corners | RMS (px) | max (px) | bias x, y (px) | "
        "|bias| (px) | ms / image |"
    )
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    verification, ratios = {}, []
    cache = None if args.no_cache else args.cache
    for preset in args.presets:
        items = renders(preset, args.count, args.spp, cache)
        for sensor_name in args.sensors:
            sensor = sensor_for(preset, sensor_name)
            images = [photograph(item.radiance, sensor, index) for index, item in enumerate(items)]
            verify_corners(as_grey_float(images[0]), items[0].truth, items[0].target)  # warm-up
            times = []
            for image, item in zip(images, items):
                grey = as_grey_float(image)
                start = time.perf_counter()
                verified, _ = verify_corners(grey, item.truth, item.target)
                times.append(time.perf_counter() - start)
                if sensor_name == "clean":
                    assert verified.all(), "the true corners of a clean render must verify"
            verification[(preset, sensor_name)] = 1000.0 * np.median(times)
            inputs = {method.label: [method.prepare(image) for image in images] for method in methods}

            def contender(method: Method) -> Contender:
                data = inputs[method.label]
                return Contender(
                    method.label,
                    solve_all=lambda: [method.call(x, item.target) for x, item in zip(data, items)],
                    warm_up=lambda: method.call(data[0], items[0].target),
                )

            timings = round_robin([contender(method) for method in methods], args.rounds)
            per_image = {}
            for method, timing in zip(methods, timings):
                per_image[method.label] = 1000.0 * timing.median / len(items)
                print(
                    row(
                        preset,
                        sensor_name,
                        method.label,
                        score(method, timing.output, items),
                        items,
                        per_image[method.label],
                    ),
                    flush=True,
                )
            ratios.append((preset, sensor_name, per_image["classic"] / per_image["classic_cornersubpix"]))
    print("\nclassic's time over classic_cornersubpix's (the same search with cornerSubPix on 8 bits), same rounds:")
    print("| preset | sensor | ratio |\n|---|---|---:|")
    for preset, sensor_name, ratio in ratios:
        print(f"| {preset} | {sensor_name} | {ratio:.2f} |")
    print("\nverification alone (verify_corners on the true corners, median ms per image):")
    print("| preset | " + " | ".join(args.sensors) + " |\n|---|" + "---:|" * len(args.sensors))
    for preset in args.presets:
        print(f"| {preset} | " + " | ".join(f"{verification[(preset, name)]:.1f}" for name in args.sensors) + " |")


if __name__ == "__main__":
    main()
