"""The derivative of the expected image with respect to the pose (and the intrinsics), from the exact oracle.

The expected radiance of pixel p at parameters θ is the box-filtered image of the board
(:func:`checkerpose.render.oracle.oracle_image`): ``μ_p(θ) = Σ_regions L_region · area(polygon(θ) ∩ pixel p)``
plus the background. Each area is a piecewise-smooth function of the projected vertices (smooth where no vertex
crosses a pixel's side), so the oracle, noise-free, differentiates by central differences to ~1e-9 relative:

``∂μ/∂θ_k ≈ (μ(θ + h_k e_k) − μ(θ − h_k e_k)) / (2 h_k)``,

each step ``h_k`` chosen so that the board's image moves by :data:`STEP_MOTION_PX` at its fastest vertex (the
truncation error is of the order of the step squared, the rounding error ~1e-16 / 1e-3 of a pixel's value).

The parameters: ω, a small rotation applied on the left, ``R(ω) = exp([ω]×) · R`` (rad, about the camera axes),
and the translation t (mm) — :func:`checkerpose.projection.pose_jacobian`'s convention, so the bound's ω block is
the attitude error δθ of :func:`checkerpose.rotations.attitude_error` — and, optionally, the intrinsics fx, fy,
cx, cy (px).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.projection import pose_jacobian
from checkerpose.render.oracle import oracle_image, oracle_subdivisions
from checkerpose.render.scene import RenderSettings, target_window
from checkerpose.render.texture import texels_per_square
from checkerpose.rotations import matrix_from_rotation_vector
from checkerpose.visibility import Occluder

__all__ = [
    "INTRINSIC_PARAMETERS",
    "PARAMETER_UNITS",
    "POSE_PARAMETERS",
    "STEP_MOTION_PX",
    "ImageJacobian",
    "ImageModel",
    "check_parameters",
    "oracle_jacobian",
]

#: The pose parameters: the left-multiplied rotation ω (rad) and the translation t (mm).
POSE_PARAMETERS = ("omega_x", "omega_y", "omega_z", "t_x", "t_y", "t_z")
#: The intrinsics (px): ``f`` moves fx and fy together (one focal length, a square pixel).
INTRINSIC_PARAMETERS = ("f", "fx", "fy", "cx", "cy")
PARAMETER_UNITS = dict.fromkeys(POSE_PARAMETERS[:3], "rad") | dict.fromkeys(POSE_PARAMETERS[3:], "mm")
PARAMETER_UNITS |= dict.fromkeys(INTRINSIC_PARAMETERS, "px")

#: How far (pixels) a central-difference step moves the board's fastest vertex in the image.
STEP_MOTION_PX = 1e-3


@dataclass(frozen=True, eq=False)
class ImageModel:
    """Everything the expected (noise-free, box-filtered) radiance image depends on.

    Attributes
    ----------
    camera : Camera
        With or without lens distortion (through a lens the oracle's edges are polylines within
        :data:`~checkerpose.render.oracle.CHORD_TOLERANCE_PX` of the curves, their subdivision held fixed in
        ``subdivisions``).
    target : Target
    pose : Pose
        Target to camera, mm.
    dark, white, background : float
        The radiances the film sees: of the dark squares (and markers), of the white paper, behind the board
        (:attr:`~checkerpose.render.scene.RenderSettings.radiances`).
    occluder : Occluder, optional
        A card in front of the board: a fixed rectangle of the image, of its own radiance (pinhole only).
    subdivisions : (int, int), optional
        Through a lens: the oracle's chords per texel (rows' lines, columns' lines); default those it chooses at
        ``pose``, kept by :meth:`perturbed` so that nearby poses' images differ smoothly.
    """

    camera: Camera
    target: Target
    pose: Pose
    dark: float
    white: float
    background: float
    occluder: Occluder | None = None
    subdivisions: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.camera.is_distorted and self.occluder is not None:
            raise ValueError(
                "expected a pinhole camera with an occluder (through a lens its outline is curved), found the "
                f"{self.camera.model} lens distortion {list(self.camera.distortion)}"
            )
        if self.camera.is_distorted and self.subdivisions is None:
            subdivisions = oracle_subdivisions(self.camera, self.target, self.pose, texels_per_square(self.target))
            object.__setattr__(self, "subdivisions", subdivisions)
        for name in ("dark", "white", "background"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"expected the {name} radiance to be a non-negative finite number, found {value!r}")
        if not self.dark < self.white:
            raise ValueError(f"expected dark < white radiance, found dark {self.dark!r}, white {self.white!r}")

    @classmethod
    def from_settings(
        cls, camera: Camera, target: Target, pose: Pose, settings: RenderSettings, occluder: Occluder | None = None
    ) -> ImageModel:
        """The model of an image rendered with ``settings`` (its radiances; a uniform environment lights a
        Lambertian board uniformly, so environment lighting is a radiance too)."""
        dark, white, background = settings.radiances
        return cls(camera, target, pose, float(dark), float(white), float(background), occluder)

    def perturbed(self, parameter: str, delta: float) -> ImageModel:
        """This model with ``parameter`` (of :data:`POSE_PARAMETERS` or :data:`INTRINSIC_PARAMETERS`) moved by
        ``delta`` (its unit: :data:`PARAMETER_UNITS`)."""
        if parameter in POSE_PARAMETERS:
            k = POSE_PARAMETERS.index(parameter)
            if k < 3:
                omega = np.zeros(3)
                omega[k] = delta
                pose = Pose(matrix_from_rotation_vector(omega) @ self.pose.R, self.pose.t)
            else:
                t = np.array(self.pose.t, dtype=np.float64)
                t[k - 3] += delta
                pose = Pose(self.pose.R, t)
            return replace(self, pose=pose)
        if parameter in INTRINSIC_PARAMETERS:
            camera = self.camera
            values = {name: getattr(camera, name) for name in ("fx", "fy", "cx", "cy")}
            for name in ("fx", "fy") if parameter == "f" else (parameter,):
                values[name] += delta
            return replace(self, camera=replace(camera, **values))
        raise ValueError(f"expected a parameter in {list(POSE_PARAMETERS + INTRINSIC_PARAMETERS)}, found {parameter!r}")

    def window(self, margin_px: int) -> tuple[int, int, int, int]:
        """The pixels (x, y, width, height) a change of the parameters can change: the board's image plus
        ``margin_px``, clipped to the image (a card in front is fixed in the image: it only hides)."""
        return target_window(self.camera, self.target, self.pose, int(margin_px))

    def image(self, window: tuple[int, int, int, int]) -> NDArray[np.float64]:
        """The expected radiance on ``window``, shape (height, width): the exact oracle."""
        return oracle_image(
            self.camera,
            self.target,
            self.pose,
            self.dark,
            self.white,
            self.background,
            texels_per_square(self.target),
            window=window,
            occluder=self.occluder,
            subdivisions=self.subdivisions,
        )


@dataclass(frozen=True, eq=False)
class ImageJacobian:
    """The expected image and its derivatives on a window.

    Attributes
    ----------
    mean : ndarray, shape (h, w)
        The expected radiance.
    jacobian : ndarray, shape (h, w, P)
        ∂radiance/∂parameter, radiance per rad, mm or px (:data:`PARAMETER_UNITS`).
    parameters : tuple of str
        The P parameters, in the order of the last axis.
    window : (x, y, w, h)
        Where the arrays sit in the image, pixels.
    method : {"oracle", "mitsuba"}
        How the derivatives were found.
    """

    mean: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    parameters: tuple[str, ...]
    window: tuple[int, int, int, int]
    method: str


def _steps(model: ImageModel, parameters: tuple[str, ...]) -> NDArray[np.float64]:
    """The central-difference step of each parameter: the one that moves the board's fastest outline corner by
    :data:`STEP_MOTION_PX` in the image (pose: the analytic pose Jacobian; intrinsics: ∂u/∂fx = x/z, ∂u/∂cx = 1)."""
    w, h = model.target.size_mm
    outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2], [0.0, 0.0]])
    pose_speed = np.abs(pose_jacobian(outline, model.pose, model.camera)).max(axis=0)  # px per rad | mm
    normalised = model.camera.normalise(model.camera.project(model.pose.apply(outline)))
    speeds = dict(zip(POSE_PARAMETERS, pose_speed, strict=True)) | {
        "f": np.abs(normalised).max(),
        "fx": np.abs(normalised[:, 0]).max(),
        "fy": np.abs(normalised[:, 1]).max(),
        "cx": 1.0,
        "cy": 1.0,
    }
    # never a step the image cannot take: at most 1e-4 rad, 1e-4 of the board's nearest depth, 1e-4 of the focal
    # length (a board so far that these bind changes its image by less than STEP_MOTION_PX: it is then undetermined)
    depth = float(model.pose.apply(outline)[:, 2].min())
    largest = dict.fromkeys(POSE_PARAMETERS[:3], 1e-4) | dict.fromkeys(POSE_PARAMETERS[3:], 1e-4 * depth)
    largest |= dict.fromkeys(INTRINSIC_PARAMETERS, 1e-4 * min(model.camera.fx, model.camera.fy))
    return np.array([min(STEP_MOTION_PX / max(speeds[name], 1e-300), largest[name]) for name in parameters])


def check_parameters(parameters: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``parameters`` as a tuple, each a known one and none twice.

    Raises
    ------
    ValueError
    """
    parameters = tuple(parameters)
    known = POSE_PARAMETERS + INTRINSIC_PARAMETERS
    unknown = [p for p in parameters if p not in known]
    if unknown or not parameters or len(set(parameters)) != len(parameters):
        raise ValueError(
            f"expected distinct parameters from {list(known)}, found {list(parameters)}"
            + (f" (unknown: {unknown})" if unknown else "")
        )
    if "f" in parameters and {"fx", "fy"} & set(parameters):
        raise ValueError(f"expected either f or fx/fy (f moves both), found {list(parameters)}")
    return parameters


