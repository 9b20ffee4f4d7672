"""Measure the causes of the differences between checkerpose's Monte Carlo and the paper's figures.

The paper (horn1999 preset) reports mean attitude errors of 4.3° (projective),
0.18° (perspective) and 0.23° (Church, three points) at "1/5th of a pixel".
This script measures, on common random numbers:

1. the figures at the stated σ = 0.2 px per coordinate, beside the CRLB;
2. the single noise level σ* at which the perspective method gives the
   paper's 0.18°, and what Church's method and the projective method give there;
3. how much the projective figure depends on choices the paper leaves open:
   the way the two vanishing-point axes are made orthogonal (eq. 14's α rule,
   Gram–Schmidt keeping x or keeping y, nearest rotation by SVD) and the
   roll of the square about its normal.

Run: ``.venv/bin/python bench/paper_differences.py`` (about a minute).
"""

from __future__ import annotations

import numpy as np

from checkerpose.estimate.projective_svd import normalised_dlt
from checkerpose.eval.config import load
from checkerpose.eval.montecarlo import run_monte_carlo
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, nearest_rotation

METHODS = [("projective", "all"), ("perspective", "all"), ("church", "three")]


def means(scenario, trials, seed):
    result = run_monte_carlo(scenario, trials=trials, seed=seed, methods=METHODS)
    return {r.estimator: r.mean_attitude_error_deg for r in result.results}, result.crlb


def orthogonalisations(scenario, trials, seed):
    """Mean δθ (deg) of four ways to turn T's axes x, y (eq. 11) into a rotation."""
    exact = project(scenario.object_points, scenario.pose, scenario.camera)
    rng = np.random.default_rng(seed)
    errors = {"alpha (eqs. 14-15)": [], "Gram-Schmidt keeping x": [], "Gram-Schmidt keeping y": [], "SVD": []}

    def frame(x, y):
        x, y = x / np.linalg.norm(x), y / np.linalg.norm(y)
        return np.column_stack([x, y, np.cross(x, y)])

    for _ in range(trials):
        image = exact + rng.normal(scale=scenario.sigma_px, size=exact.shape)
        T = normalised_dlt(scenario.object_points, scenario.camera.normalise(image))  # N = 4: T is exact
        x, y = T[:, 0] / T[2, 2], T[:, 1] / T[2, 2]
        c, b = x @ y, x @ x + y @ y
        alpha = -2 * c / (b + np.sqrt(b * b - 4 * c * c))
        xh, yh = x / np.linalg.norm(x), y / np.linalg.norm(y)
        candidates = {
            "alpha (eqs. 14-15)": frame(x + alpha * y, y + alpha * x),
            "Gram-Schmidt keeping x": frame(xh, y - (y @ xh) * xh),
            "Gram-Schmidt keeping y": frame(x - (x @ yh) * yh, yh),
            "SVD": nearest_rotation(np.column_stack([xh, yh, np.cross(x, y) / np.linalg.norm(np.cross(x, y))])),
        }
        for name, R in candidates.items():
            errors[name].append(np.degrees(attitude_error(scenario.pose.R, R)))
    return {name: float(np.mean(v)) for name, v in errors.items()}


def main() -> None:
    horn = load("montecarlo", "horn1999")
    trials, seed = 20_000, 0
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

    print("3. projective at sigma = 0.2 px: how T's axes are made orthogonal (5000 trials)")
    for name, value in orthogonalisations(horn, 5000, seed).items():
        print(f"   {name:24s} {value:.3f}°")
    print("   and the roll of the square about its normal (the paper does not say):")
    for roll in (0.0, 22.5, 45.0):
        rolled, _ = means(horn.replace(roll_deg=roll), 5000, seed)
        print(f"   roll {roll:4.1f}°: projective {rolled['projective']:.3f}°, perspective {rolled['perspective']:.4f}°")


if __name__ == "__main__":
    main()
