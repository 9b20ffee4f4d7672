"""The result of a corner detector, and image input handling."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["Detection", "as_grey8", "as_grey_float"]

STATUSES = ("ok", "not_found", "partial")


@dataclass(frozen=True)
class Detection:
    """Corners a detector found, in ``Target.corners()`` order.

    Attributes
    ----------
    corners : ndarray, shape (N, 2)
        Pixels (OpenCV convention). With status ``partial``, rows of corners
        not found are NaN and ``found`` is False there; with ``not_found``,
        every row is NaN.
    status : {"ok", "not_found", "partial"}
    reason : str
        Why the status is not ``ok`` ("" otherwise).
    found : ndarray of bool, shape (N,)
    detector : str
    """

    corners: NDArray[np.float64]
    status: str
    reason: str = ""
    found: NDArray[np.bool_] = field(default=None)  # type: ignore[assignment]
    detector: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"expected status in {STATUSES}, found {self.status!r}")
        if self.found is None:
            object.__setattr__(self, "found", np.all(np.isfinite(self.corners), axis=1))

    def __bool__(self) -> bool:
        return self.status == "ok"

    @classmethod
    def not_found(cls, n_corners: int, reason: str, detector: str) -> "Detection":
        return cls(np.full((n_corners, 2), np.nan), "not_found", reason, np.zeros(n_corners, bool), detector)


def _check_image(image: object) -> NDArray:
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        array = array[..., :3].mean(axis=2)
    if array.ndim != 2 or min(array.shape) < 8:
        raise ValueError(f"expected a grey image of shape (H, W) (or H×W×3), found shape {np.shape(image)}")
    if not np.all(np.isfinite(array)):
        raise ValueError("expected a finite image, found NaN or inf")
    return array


def as_grey8(image: object) -> NDArray[np.uint8]:
    """An 8-bit grey view of an image: uint8 as is, uint16 scaled by 1/257, floats in [0, 1] by 255."""
    array = _check_image(image)
    if array.dtype == np.uint8:
        return array
    if array.dtype == np.uint16:
        return np.clip(np.rint(array / 257.0), 0, 255).astype(np.uint8)
    return np.clip(np.rint(array.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)


def as_grey_float(image: object) -> NDArray[np.float64]:
    """A float grey image in [0, 1] (uint8 / 255, uint16 / 65535, floats as given)."""
    array = _check_image(image)
    if array.dtype == np.uint8:
        return array / 255.0
    if array.dtype == np.uint16:
        return array / 65535.0
    return array.astype(np.float64)
