"""Benchmark: the renderer.

* corner-position agreement with the exact oracle against spp: cornerSubPix
  run from the true corners on the render and on the analytic image; the RMS
  of the difference is what the render adds to a detector's error;
* ms per warm 640×480 image and per 1280×1024 horn1999 image at the default spp, with the
  deterministic film (each pixel sums its own samples in float64 in sample order) against
  Mitsuba's own film (atomic scatter-adds in thread order, ~1 ulp run to run);
* the scene reused (re-posed through mi.traverse) against reloaded per image;
* the crop window on against off;
* how the time grows with pixels × spp (whole frames), for the pinhole and through a lens (OpenCV's
  k1 k2 p1 p2 k3 model: every sample undistorted by Newton's method in the sensor), and the ratio.

Run with ``make bench`` (or ``.venv/bin/python bench/bench_render.py``).
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from checkerpose import Camera, Pose, Target
from checkerpose.eval.config import load
from checkerpose.projection import project
from checkerpose.render import CheckerScene, RenderSettings
from checkerpose.render.oracle import oracle_image

VGA = Camera(800.0, 800.0, 319.5, 239.5, 640, 480)
VGA_TARGET = Target(9, 8, 20.0, 20.0)
VGA_POSE = Pose.from_rvec([0.5, 0.2, 0.1], [3.0, -2.0, 700.0])

#: Issue 10: the deterministic film may cost at most this much CPU time over Mitsuba's own film, %.
DETERMINISM_TARGET_PERCENT = 15.0
#: Issue 11: a distorted camera may cost at most this many times the pinhole's CPU time.
DISTORTION_TARGET_RATIO = 1.5
#: The lens of the distorted column (OpenCV's order; ~25 px at the corners of a 640 × 480, f = 800 px image).
BENCH_DISTORTION = (-0.28, 0.09, 0.0012, -0.0008, -0.015)


def mitsuba_film_render(scene: CheckerScene, pose: Pose, seed: int) -> np.ndarray:
    """The crop window rendered by ``mi.render`` (Mitsuba's atomic film): the renderer before issue 8."""
    scene._pose_scene(pose)
    return scene._mitsuba_film(seed)


def per_image(scene: CheckerScene, pose: Pose, repeats: int = 5, film: str = "deterministic") -> tuple[float, float]:
    """Mean (wall, CPU) ms per warm image; ``film="mitsuba"`` times Mitsuba's own film instead.

    The CPU time (all threads of this process) is the steadier figure on a shared machine.
    """
    render = scene.render if film == "deterministic" else lambda p, seed: mitsuba_film_render(scene, p, seed)
    render(pose, seed=0)  # warm: kernels compiled, film allocated
    start, start_cpu = time.perf_counter(), time.process_time()
    for k in range(repeats):
        render(pose, seed=k + 1)
    return 1000.0 * (time.perf_counter() - start) / repeats, 1000.0 * (time.process_time() - start_cpu) / repeats


def per_image_ms(scene: CheckerScene, pose: Pose, repeats: int = 5) -> float:
    """Mean wall-clock ms per warm image."""
    return per_image(scene, pose, repeats)[0]


def determinism_verdict(costs_percent: list[float], target_percent: float = DETERMINISM_TARGET_PERCENT) -> str:
    """One line: the deterministic film's worst CPU cost against Mitsuba's film, and whether it meets the target.

    Parameters
    ----------
    costs_percent : list of float, %
        The cost of each image size (``100 (deterministic / mitsuba − 1)``); at least one.
    target_percent : float, %
        The most it may cost.
    """
    worst = max(costs_percent)
    verdict = "within" if worst < target_percent else "OVER"
    return f"determinism cost target < {target_percent:.0f} % (CPU): measured {worst:+.0f} % at worst, {verdict} target"


def distortion_verdict(ratios: list[float], target: float = DISTORTION_TARGET_RATIO) -> str:
    """One line: the distorted camera's worst CPU time over the pinhole's, and whether it meets the target."""
    worst = max(ratios)
    verdict = "within" if worst < target else "OVER"
    return f"distortion cost target < {target:.1f}× the pinhole (CPU): measured {worst:.2f}× at worst, {verdict} target"


def corner_agreement(spp: int, poses: list[Pose], sampler: str, film: str = "deterministic") -> float:
    """RMS over corners and poses of |cornerSubPix(render) − cornerSubPix(oracle)|, px."""
    scene = CheckerScene(VGA, VGA_TARGET, RenderSettings(spp=spp, sampler=sampler))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-5)
    differences = []
    for k, pose in enumerate(poses):
        truth = project(VGA_TARGET.corners(), pose, VGA).astype(np.float32).reshape(-1, 1, 2)
        if film == "deterministic":
            rendered = scene.render(pose, seed=k).astype(np.float32)
        else:
            rendered = np.full((VGA.height, VGA.width), np.float32(0.2), dtype=np.float32)
            x, y, w, h = scene.window(pose)
            rendered[y : y + h, x : x + w] = mitsuba_film_render(scene, pose, k)
        exact = oracle_image(VGA, VGA_TARGET, pose, 0.05, 0.85, 0.2, scene.texels_per_square).astype(np.float32)
        a = cv2.cornerSubPix(rendered, truth.copy(), (5, 5), (-1, -1), criteria)
        b = cv2.cornerSubPix(exact, truth.copy(), (5, 5), (-1, -1), criteria)
        differences.append(np.linalg.norm((a - b).reshape(-1, 2), axis=1))
    return float(np.sqrt(np.mean(np.concatenate(differences) ** 2)))


