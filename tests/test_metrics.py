"""Metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from checkerpose.eval.metrics import (
    attitude_error_deg, reprojection_rms_px, translation_error_mm, translation_error_percent,
)
from checkerpose.rotations import matrix_from_rotation_vector


def test_attitude_error_of_a_known_rotation_batched():
    R_true = np.eye(3)
    R_est = np.stack([matrix_from_rotation_vector([0, 0, np.radians(a)]) for a in (0.001, 1.0, 90.0)])
    np.testing.assert_allclose(attitude_error_deg(R_true, R_est), [0.001, 1.0, 90.0], rtol=1e-9)


def test_translation_errors():
    assert translation_error_mm([0, 0, 1600], [3, 4, 1600]) == pytest.approx(5.0)
    assert translation_error_percent([0, 0, 1600], [0, 0, 1616]) == pytest.approx(1.0)
    np.testing.assert_allclose(translation_error_mm(np.zeros(3), [[1, 0, 0], [0, 2, 0]]), [1, 2])


def test_reprojection_rms_is_the_root_mean_square_point_distance():
    predicted = np.zeros((2, 2))
    measured = np.array([[3.0, 4.0], [0.0, 0.0]])  # distances 5 and 0
    assert reprojection_rms_px(predicted, measured) == pytest.approx(np.sqrt(12.5))