def oracle_jacobian(
    model: ImageModel,
    parameters: tuple[str, ...] = POSE_PARAMETERS,
    window: tuple[int, int, int, int] | None = None,
    margin_px: int = 8,
) -> ImageJacobian:
    """The expected radiance and its derivatives by central differences of the exact oracle.

    Parameters
    ----------
    model : ImageModel
    parameters : tuple of str
        Of :data:`POSE_PARAMETERS` and :data:`INTRINSIC_PARAMETERS`.
    window : (x, y, w, h), optional
        Default: :meth:`ImageModel.window` with ``margin_px`` (outside it every derivative is zero).
    margin_px : int

    Returns
    -------
    ImageJacobian
        ``method`` "oracle".
    """
    parameters = check_parameters(parameters)
    if model.occluder is not None and set(parameters) & set(INTRINSIC_PARAMETERS):
        raise ValueError(
            "expected pose parameters only with an occluder (its card is placed through the intrinsics, so moving "
            f"them moves it), found {list(parameters)}"
        )
    window = model.window(margin_px) if window is None else tuple(int(v) for v in window)
    mean = model.image(window)
    jacobian = np.empty(mean.shape + (len(parameters),))
    for k, (name, step) in enumerate(zip(parameters, _steps(model, parameters), strict=True)):
        forward = model.perturbed(name, step).image(window)
        backward = model.perturbed(name, -step).image(window)
        jacobian[..., k] = (forward - backward) / (2.0 * step)
    return ImageJacobian(mean, jacobian, parameters, window, "oracle")