def whole_frames() -> None:
    """The whole-frame table: ms per image against pixels × spp, the pinhole and through BENCH_DISTORTION.

    Run alone with ``.venv/bin/python -c "import sys; sys.path.insert(0, 'bench'); import bench_render as b;
    b.whole_frames()"``.
    """
    print(
        "\nwhole frames (crop off) against pixels × spp, pinhole and distorted (best of 3 interleaved rounds;"
        " wall / CPU ms):"
    )
    print(
        "| size | spp | pinhole | M samples/s | distorted | distorted / pinhole (CPU) |\n|---|---:|---:|---:|---:|---:|"
    )
    ratios = []
    for width, height in ((320, 240), (640, 480), (1280, 960)):
        camera = Camera(800.0 * width / 640, 800.0 * width / 640, (width - 1) / 2, (height - 1) / 2, width, height)
        lens = replace(camera, distortion=BENCH_DISTORTION)
        for spp in (4, 16, 64):
            settings = RenderSettings(spp=spp, crop=False)
            pinhole, distorted = CheckerScene(camera, VGA_TARGET, settings), CheckerScene(lens, VGA_TARGET, settings)
            rounds = [(per_image(pinhole, VGA_POSE, 3), per_image(distorted, VGA_POSE, 3)) for _ in range(3)]
            plain = [min(r[0][i] for r in rounds) for i in (0, 1)]
            bent = [min(r[1][i] for r in rounds) for i in (0, 1)]
            ratios.append(bent[1] / plain[1])
            print(
                f"| {width}×{height} | {spp} | {plain[0]:.0f} / {plain[1]:.0f} | "
                f"{width * height * spp / plain[0] / 1000:.1f} | {bent[0]:.0f} / {bent[1]:.0f} | {ratios[-1]:.2f}× |"
            )
    print(distortion_verdict(ratios))


def main() -> None:
    import drjit as dr

    print(f"Dr.Jit threads: {dr.thread_count()}, LLVM {'.'.join(map(str, dr.detail.llvm_version()))}")
    rng = np.random.default_rng(0)
    poses = [
        Pose.from_rvec(rng.normal(scale=0.3, size=3), [rng.uniform(-20, 20), rng.uniform(-20, 20), 700.0])
        for _ in range(6)
    ]
    print("\ncorner position, render vs exact oracle (cornerSubPix from the truth, 6 poses, 640×480):")
    print("| spp | stratified (px) | multijitter (px) |\n|---:|---:|---:|")
    for spp in (4, 16, 64, 100, 121, 256):
        print(
            f"| {spp} | {corner_agreement(spp, poses, 'stratified'):.4f} | "
            f"{corner_agreement(spp, poses, 'multijitter'):.4f} |"
        )

    default = RenderSettings()
    vga = CheckerScene(VGA, VGA_TARGET, default)
    horn = load("montecarlo", "horn1999")
    horn_scene = CheckerScene(horn.camera, horn.board, default)
    print(
        f"\nmultijitter {default.spp} spp, deterministic film vs Mitsuba's atomic film: "
        f"{corner_agreement(default.spp, poses, 'multijitter'):.4f} px vs "
        f"{corner_agreement(default.spp, poses, 'multijitter', film='mitsuba'):.4f} px"
    )
    print(
        f"\nper image at the default {default.spp} spp (warm, crop window on; best of 3 interleaved rounds;"
        " wall / CPU ms):"
    )
    print("| image | deterministic film | Mitsuba's film | cost (CPU) |\n|---|---:|---:|---:|")
    costs = []
    for name, scene, pose in (
        ("640×480, 9×8 board at 700 mm", vga, VGA_POSE),
        ("1280×1024 horn1999 (60° tilt, 1600 mm)", horn_scene, horn.pose),
    ):
        rounds = [(per_image(scene, pose), per_image(scene, pose, film="mitsuba")) for _ in range(3)]
        new = [min(r[0][i] for r in rounds) for i in (0, 1)]
        old = [min(r[1][i] for r in rounds) for i in (0, 1)]
        costs.append(100 * (new[1] / old[1] - 1))
        print(f"| {name} | {new[0]:.0f} / {new[1]:.0f} | {old[0]:.0f} / {old[1]:.0f} | {costs[-1]:+.0f} % |")
    print(determinism_verdict(costs))

    start = time.perf_counter()
    for k in range(3):
        CheckerScene(VGA, VGA_TARGET, default).render(VGA_POSE, seed=k)
    reloaded = 1000.0 * (time.perf_counter() - start) / 3
    print(f"\nscene reused: {per_image_ms(vga, VGA_POSE):.0f} ms/image; reloaded per image: {reloaded:.0f} ms/image")

    full = CheckerScene(VGA, VGA_TARGET, RenderSettings(crop=False))
    horn_full = CheckerScene(horn.camera, horn.board, RenderSettings(crop=False))
    print("\ncrop window on vs off (default spp):")
    print("| image | crop on (ms) | crop off (ms) |\n|---|---:|---:|")
    print(f"| 640×480 | {per_image_ms(vga, VGA_POSE):.0f} | {per_image_ms(full, VGA_POSE):.0f} |")
    print(
        f"| 1280×1024 horn1999 | {per_image_ms(horn_scene, horn.pose):.0f} | {per_image_ms(horn_full, horn.pose):.0f} |"
    )

    whole_frames()


if __name__ == "__main__":
    main()
