"""Which inner corners of a target an image shows: in the frame, and not behind an occluder.

An :class:`Occluder` is a flat card held fronto-parallel between the camera and the board, nearer than
every point of the board: the set of rays it blocks is the rectangle it covers in the *pinhole* image
(OpenCV's convention, pixel centres at integers), whatever the lens. Through a distorted lens the same rays
reach the sensor elsewhere, so its outline in the image is curved, but whether a corner is hidden is still
exactly whether its pinhole projection lies inside that rectangle: no rendering, no tolerance.

A corner is *visible* (:func:`visible_corners`) when its image lies at least ``margin_px`` inside the
image — the pixel squares span ``[-½, width - ½] × [-½, height - ½]`` — and its pinhole projection at
least ``margin_px`` outside the occluder's rectangle (the Chebyshev distance to the rectangle, so its
neighbourhood of ±``margin_px`` in u and v is free of the card). The margin is the room a detector needs
about a corner to see the ends of its four squares' edges (:data:`VISIBLE_MARGIN_PX` unless a truth says
otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from checkerpose.camera import Camera
from checkerpose.io import is_finite_number
from checkerpose.pose import Pose
from checkerpose.projection import project
from checkerpose.target import Target

__all__ = ["OCCLUDER_KIND", "VISIBLE_MARGIN_PX", "Occluder", "in_frame", "visible_corners"]

#: Pixels a visible corner keeps from the image's border and from the occluder's edge.
VISIBLE_MARGIN_PX = 4.0
#: The ``kind`` an occluder's record names (the only kind there is).
OCCLUDER_KIND = "rectangle"


@dataclass(frozen=True)
class Occluder:
    """A fronto-parallel card in front of the board, by the rectangle it covers in the pinhole image.

    Parameters
    ----------
    u0, v0, u1, v1 : float
        The rectangle ``[u0, u1] × [v0, v1]``, pinhole pixels (OpenCV convention: pixel centres at
        integers), ``u0 < u1``, ``v0 < v1``. It may reach past the image.
    radiance : float
        What the film sees of it (≥ 0): its emitted radiance with emissive lighting, its diffuse reflectance
        (times the environment) with environment lighting. Which corners it hides is exact either way, but
        only with emissive lighting is the rest of the board rendered as without it: under an environment
        the card shades the board around it.
    """

    u0: float
    v0: float
    u1: float
    v1: float
    radiance: float = 0.5

    def __post_init__(self) -> None:
        for name in ("u0", "v0", "u1", "v1", "radiance"):
            value = getattr(self, name)
            if not is_finite_number(value):
                raise ValueError(f"expected occluder {name} to be a finite number, found {value!r}")
            object.__setattr__(self, name, float(value))
        if not (self.u0 < self.u1 and self.v0 < self.v1):
            raise ValueError(
                f"expected an occluder rectangle with u0 < u1 and v0 < v1, found u ∈ [{self.u0:g}, {self.u1:g}], "
                f"v ∈ [{self.v0:g}, {self.v1:g}]"
            )
        if self.radiance < 0:
            raise ValueError(f"expected occluder radiance ≥ 0, found {self.radiance:g}")

    @property
    def rectangle(self) -> tuple[float, float, float, float]:
        """``(u0, v0, u1, v1)``, pinhole pixels."""
        return (self.u0, self.v0, self.u1, self.v1)

    def distance_px(self, pinhole_pixels: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed Chebyshev distance of points (N, 2) to the rectangle's boundary, pixels: negative inside.

        Outside it is ``max(u0 − u, u − u1, v0 − v, v − v1)``, the margin of the largest axis-aligned square
        about the point that misses the rectangle (the max over the sides is the right distance only outside,
        where it is positive; inside it is minus the distance to the nearest side)."""
        p = np.asarray(pinhole_pixels, dtype=np.float64)
        u, v = p[:, 0], p[:, 1]
        return np.maximum.reduce([self.u0 - u, u - self.u1, self.v0 - v, v - self.v1])

    def hides(self, pinhole_pixels: NDArray[np.float64], margin_px: float = 0.0) -> NDArray[np.bool_]:
        """Whether each point (N, 2, pinhole pixels) is behind the card or within ``margin_px`` of its edge."""
        return self.distance_px(pinhole_pixels) < margin_px

    def to_dict(self) -> dict:
        """The truth's ``occluder`` record: ``kind``, ``pinhole_px`` = [u0, v0, u1, v1], ``radiance``."""
        return {"kind": OCCLUDER_KIND, "pinhole_px": list(self.rectangle), "radiance": self.radiance}


def in_frame(pixels: NDArray[np.float64], camera: Camera, margin_px: float) -> NDArray[np.bool_]:
    """Whether each image point (N, 2, pixels) lies at least ``margin_px`` inside the image's pixel squares,
    ``[-½ + m, width − ½ − m] × [-½ + m, height − ½ − m]``."""
    p = np.asarray(pixels, dtype=np.float64)
    low = -0.5 + margin_px
    return (
        (p[:, 0] >= low)
        & (p[:, 0] <= camera.width - 0.5 - margin_px)
        & (p[:, 1] >= low)
        & (p[:, 1] <= camera.height - 0.5 - margin_px)
    )


def visible_corners(
    camera: Camera,
    target: Target,
    pose: Pose,
    occluder: Occluder | None = None,
    margin_px: float = VISIBLE_MARGIN_PX,
    corners: NDArray[np.float64] | None = None,
) -> NDArray[np.bool_]:
    """Which of the target's inner corners the image shows, shape (N,), in :meth:`Target.corners` order.

    Parameters
    ----------
    camera : Camera
        With its lens: the frame test is on the image as the sensor records it.
    target : Target
    pose : Pose
        Target to camera; every corner must be in front of the camera.
    occluder : Occluder, optional
        The card in front of the board; none by default.
    margin_px : float
        Room kept from the image's border and from the occluder's edge, pixels (≥ 0).
    corners : ndarray, shape (N, 2), optional
        The corners' images (pixels, through the lens) when the caller has them (a truth's ``corners``);
        by default projected here.

    Returns
    -------
    ndarray of bool, shape (N,)
        In the frame by ``margin_px`` and (with an occluder) ``margin_px`` clear of its rectangle in the
        pinhole image.
    """
    if not is_finite_number(margin_px) or margin_px < 0:
        raise ValueError(f"expected margin_px to be a finite number ≥ 0, found {margin_px!r}")
    object_points = target.corners()
    pixels = project(object_points, pose, camera) if corners is None else np.asarray(corners, dtype=np.float64)
    visible = in_frame(pixels, camera, margin_px)
    if occluder is not None:
        pinhole = pixels if not camera.is_distorted else project(object_points, pose, camera.pinhole)
        visible &= ~occluder.hides(pinhole, margin_px)
    return visible
