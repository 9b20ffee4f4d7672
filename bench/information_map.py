"""The README's figure of the photometric bound's information map: where on the horn1999 board the pixels hold
the information about the pose.

    .venv/bin/python bench/information_map.py [--out docs/information_map.png]

The scene is the Monte Carlo preset ``horn1999``'s board at its pose (60° tilt, 1600 mm, f = 2142.9 px), the
sensor the horn1999 dataset's (noise "low": 20 000 e⁻ full well, 5 e⁻ read noise; PSF σ 1 px; 12 bits); the
derivatives are the exact oracle's. Left: the expected raw image; right: each pixel's share of the information
(log scale), which sums to 1.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from checkerpose.eval.config import load
from checkerpose.eval.photometric import photometric_bound
from checkerpose.render.image_jacobian import ImageModel
from checkerpose.render.scene import RenderSettings
from checkerpose.render.sensor import SensorModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/information_map.png"))
    arguments = parser.parse_args()
    scenario = load("montecarlo", "horn1999")
    sensor = SensorModel.from_names("low", 1.0, bits=12)
    model = ImageModel.from_settings(scenario.camera, scenario.board, scenario.pose, RenderSettings())
    bound = photometric_bound(model, sensor=sensor)
    x, y, w, h = bound.window
    expected = sensor.expected_raw(model.image(bound.window), model.camera, bound.window)
    share = bound.information_map[y : y + h, x : x + w].astype(np.float64)
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    left.imshow(expected, cmap="gray", extent=(x - 0.5, x + w - 0.5, y + h - 0.5, y - 0.5))
    left.set_title("expected raw image (12-bit DN), horn1999 scene")
    floor = share[share > 0].max() * 1e-4
    shown = right.imshow(
        np.where(share > floor, share, np.nan),
        cmap="magma",
        norm=LogNorm(vmin=floor, vmax=share.max()),
        extent=(x - 0.5, x + w - 0.5, y + h - 0.5, y - 0.5),
    )
    right.set_facecolor("black")
    right.set_title(f"each pixel's share of the pose information (bound {bound.mean_attitude_error_deg:.5f}°)")
    figure.colorbar(shown, ax=right, shrink=0.85, label="share (sums to 1)")
    for axis in (left, right):
        axis.set_xlabel("u (px)")
        axis.set_ylabel("v (px)")
    edges = share > 1e-9
    print(
        f"bound {bound.mean_attitude_error_deg:.6f}° (corner-equivalent σ {bound.corner_equivalent_sigma_px:.5f} px); "
        f"{edges.mean():.1%} of the window's pixels hold information; the top 10 % of them hold "
        f"{np.sort(share[edges])[::-1][: max(1, edges.sum() // 10)].sum():.1%}"
    )
    # the board's outline (paper against the background) is part of the known geometry; without it (a background
    # as bright as the paper) the bound is that of the pattern alone
    pattern_only = photometric_bound(replace(model, background=model.white), sensor=sensor)
    print(
        f"without the board's outline (background = paper): {pattern_only.mean_attitude_error_deg:.6f}° "
        f"({pattern_only.mean_attitude_error_deg / bound.mean_attitude_error_deg:.2f}× the bound)"
    )
    arguments.out.parent.mkdir(parents=True, exist_ok=True)
    temporary = arguments.out.with_suffix(".tmp.png")
    figure.savefig(temporary, dpi=110)
    temporary.replace(arguments.out)
    print(f"wrote {arguments.out}")


if __name__ == "__main__":
    main()
