"""Measure the causes of the differences between checkerpose's Monte Carlo and the paper's figures.

The paper (horn1999 preset) reports mean attitude errors of 4.3° (projective),
0.18° (perspective) and 0.23° (Church, three points) at "1/5th of a pixel".
This script measures, on common random numbers:

1. the figures at the stated σ = 0.2 px per coordinate, beside the CRLB;
2. the single noise level σ* at which the perspective method gives the
   paper's 0.18°, and what Church's method and the projective method give there;
3. a Markdown table of hypotheses for the projective method's 4.3° (the variants
   are in ``bench/_hypotheses.py``): (a) the noise as a displacement length,
   (b) vanishing points from the image lines, (c) the order of normalisation and
   the α correction of eqs. (14)–(15), or none, (d) the error per axis or of the
   normal, (e) float32, (f) roll about the normal and tilt about a diagonal,
   (g) the geometry (the square's angular size, the tilt) — each with the mean
   and its 95 % interval, the perspective method on the same images, their
   ratio with its interval, and the bound of the same measure.

Every row scores every trial (the repo's ``projective`` refuses a pose whose
reprojection RMS exceeds 10 px; the table's variants keep it, as the paper would).

Run: ``.venv/bin/python bench/paper_differences.py [--trials 20000] [--seed 0]``
(about 50 s of CPU; part of ``make bench``).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import _hypotheses as H
import numpy as np

from checkerpose import Pose
from checkerpose.estimate.batch import perspective_batch
from checkerpose.eval.config import Scenario, load
from checkerpose.eval.crlb import cramer_rao_bound
from checkerpose.eval.montecarlo import run_monte_carlo
from checkerpose.eval.sampling import noisy_images
from checkerpose.projection import project

METHODS = [("projective", "all"), ("perspective", "all"), ("church", "three")]

#: Hypothesis (g): geometries that change the projective / perspective ratio (label, Scenario changes).
GEOMETRIES = (
    ("twice the distance (3200 mm; ≡ an 84 mm square at 1600 mm)", {"distance_mm": 3200.0}),
    ("tilt 77.5° instead of 60°", {"tilt_deg": 77.5}),
)


def means(scenario, trials, seed):
    result = run_monte_carlo(scenario, trials=trials, seed=seed, methods=METHODS)
    return {r.estimator: r.mean_attitude_error_deg for r in result.results}, result.crlb


@dataclass(frozen=True)
class Row:
    """One hypothesis: the projective and the perspective method's errors on the same trials, and the bound."""

    group: str
    label: str
    projective: np.ndarray  # (B,) degrees, per trial
    perspective: np.ndarray  # (B,) degrees, the same trials
    bound_deg: float  # an efficient estimator's mean of the same measure (Gaussian CRLB, equal variance)


@dataclass(frozen=True)
class Setting:
    """Noisy images of one pose and noise model, with what every row on them shares."""

    pose: Pose
    images: np.ndarray  # (B, 4, 2) px
    sigma_equivalent_px: float  # per-coordinate σ of the same variance (the bound's)
    x: np.ndarray  # (B, 3) eq. (11) from the DLT
    y: np.ndarray
    perspective_R: np.ndarray  # (B, 3, 3), NaN where the perspective method failed


def _setting(scenario: Scenario, pose: Pose, noise: np.ndarray, sigma_equivalent_px: float) -> Setting:
    camera, obj = scenario.camera, scenario.object_points
    images = project(obj, pose, camera)[None] + noise
    x, y = H.axes_from_homographies(H.homographies(obj, camera.normalise(images)))
    perspective = perspective_batch(obj, images, camera)
    R = np.where(perspective.ok[:, None, None], perspective.R, np.nan)
    return Setting(pose, images, sigma_equivalent_px, x, y, R)


def _bound(setting: Setting, scenario: Scenario, measure) -> float:
    bound = cramer_rao_bound(scenario.object_points, setting.pose, scenario.camera, setting.sigma_equivalent_px)
    if measure is H.rotation_angle_deg:
        return bound.mean_attitude_error_deg
    return float(H.bound_mean_deg(bound.covariance[:3, :3], setting.pose.R, measure))


def _row(group, label, scenario, setting, R_projective, measure=H.rotation_angle_deg) -> Row:
    return Row(
        group,
        label,
        measure(setting.pose.R, R_projective),
        measure(setting.pose.R, setting.perspective_R),
        _bound(setting, scenario, measure),
    )


def _component(measure, k):
    def one(R_true, R):
        return measure(R_true, R)[..., k]

    return one


