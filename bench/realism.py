"""Photographic realism on the horn1999 dataset: one picture per impairment and a pose-error sweep per key.

    cd bench && ../.venv/bin/python realism.py --count 12 --out ../out/realism --docs ../docs/realism

For every impairment of the sensor chain (lens distortion, vignetting, Bayer + demosaicing, tone curve,
JPEG, motion blur, defocus, PSF, noise) this renders the same horn1999 items with one config key changed
(:func:`checkerpose.eval.sweep.sweep`: the same poses, seeds and everything else), scores them with the
classic detector and the paper's two estimators (perspective, projective), and writes

* ``<docs>/pictures.png`` — one crop of the same item per impairment, at its strongest swept value;
* ``<docs>/sweeps.png`` — per impairment, mean δθ against the key's value beside the CRLB;
* ``<docs>/sweeps.csv`` — every point (with 95 % bootstrap intervals: ``checkerpose report --sweep``
  draws them); and prints the README's table (Markdown). ``--from-csv`` redraws from the CSV.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from _machine import load_average, machine

from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items, read_image
from checkerpose.eval.sweep import read_sweep_csv, set_key, sweep, write_sweep_csv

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
    """The first item of the dataset with ``key = value``, as 8 bits, a 240 × 192 crop about the board's centre."""
    config = parse_dataset(set_key(raw, key, value)).replace_count(1)
    generate(config, folder, force=True)
    item = find_items(folder)[0]
    image = read_image(item.image_path)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = image.astype(np.float64) / (np.iinfo(image.dtype).max if image.dtype.kind == "u" else 1) * 255
        image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    centre = item.corners.mean(axis=0)
    x0 = int(np.clip(centre[0] - 120, 0, image.shape[1] - 240))
    y0 = int(np.clip(centre[1] - 96, 0, image.shape[0] - 192))
    return image[y0 : y0 + 192, x0 : x0 + 240]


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


def _sweeps_figure(points: list, names: list[str], path: Path) -> None:
    """One panel per impairment: mean δθ of perspective and projective (all corners solid, the outer four
    dashed) against the value, the mean CRLB dotted, and the items that failed."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    columns = 5
    rows = -(-len(names) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(3.0 * columns, 2.6 * rows), layout="constrained")
    colours = {"perspective": "tab:blue", "projective": "tab:orange"}
    for axis, name in zip(axes.ravel(), names, strict=False):
        key = IMPAIRMENTS[name][0]
        mine = [p for p in points if p.key == key]
        values = list(dict.fromkeys(p.value for p in mine))
        x = np.arange(len(values))
        for estimator, colour in colours.items():
            for subset, style in (("all", "-"), ("outer4", "--")):
                by = {p.value: p for p in mine if (p.estimator, p.subset) == (estimator, subset)}
                y = [
                    np.nan if by.get(v) is None or by[v].mean_rot_err_deg is None else by[v].mean_rot_err_deg
                    for v in values
                ]
                axis.plot(x, y, style, marker="o", ms=3, color=colour, label=f"{estimator}, {subset}")
                if estimator == "perspective":
                    bound = [
                        np.nan if by.get(v) is None or by[v].mean_crlb_rot_deg is None else by[v].mean_crlb_rot_deg
                        for v in values
                    ]
                    axis.plot(x, bound, ":", color="black", lw=1, label=f"CRLB, {subset}")
                    for i, v in enumerate(values):
                        if by.get(v) is not None and by[v].ok < by[v].n:
                            axis.annotate(
                                f"{by[v].n - by[v].ok}/{by[v].n} failed",
                                (i, y[i]),
                                fontsize=6,
                                textcoords="offset points",
                                xytext=(3, 4),
                            )
        labels = [v if len(v) <= 8 else v.replace("0.0, ", "").replace(", 0.0", "") for v in values]
        axis.set_xticks(x, labels, fontsize=6, rotation=25 if max(map(len, labels)) > 5 else 0)
        axis.set_yscale("log")
        axis.set_title(f"{name}: {key}", fontsize=8)
        axis.tick_params(axis="y", labelsize=6)
    for axis in axes.ravel()[len(names) :]:
        axis.axis("off")
    axes.ravel()[0].set_ylabel("mean δθ (°)", fontsize=7)
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside lower center", ncol=6, fontsize=7)
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _table(points: list, names: list[str]) -> None:
    print("| impairment | value | subset | perspective δθ (°) | projective δθ (°) | CRLB (°) | corners (px) | failed |")
    print("|---|---|---|---|---|---|---|---|")
    by = {(p.key, p.value, p.subset, p.estimator): p for p in points}
    for name in names:
        key = IMPAIRMENTS[name][0]
        for value in dict.fromkeys(p.value for p in points if p.key == key):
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=12, help="items per value (default 12)")
    parser.add_argument("--spp", type=int, default=None, help="override the preset's samples per pixel")
    parser.add_argument("--out", type=Path, default=Path("../out/realism"), help="the datasets")
    parser.add_argument("--docs", type=Path, default=Path("../docs/realism"), help="pictures, figure, CSV")
    parser.add_argument("--only", nargs="*", default=None, help="impairments to run (default: all)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--from-csv", action="store_true", help="redraw from <docs>/sweeps.csv (no sweep)")
    args = parser.parse_args(argv)
    raw = copy.deepcopy(load("dataset", "horn1999").raw)
    raw["count"] = args.count
    if args.spp:
        raw = set_key(raw, "render.spp", args.spp)
    args.docs.mkdir(parents=True, exist_ok=True)
    names = args.only or list(IMPAIRMENTS)
    print(f"# {machine()}; {load_average()}; horn1999 × {args.count} items per value", flush=True)
    crops, everything = {}, []
    if args.from_csv:
        everything = read_sweep_csv(args.docs / "sweeps.csv")
    for name in names:
        key, values, changes, shown = IMPAIRMENTS[name]
        base = _base(raw, changes)
        started = time.perf_counter()
        if not args.from_csv:
            everything += sweep(
                parse_dataset(base),
                key,
                values,
                args.out / name,
                detectors=["classic"],
                estimators=["perspective", "projective"],
                workers=args.workers,
                force=True,
            )
        with tempfile.TemporaryDirectory() as folder:
            crops[name] = (_picture(base, key, shown, Path(folder)), f"{key.split('.')[1]} = {shown}")
        print(f"{name}: {time.perf_counter() - started:.0f} s", flush=True)
    _pictures(crops, args.docs / "pictures.png")
    _sweeps_figure(everything, names, args.docs / "sweeps.png")
    if not args.from_csv:
        write_sweep_csv(everything, args.docs / "sweeps.csv", force=True)
    _table(everything, names)
    return 0


if __name__ == "__main__":
    sys.exit(main())
