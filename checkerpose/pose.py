"""Rigid pose of the target in the camera frame (Horn 1999, eq. 1).

A :class:`Pose` maps target coordinates to camera coordinates,
``X_c = R · X_t + t`` (R a proper rotation, t in millimetres) — OpenCV's
rvec/tvec and BOP's ``cam_R_m2c`` / ``cam_t_m2c``. In ``x_from_y`` terms a
Pose is ``camera_from_target``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import rotations

__all__ = ["Pose"]


@dataclass(frozen=True, eq=False)
class Pose:
    """``X_c = R · X_t + t``.

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Proper rotation, camera_from_target.
    t : array_like, shape (3,)
        Position of the target origin in the camera frame, millimetres.
    """

    R: NDArray[np.float64]
    t: NDArray[np.float64]

    def __post_init__(self) -> None:
        self._freeze(rotations.check_matrix(self.R), self.t)

    def _freeze(self, R: NDArray[np.float64], t: ArrayLike) -> None:
        """Store read-only copies of the (checked) rotation and of t, refusing a t that is not 3 finite numbers."""
        R = R.copy()
        t_array = np.asarray(t, dtype=np.float64).reshape(-1).copy()
        if t_array.shape != (3,) or not np.all(np.isfinite(t_array)):
            raise ValueError(f"expected a finite translation of 3 elements, found {t!r}")
        R.setflags(write=False)
        t_array.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t_array)

    @classmethod
    def _of_checked_rotation(cls, R: NDArray[np.float64], t: ArrayLike) -> Pose:
        """A Pose whose R the caller has already checked exactly as :func:`~checkerpose.rotations.check_matrix`
        does (float64 (3, 3), finite, ``max|RᵀR − I|`` and ``|det R − 1|`` ≤ its tolerance) — as
        :func:`checkerpose.estimate.check_candidates` does every kept candidate; t is checked here.

        Parameters
        ----------
        R : ndarray, shape (3, 3), float64
        t : array_like, shape (3,), mm
        """
        pose = object.__new__(cls)
        pose._freeze(np.asarray(R, dtype=np.float64), t)
        return pose

    @classmethod
    def _of_checked(cls, R: NDArray[np.float64], t: NDArray[np.float64]) -> Pose:
        """A Pose that takes ownership of R and t, both checked by the caller: R as for
        :meth:`_of_checked_rotation`, t a finite float64 (3,) array — as the compiled single-call paths
        (:mod:`checkerpose.estimate._single`) check the arrays they write. Nothing else may hold them:
        they are made read-only, not copied.

        Parameters
        ----------
        R : ndarray, shape (3, 3), float64, C-contiguous
        t : ndarray, shape (3,), float64, mm
        """
        R.setflags(write=False)
        t.setflags(write=False)
        pose = object.__new__(cls)
        object.__setattr__(pose, "R", R)
        object.__setattr__(pose, "t", t)
        return pose

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_quaternion(cls, quaternion: ArrayLike, t: ArrayLike) -> Pose:
        """From a unit quaternion ``(w, x, y, z)`` and a translation (mm)."""
        return cls(rotations.matrix_from_quaternion(quaternion), t)

    @classmethod
    def from_rvec(cls, rvec: ArrayLike, tvec: ArrayLike) -> Pose:
        """From OpenCV's rotation vector (radians) and translation vector (mm)."""
        return cls(rotations.matrix_from_rotation_vector(rvec), np.asarray(tvec, dtype=np.float64).reshape(-1))

    @property
    def quaternion(self) -> NDArray[np.float64]:
        """Unit quaternion ``(w, x, y, z)`` of R, with ``w ≥ 0``."""
        return rotations.quaternion_from_matrix(self.R)

    @property
    def rvec(self) -> NDArray[np.float64]:
        """OpenCV rotation vector (radians), shape (3,)."""
        return rotations.rotation_vector_from_matrix(self.R)

    @property
    def tvec(self) -> NDArray[np.float64]:
        """Translation, shape (3,), millimetres (same as ``t``)."""
        return np.array(self.t)

    def apply(self, points_target: ArrayLike) -> NDArray[np.float64]:
        """Target-frame points (..., 3) or planar (..., 2) → camera-frame points (..., 3)."""
        points = np.asarray(points_target, dtype=np.float64)
        if points.shape[-1] == 2:
            points = np.concatenate([points, np.zeros(points.shape[:-1] + (1,))], axis=-1)
        if points.shape[-1] != 3:
            raise ValueError(f"expected target points of shape (..., 2) or (..., 3), found shape {points.shape}")
        return points @ self.R.T + self.t

    def compose(self, other: Pose) -> Pose:
        """``self ∘ other``: apply ``other`` first. If self is a_from_b and other b_from_c, the result is a_from_c."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def __matmul__(self, other: Pose) -> Pose:
        return self.compose(other)

    def inverse(self) -> Pose:
        """The inverse map, target_from_camera."""
        return Pose(self.R.T, -self.R.T @ self.t)

    def to_dict(self) -> dict:
        """R (row-major), t (mm), quaternion and rvec as plain lists."""
        return {
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "quaternion": self.quaternion.tolist(),
            "rvec": self.rvec.tolist(),
        }

    def __repr__(self) -> str:
        return f"Pose(rvec={np.array2string(self.rvec, precision=6)}, t={np.array2string(self.t, precision=4)})"