def hypothesis_rows(horn: Scenario, trials: int, seed: int) -> tuple[list[Row], list[tuple[str, Scenario]]]:
    """Every hypothesis's row, on common random numbers; and each of :data:`GEOMETRIES` at its fitted σ.

    Every noise model is built from the same standard normal draws, those of the Monte Carlo
    (:func:`checkerpose.eval.sampling.noisy_images` with σ = 1), so the Gaussian rows' images are
    exactly ``run_monte_carlo``'s.
    """
    sigma, camera = horn.sigma_px, horn.camera
    exact, noisy = noisy_images(horn.replace(sigma_px=1.0), trials, seed)
    standard = noisy - exact
    base = _setting(horn, horn.pose, H.gaussian_noise(standard, sigma), sigma)
    baseline = H.alpha_then_normalise(base.x, base.y)
    rows = [
        _row("", "checkerpose: Gaussian σ = 0.2 px per coordinate, DLT, α then unit, δθ, float64", horn, base, baseline)
    ]

    # (a) the noise's 1/5 px as a displacement length
    fixed = _setting(horn, horn.pose, H.fixed_radius_noise(standard, sigma), sigma / np.sqrt(2))
    rows.append(
        _row("a", "‖d‖ = 0.2 px exactly, uniform direction", horn, fixed, H.alpha_then_normalise(fixed.x, fixed.y))
    )
    rayleigh = _setting(horn, horn.pose, H.rayleigh_radius_noise(standard, sigma), sigma * np.sqrt(2 / np.pi))
    rows.append(
        _row("a", "isotropic Gaussian, E‖d‖ = 0.2 px", horn, rayleigh, H.alpha_then_normalise(rayleigh.x, rayleigh.y))
    )
    # (b) vanishing points from the noisy image lines, no DLT
    x, y = H.line_vanishing_points(camera.normalise(base.images))
    rows.append(
        _row("b", "vanishing points from opposite sides' lines, unit, α", horn, base, H.normalise_then_alpha(x, y))
    )
    # (c) the order of normalisation and the α correction, or none, and the other orthogonalisations
    for label, orthogonalise in list(H.ORTHOGONALISATIONS.items())[1:]:
        rows.append(_row("c", label, horn, base, orthogonalise(base.x, base.y)))
    # (d) the error measured per axis or as the angle of the normal
    for k, axis in enumerate(("x", "y")):
        rows.append(
            _row("d", f"angle of the target's {axis} axis", horn, base, baseline, _component(H.axis_angles_deg, k))
        )
    rows.append(_row("d", "angle of the normal", horn, base, baseline, _component(H.axis_angles_deg, 2)))
    for k, axis in enumerate("xyz"):
        measure = _component(H.rotation_vector_components_deg, k)
        rows.append(
            _row("d", f"|ω_{axis}|, rotation error about the camera {axis} axis", horn, base, baseline, measure)
        )
    # (e) single precision, image coordinates in pixels about the principal point (f in px)
    if camera.fx != camera.fy:
        raise ValueError(f"expected square pixels (fx = fy) for the float32 variant, found {camera.fx} and {camera.fy}")
    R32 = H.projective_rotations(horn.object_points, base.images - [camera.cx, camera.cy], camera.fx, dtype=np.float32)
    rows.append(_row("e", "float32 throughout (eq. 20 in px, α, unit)", horn, base, R32))
    # (f) the square rolled about its normal, or tilted about a diagonal
    poses = [
        (f"roll {roll:g}° about the normal, then the tilt", horn.replace(roll_deg=roll).pose) for roll in (22.5, 45.0)
    ]
    poses.append(("tilt about a diagonal", H.diagonal_tilt_pose(horn.tilt_deg, horn.distance_mm)))
    for label, pose in poses:
        rolled = _setting(horn, pose, H.gaussian_noise(standard, sigma), sigma)
        rows.append(_row("f", label, horn, rolled, H.alpha_then_normalise(rolled.x, rolled.y)))
    # (g) the geometry: the square half the angular size (168 mm at 3200 mm ≡ 84 mm at 1600 mm: the same
    # normalised images), or tilted further; each at σ = 0.2 px and at the σ where the perspective method
    # gives the paper's 0.18° there (its error is linear in σ at these levels)
    fitted = []
    for label, changed in GEOMETRIES:
        scenario = horn.replace(**changed)
        stated = _setting(scenario, scenario.pose, H.gaussian_noise(standard, sigma), sigma)
        rows.append(
            _row("g", f"{label}, σ = {sigma:g} px", scenario, stated, H.alpha_then_normalise(stated.x, stated.y))
        )
        sigma_fit = sigma * horn.paper["perspective"] / float(np.nanmean(rows[-1].perspective))
        refit = _setting(scenario, scenario.pose, H.gaussian_noise(standard, sigma_fit), sigma_fit)
        row_label = f"{label}, σ = {sigma_fit:.3f} px (the perspective's 0.18°)"
        rows.append(_row("g", row_label, scenario, refit, H.alpha_then_normalise(refit.x, refit.y)))
        fitted.append((label, scenario.replace(sigma_px=sigma_fit)))
    return rows, fitted


