"""The pinhole camera (Horn 1999, eq. 2) in OpenCV's pixel convention.

Conventions
-----------
* Camera frame as OpenCV's: x right, y down, z forward (optical axis).
* Pixel centres at integer coordinates; the image spans
  ``[-0.5, width - 0.5] × [-0.5, height - 0.5]``.
* ``u = fx · x_c / z_c + cx`` and ``v = fy · y_c / z_c + cy`` (eq. 2, with a
  focal length per axis; Horn's single principal distance f is ``fx = fy``).
* With lens distortion (OpenCV's models, :mod:`checkerpose.distortion`) the normalised point
  ``(x_c / z_c, y_c / z_c)`` is distorted before the intrinsics apply, exactly as
  ``cv2.projectPoints`` (``model="opencv"``) or ``cv2.fisheye.projectPoints`` (``"fisheye"``) do.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import distortion as lens

__all__ = ["Camera"]


def _positive_finite(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"expected {name} to be a positive finite number, found {value!r}")
    return value


@dataclass(frozen=True)
class Camera:
    """Intrinsics of a pinhole camera, in pixels, with optional lens distortion.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float
        Principal point in pixels (OpenCV convention: pixel centres at integers).
    width, height : int
        Image size in pixels (> 0).
    distortion : tuple of float
        Lens distortion coefficients in OpenCV's order (``model="opencv"``: k1 k2 p1 p2 [k3 [k4 k5 k6
        [s1 s2 s3 s4 [τx τy]]]], 4, 5, 8, 12 or 14 of them; ``"fisheye"``: k1 k2 k3 k4); ``()`` is none. All-zero
        opencv coefficients are stored as ``()`` (the same camera); the fisheye model with zero
        coefficients is the equidistant lens, not a pinhole, and is kept.
    model : {"opencv", "fisheye"}
        The lens model of ``distortion``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = ()
    model: str = "opencv"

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
        if self.model not in lens.MODELS:
            raise ValueError(f"expected the lens model to be one of {list(lens.MODELS)}, found {self.model!r}")
        if self.model == "fisheye" and len(self.distortion) == 0:
            raise ValueError("expected 4 fisheye distortion coefficients (k1 k2 k3 k4), found none")
        coefficients = lens.coefficients(self.distortion, self.model) if len(self.distortion) else ()
        if self.model == "opencv" and not any(coefficients):
            coefficients = ()
        object.__setattr__(self, "distortion", coefficients)

    @classmethod
    def from_physical(
        cls,
        focal_mm: float,
        pixel_um: float,
        width: int,
        height: int,
        principal_point: tuple[float, float] | None = None,
        distortion: tuple[float, ...] = (),
        model: str = "opencv",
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
        distortion, model
            As for :class:`Camera`.
        """
        focal_mm = _positive_finite("focal_mm", focal_mm)
        pixel_um = _positive_finite("pixel_um", pixel_um)
        focal_px = focal_mm * 1000.0 / pixel_um
        if principal_point is None:
            principal_point = ((width - 1) / 2.0, (height - 1) / 2.0)
        cx, cy = principal_point
        return cls(focal_px, focal_px, cx, cy, width, height, tuple(distortion), model)

    @property
    def is_distorted(self) -> bool:
        """True when the camera has lens distortion (pixels are not eq. 2's pinhole projections)."""
        return bool(self.distortion)

    @property
    def pinhole(self) -> Camera:
        """The same intrinsics without distortion (``self`` when there is none)."""
        return replace(self, distortion=(), model="opencv") if self.is_distorted else self

    @property
    def dist(self) -> NDArray[np.float64]:
        """The distortion coefficients as OpenCV takes them (``distCoeffs`` / fisheye ``D``), shape (n,)."""
        return np.array(self.distortion, dtype=np.float64)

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
        x, y = points[..., 0] / z, points[..., 1] / z
        if self.is_distorted:
            shape = x.shape
            xy = lens.distort(np.column_stack([x.ravel(), y.ravel()]), self.distortion, self.model)
            x, y = xy[:, 0].reshape(shape), xy[:, 1].reshape(shape)
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=-1)

    def undistort_pixels(self, pixels: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Distorted pixels (..., 2) → the pinhole pixels of the same rays (..., 2), and where that worked.

        Inverts the lens model to :data:`checkerpose.distortion.TOLERANCE` in normalised units
        (:func:`checkerpose.distortion.undistort`). Without distortion the pixels come back as given.

        Returns
        -------
        pixels : ndarray, shape (..., 2)
            ``K · undistort(K⁻¹ · pixel)``; NaN where ``ok`` is False.
        ok : ndarray of bool, shape (...)
            False where the model cannot be inverted at that pixel (Newton does not converge, or the
            pixel is beyond a fold of the model).
        """
        pixels = np.asarray(pixels, dtype=np.float64)
        if pixels.shape[-1:] != (2,):
            raise ValueError(f"expected pixels of shape (..., 2), found shape {pixels.shape}")
        if not self.is_distorted:
            return pixels.copy(), np.ones(pixels.shape[:-1], dtype=bool)
        flat = pixels.reshape(-1, 2)
        ideal, ok = lens.undistort(self.normalise(flat), self.distortion, self.model)
        ideal = ideal * np.array([self.fx, self.fy]) + np.array([self.cx, self.cy])
        return ideal.reshape(pixels.shape), ok.reshape(pixels.shape[:-1])

    def past_fold(self, pixels: ArrayLike, pinhole_pixels: ArrayLike, tolerance_px: float) -> NDArray[np.bool_]:
        """Which distorted ``pixels`` (N, 2) are not seen through the principal branch of the lens model.

        A pixel is past a fold when it does not undistort (:meth:`undistort_pixels`), or undistorts farther
        than ``tolerance_px`` from ``pinhole_pixels`` (N, 2), the pinhole projections of the same points: there
        the inverse of the model gives another ray, so the point is not what that pixel sees.

        Returns
        -------
        ndarray of bool, shape (N,)
        """
        undone, ok = self.undistort_pixels(pixels)
        with np.errstate(invalid="ignore"):
            return ~ok | (np.max(np.abs(undone - np.asarray(pinhole_pixels, dtype=np.float64)), axis=1) > tolerance_px)

    def normalise(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Pixels (..., 2) to normalised image coordinates ``((u − cx)/fx, (v − cy)/fy)`` (..., 2).

        This is the pinhole inverse of the intrinsics only; distorted pixels give distorted normalised
        coordinates (see :meth:`undistort_pixels`)."""
        pixels = np.asarray(pixels, dtype=np.float64)
        if pixels.shape[-1:] != (2,):
            return np.stack([(pixels[..., 0] - self.cx) / self.fx, (pixels[..., 1] - self.cy) / self.fy], axis=-1)
        return (pixels - np.array([self.cx, self.cy])) / np.array([self.fx, self.fy])  # the same two operations

    def to_dict(self) -> dict:
        """The intrinsics as plain JSON-ready numbers (and ``dist``, ``camera_model`` when distorted)."""
        values = {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }
        if self.is_distorted:
            values |= {"dist": list(self.distortion), "camera_model": self.model}
        return values
