"""The pinhole camera (Horn 1999, eq. 2) in OpenCV's pixel convention.

Conventions
-----------
* Camera frame as OpenCV's: x right, y down, z forward (optical axis).
* Pixel centres at integer coordinates; the image spans
  ``[-0.5, width - 0.5] × [-0.5, height - 0.5]``.
* ``u = fx · x_c / z_c + cx`` and ``v = fy · y_c / z_c + cy`` (eq. 2, with a
  focal length per axis; Horn's single principal distance f is ``fx = fy``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Camera"]


def _positive_finite(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"expected {name} to be a positive finite number, found {value!r}")
    return value


@dataclass(frozen=True)
class Camera:
    """Intrinsics of a distortion-free pinhole camera, in pixels.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float
        Principal point in pixels (OpenCV convention: pixel centres at integers).
    width, height : int
        Image size in pixels (> 0).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "fx", _positive_finite("fx", self.fx))
        object.__setattr__(self, "fy", _positive_finite("fy", self.fy))
        for name in ("cx", "cy"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ValueError(f"expected {name} to be finite, found {value!r}")
            object.__setattr__(self, name, value)
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or int(value) <= 0:
                raise ValueError(f"expected {name} to be a positive integer, found {value!r}")
            object.__setattr__(self, name, int(value))

    @classmethod
    def from_physical(
        cls,
        focal_mm: float,
        pixel_um: float,
        width: int,
        height: int,
        principal_point: tuple[float, float] | None = None,
    ) -> Camera:
        """A camera from its focal length and square pixel pitch.

        Parameters
        ----------
        focal_mm : float
            Principal distance in millimetres.
        pixel_um : float
            Pixel pitch in micrometres (square pixels).
        width, height : int
            Sensor size in pixels.
        principal_point : (float, float), optional
            ``(cx, cy)`` in pixels; by default the image centre
            ``((width − 1)/2, (height − 1)/2)``.
        """
        focal_mm = _positive_finite("focal_mm", focal_mm)
        pixel_um = _positive_finite("pixel_um", pixel_um)
        focal_px = focal_mm * 1000.0 / pixel_um
        if principal_point is None:
            principal_point = ((width - 1) / 2.0, (height - 1) / 2.0)
        cx, cy = principal_point
        return cls(focal_px, focal_px, cx, cy, width, height)

    @property
    def K(self) -> NDArray[np.float64]:
        """The 3×3 intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera: ArrayLike) -> NDArray[np.float64]:
        """Project camera-frame points to pixels (eq. 2).

        Parameters
        ----------
        points_camera : array_like, shape (..., 3)
            Points in the camera frame, millimetres; every z must be > 0.

        Returns
        -------
        pixels : ndarray, shape (..., 2)

        Raises
        ------
        ValueError
            If the shape is wrong, a value is not finite, or a point is not in
            front of the camera.
        """
        points = np.asarray(points_camera, dtype=np.float64)
        if points.ndim == 0 or points.shape[-1] != 3:
            raise ValueError(f"expected camera-frame points of shape (..., 3), found shape {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("expected finite camera-frame points, found NaN or inf")
        z = points[..., 2]
        if np.any(z <= 0.0):
            count = int(np.sum(z <= 0.0))
            raise ValueError(
                f"expected every point in front of the camera (z > 0), found {count} with z ≤ 0 "
                f"(smallest z = {float(np.min(z)):.6g} mm)"
            )
        u = self.fx * points[..., 0] / z + self.cx
        v = self.fy * points[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1)

    def normalise(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Pixels (..., 2) to normalised image coordinates ``((u − cx)/fx, (v − cy)/fy)`` (..., 2)."""
        pixels = np.asarray(pixels, dtype=np.float64)
        if pixels.shape[-1:] != (2,):
            return np.stack([(pixels[..., 0] - self.cx) / self.fx, (pixels[..., 1] - self.cy) / self.fy], axis=-1)
        return (pixels - np.array([self.cx, self.cy])) / np.array([self.fx, self.fy])  # the same two operations

    def to_dict(self) -> dict:
        """The intrinsics as plain JSON-ready numbers."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }
