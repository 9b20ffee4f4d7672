"""The paper's headline on rendered images, not synthetic points: render → detect → estimate → score."""

from __future__ import annotations

import numpy as np

from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.run import run

ITEMS = 32


def test_perspective_beats_projective_on_pixels_and_sits_near_the_bound(tmp_path):
    """README's headline on pixels: `checkerpose generate --preset horn1999 --count 32 --seed 4` (the paper's
    camera, a 168 mm board, 55–65° tilt at 1500–1700 mm, the preset's 121 spp, low noise, 1 px blur, 12 bits)
    scored by classic; README prints the figures `checkerpose run` gives on it."""
    config = parse_dataset({**load("dataset", "horn1999").raw, "count": ITEMS, "seed": 4})
    assert generate(config, tmp_path, workers=2) == {}
    rows = run(find_items(tmp_path), ["classic"], ["perspective", "projective"], workers=2)

    def mean(estimator, subset, column="rot_err_deg"):
        values = [r[column] for r in rows if r["estimator"] == estimator and r["subset"] == subset and r["ok"]]
        assert len(values) == ITEMS, (estimator, subset, len(values))
        return float(np.mean(values))

    for subset in ("outer4", "all"):
        perspective, projective = mean("perspective", subset), mean("projective", subset)
        bound = mean("perspective", subset, "crlb_rot_deg")
        assert 5 * perspective <= projective, (subset, perspective, projective)  # the paper: an order of magnitude
        assert perspective <= 1.3 * bound, (subset, perspective, bound)  # near the bound at the measured σ
