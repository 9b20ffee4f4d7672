"""The paper's headline on rendered images, not synthetic points: render → detect → estimate → score."""

from __future__ import annotations

import numpy as np

from checkerpose.eval.config import load, parse_dataset
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.run import run

ITEMS = 32


def test_perspective_beats_projective_on_pixels_and_sits_near_the_bound(tmp_path):
    # the horn1999 dataset (paper's camera, 168 mm board, 55–65° tilt at 1500–1700 mm), fewer samples per pixel
    raw = dict(load("dataset", "horn1999").raw)
    raw.update(count=ITEMS, seed=4)
    raw["render"] = {"spp": 16}
    config = parse_dataset(raw)
    assert generate(config, tmp_path, workers=2) == {}
    rows = run(find_items(tmp_path), ["classic"], ["perspective", "projective"], workers=2)

    def mean(estimator, subset, column="rot_err_deg"):
        values = [r[column] for r in rows if r["estimator"] == estimator and r["subset"] == subset and r["ok"]]
        assert len(values) == ITEMS, (estimator, subset, len(values))
        return float(np.mean(values))

    perspective4, projective4 = mean("perspective", "outer4"), mean("projective", "outer4")
    bound4 = mean("perspective", "outer4", "crlb_rot_deg")
    print(f"outer4: perspective {perspective4:.4f}°, projective {projective4:.4f}°, CRLB {bound4:.4f}°")
    assert 5 * perspective4 <= projective4
    assert perspective4 <= 1.3 * bound4
    perspective_all, projective_all = mean("perspective", "all"), mean("projective", "all")
    print(
        f"all: perspective {perspective_all:.4f}°, projective {projective_all:.4f}°, "
        f"CRLB {mean('perspective', 'all', 'crlb_rot_deg'):.4f}°"
    )
    assert perspective_all < projective_all