def _reproduces(low: float, high: float, paper_low: float, paper_high: float) -> str:
    return "**yes**" if low <= paper_high and high >= paper_low else "no"


def markdown_table(rows: list[Row], paper: dict[str, float]) -> str:
    """The rows as a Markdown table: means with 95 % intervals, the ratio, the bound, the verdicts.

    "Reproduces" compares intervals with the paper's figures read to their printed digits (4.3° as
    [4.25, 4.35], the ratio as [4.25/0.185, 4.35/0.175]).
    """
    figure = (paper["projective"] - 0.05, paper["projective"] + 0.05)
    ratio_range = (figure[0] / (paper["perspective"] + 0.005), figure[1] / (paper["perspective"] - 0.005))
    lines = [
        "| | hypothesis | projective (95 % CI) | perspective | projective / perspective (95 % CI) | CRLB "
        "| projective / CRLB | 4.3°? | 23.9×? |",
        "|---|---|---:|---:|---:|---:|---:|:-:|:-:|",
    ]
    for row in rows:
        both = np.isfinite(row.projective) & np.isfinite(row.perspective)
        p, p_low, p_high = H.mean_interval(row.projective[both])
        q, *_ = H.mean_interval(row.perspective[both])
        r, r_low, r_high = H.ratio_interval(row.projective[both], row.perspective[both])
        dropped = f" ({np.count_nonzero(~both)} trials failed)" if not both.all() else ""
        label = row.label.replace("|", "\\|")  # a Markdown cell's own bars escaped
        lines.append(
            f"| {row.group} | {label}{dropped} | {p:.3f}° ({p_low:.3f}–{p_high:.3f}) | {q:.4f}° "
            f"| {r:.2f} ({r_low:.2f}–{r_high:.2f}) | {row.bound_deg:.4f}° | {p / row.bound_deg:.1f} "
            f"| {_reproduces(p_low, p_high, *figure)} | {_reproduces(r_low, r_high, *ratio_range)} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20_000, help="Monte Carlo trials of every figure")
    parser.add_argument("--seed", type=int, default=0)
    arguments = parser.parse_args(argv)
    if arguments.trials < 2:
        parser.error(f"--trials: expected at least 2 (an interval needs two), found {arguments.trials}")
    horn = load("montecarlo", "horn1999")
    trials, seed = arguments.trials, arguments.seed
    paper = horn.paper
    stated, bounds = means(horn, trials, seed)
    print(
        f"1. sigma = 0.2 px, {trials} trials (CRLB 4 points {bounds[4].mean_attitude_error_deg:.4f}°, "
        f"3 points {bounds[3].mean_attitude_error_deg:.4f}°)"
    )
    for name, value in stated.items():
        print(f"   {name:12s} {value:.4f}°   paper {paper[name]:.2f}°   paper/ours {paper[name] / value:.2f}")
    print(
        f"   projective / perspective: ours {stated['projective'] / stated['perspective']:.1f}×, "
        f"paper {paper['projective'] / paper['perspective']:.1f}×"
    )

    # the perspective error is linear in σ at these levels: one correction, then check
    sigma_star = 0.2 * paper["perspective"] / stated["perspective"]
    scaled, _ = means(horn.replace(sigma_px=sigma_star), trials, seed)
    print(f"2. sigma* = {sigma_star:.3f} px ({sigma_star / 0.2:.2f}× the stated 1/5 px)")
    for name, value in scaled.items():
        print(f"   {name:12s} {value:.4f}°   paper {paper[name]:.2f}°   paper/ours {paper[name] / value:.2f}")

    hypotheses = trials
    print(
        f"3. the hypotheses for the projective method's 4.3° ({hypotheses} trials, seed {seed}, common random numbers;"
    )
    print("   each row's perspective column is the perspective method on the same images, scored the same way)")
    rows, fitted = hypothesis_rows(horn, hypotheses, seed)
    print(markdown_table(rows, paper))
    for label, scenario in fitted:  # the repo's own Monte Carlo there, Church's 3 points included
        check, _ = means(scenario, hypotheses, seed)
        figures = ", ".join(f"{name} {value:.3f}° (paper {paper[name]:.2f}°)" for name, value in check.items())
        print(f"   run_monte_carlo, {label}, sigma {scenario.sigma_px:.3f} px: {figures}")


if __name__ == "__main__":
    main()
