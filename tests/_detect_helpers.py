"""What the detector tests share: a detection's found corners against the exact truth."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from checkerpose.detect import Detection


def found_corner_errors(detection: Detection, truth: NDArray) -> NDArray[np.float64]:
    """Distances (px) of the corners reported as found from the true corners (N, 2) px, in Target order.

    Asserts the Detection's contract on the way: ``found`` has one flag per corner, a corner not found
    is NaN, and status ``ok`` means every corner was found.
    """
    assert detection.found.shape == (len(truth),)
    assert np.all(np.isnan(detection.corners[~detection.found]))
    assert detection.status != "ok" or detection.found.all()
    return np.linalg.norm(detection.corners[detection.found] - truth[detection.found], axis=1)
