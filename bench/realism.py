"""Photographic realism on the horn1999 dataset: one picture per impairment and a pose-error sweep per key.

    cd bench && ../.venv/bin/python realism.py --count 12 --out ../out/realism --docs ../docs/realism

For every impairment of the sensor chain (lens distortion, vignetting, Bayer + demosaicing, tone curve,
JPEG, motion blur, defocus, PSF, noise) this renders the same horn1999 items with one config key changed
(:func:`checkerpose.eval.sweep.sweep`: the same poses, seeds and everything else), scores them with the
classic detector and the paper's two estimators (perspective, projective), and writes

* ``<docs>/pictures.png`` — one crop of the same item per impairment, at its strongest swept value;
* ``<docs>/<impairment>.svg`` — mean δθ (95 % interval) against the key's value, beside the CRLB;
* ``<docs>/sweeps.csv`` — every point; and prints the README's table (Markdown).
"""

from __future__ import annotations

import argparse
import copy
import csv
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
from _machine import load_average, machine

from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items, read_image
from checkerpose.eval.sweep import set_key, sweep, sweep_figure

#: impairment → (key, values, base changes that make the key matter, picture value).
IMPAIRMENTS: dict[str, tuple[str, list, dict, object]] = {
    "distortion": (
        "camera.distortion",
        [[0.0, 0.0, 0.0, 0.0, 0.0], [-0.1, 0.02, 0.0, 0.0, 0.0], [-0.25, 0.08, 0.0, 0.0, 0.0]],
        {},
        [-0.25, 0.08, 0.0, 0.0, 0.0],
    ),
    "vignetting": ("sensor.vignetting_falloff", [0.0, 0.3, 0.6, 0.9], {"sensor.vignetting": "cos4"}, 0.9),
    "bayer": ("sensor.bayer", ["none", "RGGB"], {}, "RGGB"),  # demosaiced bilinearly (the default)
    "demosaic": ("sensor.demosaic", ["bilinear", "edge_aware"], {"sensor.bayer": "RGGB"}, "bilinear"),
    "tone": ("sensor.tone", ["linear", "srgb"], {}, "srgb"),
    "jpeg": ("sensor.jpeg_quality", [0, 95, 75, 50, 25, 10], {"sensor.tone": "srgb"}, 10),
    "motion": (
        "motion.exposure_ms",
        [0.5, 5.0, 10.0, 20.0],
        # 8 sub-frames at 16 spp: about the samples per pixel of one still render at 121
        {
            "motion.exposure_ms": 10.0,
            "motion.velocity_mm_s": [200.0, 0.0, 0.0],
            "motion.subframes": 8,
            "render.spp": 16,
        },
        20.0,
    ),
    "defocus": (
        "render.aperture_radius_mm",
        [0.0, 1.0, 2.0, 4.0],
        {"render.focus_distance_mm": 1000.0},
        4.0,
    ),
    "blur": ("sensor.blur_sigma_px", [0.5, 1.0, 2.0, 3.0], {}, 3.0),
    "noise": ("sensor.noise", ["none", "low", "high"], {}, "high"),
}


def _base(raw: dict, changes: dict) -> dict:
    for key, value in changes.items():
        raw = set_key(raw, key, value)
    return raw


def _picture(raw: dict, key: str, value: object, folder: Path) -> np.ndarray:
    """The first item of the dataset with ``key = value``, as 8 bits, a 320 × 256 crop about a board corner."""
    config = parse_dataset(set_key(raw, key, value)).replace_count(1)
    generate(config, folder, force=True)
    item = find_items(folder)[0]
    image = read_image(item.image_path)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = image.astype(np.float64) / (np.iinfo(image.dtype).max if image.dtype.kind == "u" else 1) * 255
        image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    corner = item.corners[0]
    x0 = int(np.clip(corner[0] - 60, 0, image.shape[1] - 320))
    y0 = int(np.clip(corner[1] - 60, 0, image.shape[0] - 256))
    return image[y0 : y0 + 256, x0 : x0 + 320]


def _pictures(crops: dict[str, tuple[np.ndarray, str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    columns = 5
    rows = -(-len(crops) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(2.4 * columns, 2.2 * rows), layout="constrained")
    for axis in axes.ravel():
        axis.axis("off")
    for axis, (name, (crop, label)) in zip(axes.ravel(), crops.items(), strict=False):
        axis.imshow(crop, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        axis.set_title(f"{name}\n{label}", fontsize=8)
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=12, help="items per value (default 12)")
    parser.add_argument("--spp", type=int, default=None, help="override the preset's samples per pixel")
    parser.add_argument("--out", type=Path, default=Path("../out/realism"), help="the datasets")
    parser.add_argument("--docs", type=Path, default=Path("../docs/realism"), help="pictures, figures, CSV")
    parser.add_argument("--only", nargs="*", default=None, help="impairments to run (default: all)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    raw = copy.deepcopy(load("dataset", "horn1999").raw)
    raw["count"] = args.count
    if args.spp:
        raw = set_key(raw, "render.spp", args.spp)
    args.docs.mkdir(parents=True, exist_ok=True)
    names = args.only or list(IMPAIRMENTS)
    print(f"# {machine()}; {load_average()}; horn1999 × {args.count} items per value", flush=True)
    table, crops, everything = [], {}, []
    for name in names:
        key, values, changes, shown = IMPAIRMENTS[name]
        base = _base(raw, changes)
        started = time.perf_counter()
        points = sweep(
            parse_dataset(base),
            key,
            values,
            args.out / name,
            detectors=["classic"],
            estimators=["perspective", "projective"],
            workers=args.workers,
            force=True,
        )
        everything += points
        for subset in ("outer4", "all"):
            (args.docs / f"{name}_{subset}.svg").write_text(
                sweep_figure(points, subset, f"horn1999: δθ against {key} ({subset} corners)")
            )
        with tempfile.TemporaryDirectory() as folder:
            crops[name] = (_picture(base, key, shown, Path(folder)), f"{key.split('.')[1]} = {shown}")
        for p in points:
            if p.subset in ("outer4", "all"):
                table.append(p)
        print(f"{name}: {time.perf_counter() - started:.0f} s", flush=True)
    _pictures(crops, args.docs / "pictures.png")
    with open(args.docs / "sweeps.csv", "w", newline="") as stream:
        writer = csv.DictWriter(stream, list(asdict(everything[0])), lineterminator="\n")
        writer.writeheader()
        writer.writerows(asdict(p) for p in everything)
    print(
        "\n| impairment | value | subset | perspective δθ (°) | projective δθ (°) | CRLB (°) | corners (px) | failed |"
    )
    print("|---|---|---|---|---|---|---|---|")
    by = {(p.key, p.value, p.subset, p.estimator): p for p in table}
    for name in names:
        key = IMPAIRMENTS[name][0]
        for value in dict.fromkeys(p.value for p in table if p.key == key):
            for subset in ("outer4", "all"):
                persp, proj = by.get((key, value, subset, "perspective")), by.get((key, value, subset, "projective"))
                if persp is None:
                    continue
                cell = lambda p: "—" if p is None or p.mean_rot_err_deg is None else f"{p.mean_rot_err_deg:.4f}"  # noqa: E731
                print(
                    f"| {name} | {value} | {subset} | {cell(persp)} | {cell(proj)} | "
                    f"{(persp.mean_crlb_rot_deg or float('nan')):.4f} | {(persp.corner_rms_px or float('nan')):.4f} | "
                    f"{persp.n - persp.ok}/{persp.n} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
