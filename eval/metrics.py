"""Error metrics of an estimated pose against the truth (Horn 1999, Monte Carlo section)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose.rotations import attitude_error

__all__ = ["attitude_error_deg", "translation_error_mm", "translation_error_percent", "reprojection_rms_px"]


def attitude_error_deg(R_true: ArrayLike, R_estimated: ArrayLike) -> NDArray[np.float64] | float:
    """δθ in degrees: the angle of ``R_true · R_estimatedᵀ``; shapes (..., 3, 3) broadcast."""
    return np.degrees(attitude_error(R_true, R_estimated))


def translation_error_mm(t_true: ArrayLike, t_estimated: ArrayLike) -> NDArray[np.float64] | float:
    """‖t_estimated − t_true‖ in mm; shapes (..., 3) broadcast."""
    error = np.linalg.norm(np.asarray(t_estimated, float) - np.asarray(t_true, float), axis=-1)
    return float(error) if np.ndim(error) == 0 else error


def translation_error_percent(t_true: ArrayLike, t_estimated: ArrayLike) -> NDArray[np.float64] | float:
    """Translation error as a percentage of the true distance ‖t_true‖."""
    return 100.0 * translation_error_mm(t_true, t_estimated) / np.linalg.norm(np.asarray(t_true, float), axis=-1)


def reprojection_rms_px(predicted: ArrayLike, measured: ArrayLike) -> NDArray[np.float64] | float:
    """RMS point distance ``sqrt(mean ‖p̂ − p‖²)`` over the last-but-one axis; (..., N, 2)."""
    squared = np.sum((np.asarray(predicted, float) - np.asarray(measured, float)) ** 2, axis=-1)
    rms = np.sqrt(np.mean(squared, axis=-1))
    return float(rms) if np.ndim(rms) == 0 else rms
