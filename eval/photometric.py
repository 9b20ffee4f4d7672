"""The photometric Cramér–Rao bound: the least pose covariance any detector + estimator can reach on an image.

The corner-based bound (:mod:`checkerpose.eval.crlb`) starts from corner positions with an assumed σ: it bounds
the estimator. The pixels set the real limit. Every raw pixel p is a noisy reading of its expected value μ_p(θ),
a function of the pose θ = (ω, t) (and, optionally, of the intrinsics): the exact box-filtered image of the board
(:mod:`checkerpose.render.image_jacobian`) through the sensor chain's linear part — vignetting, the PSF,
exposure, the colour filter, full scale (:meth:`~checkerpose.render.sensor.SensorModel.linear_response`). Its noise
is shot noise (Poisson electrons), read noise and quantisation, independent from pixel to pixel, of variance
σ_p² (:meth:`~checkerpose.render.sensor.SensorModel.raw_variance`). With J = ∂μ/∂θ, the Fisher information of
the image is

``I = Jᵀ Σ⁻¹ J = Σ_p  J_pᵀ J_p / σ_p²``

(for Poisson counts this mean-only information is exact; a Gaussian of the same mean and variance would add a
term in ∂σ_p²/∂θ, smaller by 1/(2·electrons), that the Poisson reading does not have), and no unbiased
estimator of θ from that image has a covariance below ``C = I⁻¹`` — on average over the noise. Its rotation
block gives the expected mean attitude error E‖δω‖ of an efficient pipeline, the photometric
``photometric_crlb_rot_deg``.

The bound is that of the **raw** image (the mosaic under a colour filter): demosaicing, the tone curve and JPEG
are functions of it, and processing cannot add information (the data-processing inequality), so it is a lower
bound for the sensor image of every chain.

Where the model does not hold, the bound is refused with its reason (:class:`UnmodelledImage`): a sensor without
noise (its image is deterministic) or with noise under half a DN before rounding (rounding is then not noise), motion
blur or defocus (not in the oracle), a filter other than the box, pixels the pose changes near full scale (or near
black with read noise: clipping breaks the noise model), a card under environment lighting or through a lens, a
board out of view, records that do not say what the pixels are.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.eval.crlb import SAMPLES, cramer_rao_bound, expected_norm
from checkerpose.io import is_finite_number, read_json
from checkerpose.render.image_jacobian import (
    INTRINSIC_PARAMETERS,
    POSE_PARAMETERS,
    ImageJacobian,
    ImageModel,
    check_parameters,
    oracle_jacobian,
)
from checkerpose.render.scene import CheckerScene, RenderSettings, target_window
from checkerpose.render.sensor import SensorModel
from checkerpose.render.texture import texels_per_square
from checkerpose.visibility import Occluder, visible_corners

__all__ = [
    "DERIVATIVES",
    "SATURATION_SIGMAS",
    "PhotometricBound",
    "UnmodelledImage",
    "bound_from_jacobian",
    "photometric_bound",
    "photometric_bound_from_records",
    "window_margin_px",
]

#: The two ways to the derivatives: the exact oracle (the product path) and Mitsuba's differentiable rendering.
DERIVATIVES = ("oracle", "mitsuba")
#: A pixel whose mean is within this many standard deviations of 0 or of full scale is clipped too often for the
#: Gaussian model: the bound is refused.
SATURATION_SIGMAS = 4.0
#: The draws for the expected mean errors a caller may ask for (relative precision ≈ 0.5/√samples).
MIN_SAMPLES, MAX_SAMPLES = 100, 10_000_000
NO_NOISE = "the sensor has no noise (no full well): its image is deterministic, and a Gaussian bound says nothing"
#: Below this noise before rounding (DN) rounding is not noise-like: Widrow's condition — the Gaussian's
#: characteristic function at the rounding's frequency, exp(−2π²σ²), is 0.7 % at σ = 0.5 DN, so the additive
#: 1/12 DN² model holds to ~1 % above it.
QUANTISATION_SIGMA_DN = 0.5
#: The largest share of the information allowed in such pixels.
QUANTISATION_SHARE = 0.05
#: The largest condition number accepted of the information scaled to a unit diagonal (the correlation form, free
#: of the parameters' units): beyond it the image does not determine θ.
MAX_CONDITION = 1e8


class UnmodelledImage(ValueError):
    """The bound cannot be trusted for this image; the message says why (a recorded reason, not a number)."""


@dataclass(frozen=True, eq=False)
class PhotometricBound:
    """The photometric Cramér–Rao bound of one image.

    Attributes
    ----------
    parameters : tuple of str
        The P parameters: the pose's six (ω rad, t mm), then any intrinsics (px).
    information : ndarray, shape (P, P)
        ``Jᵀ Σ⁻¹ J`` of the raw image.
    covariance : ndarray, shape (P, P)
        Its inverse: the bound.
    rotation_std_deg : ndarray, shape (3,)
        Standard deviations of the rotation about the camera x, y, z axes, degrees.
    translation_std_mm : ndarray, shape (3,)
    mean_attitude_error_deg : float
        E‖δω‖ of an efficient pipeline, degrees (the column ``photometric_crlb_rot_deg``).
    mean_translation_error_mm : float
        E‖δt‖ of an efficient pipeline, mm.
    information_map : ndarray, shape (H, W), float32
        Each pixel's share of the information, ``trace(C · I_p) / P`` with ``I_p = J_pᵀ J_p / σ_p²``: it sums
        to 1 over the image and does not depend on the parameters' units (zero outside ``window``).
    corner_equivalent_sigma_px : float or None
        The corner noise σ (px per coordinate) at which the corner-based CRLB of the corners in view equals this
        bound's mean attitude error: what a perfect corner detector's σ would be on this image. None when the
        corners in view do not determine the pose (the pixels may: edges, the outline), and when intrinsics are
        estimated too (the two bounds would not have the same unknowns).
    window : (x, y, w, h)
        The pixels the parameters change (with the PSF's reach), pixels.
    method : {"oracle", "mitsuba"}
        How the derivatives were found.
    """

    parameters: tuple[str, ...]
    information: NDArray[np.float64]
    covariance: NDArray[np.float64]
    rotation_std_deg: NDArray[np.float64]
    translation_std_mm: NDArray[np.float64]
    mean_attitude_error_deg: float
    mean_translation_error_mm: float
    information_map: NDArray[np.float32]
    corner_equivalent_sigma_px: float | None
    window: tuple[int, int, int, int]
    method: str

    def efficiency(self, mean_attitude_error_deg: float) -> float:
        """A pipeline's mean attitude error over this bound (1 is the most the pixels allow)."""
        return float(mean_attitude_error_deg / self.mean_attitude_error_deg)

    def to_dict(self) -> dict:
        """The scalars and the standard deviations, JSON-ready (not the map)."""
        return {
            "parameters": list(self.parameters),
            "method": self.method,
            "mean_attitude_error_deg": self.mean_attitude_error_deg,
            "mean_translation_error_mm": self.mean_translation_error_mm,
            "rotation_std_deg": self.rotation_std_deg.tolist(),
            "translation_std_mm": self.translation_std_mm.tolist(),
            "corner_equivalent_sigma_px": self.corner_equivalent_sigma_px,
            "window": list(self.window),
        }


def window_margin_px(sensor: SensorModel) -> int:
    """The window's margin: the renderer's crop margin and twice the PSF's reach (scipy truncates it at 4 σ): a
    changing pixel's derivative reaches 4 σ out, and its mean sees 4 σ further."""
    return 9 + 2 * int(np.ceil(4.0 * sensor.blur_sigma_px))


def _check_clipping(sensor: SensorModel, mean_dn: NDArray, sigma: NDArray, changing: NDArray[np.bool_]) -> None:
    """Refuse pixels the parameters change whose noise reaches a clip: full scale, or 0 where read noise (a
    Gaussian) can take the count below it (Poisson electrons alone never go below 0)."""
    bright = changing & (mean_dn > sensor.max_dn - SATURATION_SIGMAS * sigma)
    if np.any(bright):
        raise UnmodelledImage(
            f"{int(bright.sum())} pixels the pose changes are within {SATURATION_SIGMAS:g} σ of full scale: "
            "clipping breaks the Gaussian noise model (lower the exposure)"
        )
    dark = changing & (mean_dn < SATURATION_SIGMAS * sigma) if sensor.read_noise_e > 0 else np.zeros(1, bool)
    if np.any(dark):
        raise UnmodelledImage(
            f"{int(dark.sum())} pixels the pose changes are within {SATURATION_SIGMAS:g} σ of black with read noise: "
            "clipping at 0 breaks the Gaussian noise model (raise the exposure or the dark squares' radiance)"
        )


def _corner_equivalent_sigma(
    mean_rotation_deg: float,
    camera: Camera,
    target: Target,
    pose: Pose,
    occluder: Occluder | None,
    seed: int,
    samples: int,
) -> float | None:
    """The corner σ at which the corner-based CRLB of the corners in view equals ``mean_rotation_deg``; None
    when the corners in view do not determine the pose (fewer than four, or on one line)."""
    in_view = visible_corners(camera, target, pose, occluder=occluder)
    try:
        unit = cramer_rao_bound(target.corners()[in_view], pose, camera, 1.0, seed, samples).mean_attitude_error_deg
    except ValueError:  # the corners in view do not determine the pose: the pixels still may
        return None
    return mean_rotation_deg / unit


def bound_from_jacobian(
    derivatives: ImageJacobian,
    sensor: SensorModel,
    camera: Camera,
    target: Target,
    pose: Pose,
    occluder: Occluder | None = None,
    seed: int = 0,
    samples: int = SAMPLES,
) -> PhotometricBound:
    """The bound from the radiance image's derivatives, through the sensor's chain.

    Parameters
    ----------
    derivatives : ImageJacobian
        The expected radiance and its derivatives on a window whose border the PSF does not reach past.
    sensor : SensorModel
    camera, target, pose
        For the map's size, and the corner-equivalent σ (the corners in view).
    occluder : Occluder, optional
        Hides corners (for the corner-equivalent σ).
    seed, samples
        The sampling of the expected mean errors (:func:`checkerpose.eval.crlb.expected_norm`).

    Raises
    ------
    UnmodelledImage
        A sensor without noise, pixels near saturation, or an image that does not determine the parameters.
    """
    if sensor.full_well_e is None:
        raise UnmodelledImage(NO_NOISE)
    window = derivatives.window
    mean_dn = sensor.expected_raw(derivatives.mean, camera, window)
    jacobian_dn = sensor.linear_response(derivatives.jacobian, camera, window)
    variance = sensor.raw_variance(mean_dn)
    sigma = np.sqrt(variance)
    changing = np.any(jacobian_dn != 0.0, axis=-1)
    _check_clipping(sensor, mean_dn, sigma, changing)
    flat = jacobian_dn.reshape(-1, jacobian_dn.shape[-1]) / sigma.reshape(-1, 1)
    # numpy's own loops, not BLAS: the same sum in the same order at any thread count (run's rows are the same
    # bytes at any number of workers)
    information = np.einsum("pi,pj->ij", flat, flat, optimize=False)
    scale = 1.0 / np.sqrt(np.clip(np.diag(information), 1e-300, None))
    condition = np.linalg.cond(information * np.outer(scale, scale))
    if not condition < MAX_CONDITION:
        raise UnmodelledImage(
            f"the image does not determine the {len(derivatives.parameters)} parameters "
            f"{list(derivatives.parameters)} (Fisher information of scaled condition {condition:.3g}; one view of a "
            "plane determines the pose and at most two intrinsics)"
        )
    covariance = np.linalg.inv(information)
    covariance = 0.5 * (covariance + covariance.T)
    rotation_unit = covariance[:3, :3]
    share = np.einsum("ij,jk,ik->i", flat, covariance, flat) / len(derivatives.parameters)
    # rounding is noise-like (of variance 1/12 DN²) only where the noise before it spans a digital number or more:
    # below ~0.5 DN the image is nearly deterministic and the variance model, hence the bound, does not hold
    below = (variance - 1.0 / 12.0 < QUANTISATION_SIGMA_DN**2).reshape(-1)
    if share[below].sum() > QUANTISATION_SHARE:
        raise UnmodelledImage(
            f"{share[below].sum():.0%} of the information is in pixels whose noise before rounding is under "
            f"{QUANTISATION_SIGMA_DN:g} DN: there rounding is not noise-like and the bound's noise model does not "
            "hold (more bits, or a noisier sensor)"
        )
    information_map = np.zeros((camera.height, camera.width), dtype=np.float32)
    x, y, w, h = window
    information_map[y : y + h, x : x + w] = share.reshape(h, w)
    mean_rotation = float(np.degrees(expected_norm(rotation_unit, seed, samples)))
    corner_equivalent = None
    if len(derivatives.parameters) == len(POSE_PARAMETERS):  # with intrinsics the two bounds' unknowns differ
        corner_equivalent = _corner_equivalent_sigma(mean_rotation, camera, target, pose, occluder, seed, samples)
    return PhotometricBound(
        parameters=tuple(derivatives.parameters),
        information=information,
        covariance=covariance,
        rotation_std_deg=np.degrees(np.sqrt(np.diag(covariance)[:3])),
        translation_std_mm=np.sqrt(np.diag(covariance)[3:6]),
        mean_attitude_error_deg=mean_rotation,
        mean_translation_error_mm=expected_norm(covariance[3:6, 3:6], seed + 1, samples),
        information_map=information_map,
        corner_equivalent_sigma_px=corner_equivalent,
        window=window,
        method=derivatives.method,
    )


def _image_derivatives(
    model: ImageModel, sensor: SensorModel, parameters: tuple[str, ...], derivatives: str, spp: int, seed: int
) -> ImageJacobian:
    """The radiance derivatives by ``derivatives`` on the model's window with the PSF's margin."""
    if derivatives not in DERIVATIVES:
        raise ValueError(f"expected derivatives in {list(DERIVATIVES)}, found {derivatives!r}")
    window = model.window(window_margin_px(sensor))
    if derivatives == "oracle":
        return oracle_jacobian(model, parameters, window=window)
    from checkerpose.render.ad_jacobian import mitsuba_jacobian

    return mitsuba_jacobian(model, parameters, window=window, spp=spp, seed=seed)


def _check_settings(settings: RenderSettings, motion: Any = None, occluder: Occluder | None = None) -> None:
    """Refuse what the image model does not hold: defocus, motion blur, a filter other than the box, a card under
    environment lighting (it shades the board around it)."""
    if settings.aperture_radius_mm > 0:
        raise UnmodelledImage(
            f"the image is defocused (a thin lens of aperture radius {settings.aperture_radius_mm:g} mm): the "
            "image model is a pinhole's"
        )
    if motion is not None and not isinstance(motion, dict):
        raise UnmodelledImage(f"the truth's motion record is not an object (found {type(motion).__name__})")
    if isinstance(motion, dict) and not {"velocity_mm_s", "angular_deg_s"} <= set(motion):
        raise UnmodelledImage(
            f"the truth's motion record is not understood: expected velocity_mm_s and angular_deg_s, found keys "
            f"{sorted(motion)}"
        )
    if motion is not None and not _is_still(motion):
        raise UnmodelledImage("the image has motion blur: the image model is of a still board")
    if settings.rfilter != "box":
        raise UnmodelledImage(
            f"the image was rendered with the {settings.rfilter!r} reconstruction filter: the image model is the "
            "box filter's (pixel-area integration)"
        )
    if occluder is not None and settings.lighting != "emissive":
        raise UnmodelledImage(
            f"an occluder under {settings.lighting} lighting shades the board around it: the image model holds for "
            "an emissive board only"
        )


def _is_still(motion: Any) -> bool:
    """Whether a truth's ``motion`` record (an object) is of a board at rest (no velocity, no turn)."""
    values = [*motion.get("velocity_mm_s", [None]), *motion.get("angular_deg_s", [None])]
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and v == 0 for v in values)


def _model(source: Any, pose: Pose | None, camera: Camera | None, occluder: Occluder | None) -> ImageModel:
    """The image model of a scene (at ``pose``) or a model itself."""
    if isinstance(source, ImageModel):
        if pose is not None or camera is not None or occluder is not None:
            raise ValueError("expected no pose, camera or occluder with an ImageModel (it holds its own)")
        return source
    if isinstance(source, CheckerScene):
        if pose is None:
            raise ValueError("expected the pose of the board with a scene, found None")
        if camera is not None and (camera.width, camera.height) != (source.camera.width, source.camera.height):
            raise ValueError(
                f"expected a camera of the scene's size {source.camera.width}×{source.camera.height}, found "
                f"{camera.width}×{camera.height}"
            )
        _check_settings(source.settings, None, occluder)
        return _image_model(camera or source.camera, source.target, pose, source.settings, occluder)
    raise TypeError(f"expected a CheckerScene or an ImageModel, found {type(source).__name__}")


def _check_options(intrinsics: Any, seed: Any, samples: Any) -> None:
    """Refuse keyword values of the wrong kind before any work."""
    if isinstance(intrinsics, str) or not isinstance(intrinsics, (tuple, list)):
        raise TypeError(f"expected intrinsics to be a tuple of names (e.g. ('f',)), found {intrinsics!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"expected seed to be a non-negative integer, found {seed!r}")
    if (
        isinstance(samples, bool)
        or not isinstance(samples, (int, np.integer))
        or not MIN_SAMPLES <= samples <= MAX_SAMPLES
    ):
        raise ValueError(
            f"expected samples (draws for the expected mean errors) to be an integer in [{MIN_SAMPLES:,}, "
            f"{MAX_SAMPLES:,}], found {samples!r}"
        )


def _check_in_view(model: ImageModel) -> None:
    """Refuse a board the image model cannot draw: behind the camera, out of view, past a fold of the lens."""
    try:
        target_window(model.camera, model.target, model.pose, 0)
    except ValueError as error:
        raise UnmodelledImage(f"the board is not in a modelled view: {error}") from None


def _image_model(
    camera: Camera, target: Target, pose: Pose, settings: RenderSettings, occluder: Occluder | None
) -> ImageModel:
    """:meth:`ImageModel.from_settings`, its refusals of the image as reasons."""
    if camera.is_distorted and occluder is not None:
        raise UnmodelledImage("the card's outline through a lens is curved: the image model has it for a pinhole only")
    model = ImageModel.from_settings(camera, target, pose, settings, occluder)
    _check_in_view(model)
    return model


def photometric_bound(
    source: Any,
    pose: Pose | None = None,
    camera: Camera | None = None,
    sensor: SensorModel | None = None,
    *,
    derivatives: str = "oracle",
    intrinsics: tuple[str, ...] = (),
    occluder: Occluder | None = None,
    spp: int = 256,
    seed: int = 0,
    samples: int = SAMPLES,
) -> PhotometricBound:
    """The photometric Cramér–Rao bound of the image of a board at ``pose``.

    Parameters
    ----------
    source : Item, CheckerScene, ImageModel, dict, str or Path
        An item of a dataset (:class:`checkerpose.eval.items.Item`, its truth's records), a scene (its camera,
        target and render settings; then ``pose`` and ``sensor`` are needed), an image model
        (its own pose; ``sensor`` needed), or a ground-truth document as ``render`` and ``generate`` write it, or
        the path of its JSON file (every argument read from it).
    pose : Pose, optional
        The true pose (with a scene).
    camera : Camera, optional
        Default: the scene's (or the model's). Must be of the scene's size.
    sensor : SensorModel, optional
        The sensor chain (a truth document's by default).
    derivatives : {"oracle", "mitsuba"}
        The exact oracle's central differences (the product path) or Mitsuba's forward-mode differentiable
        rendering (:mod:`checkerpose.render.ad_jacobian`, at ``spp`` samples per pixel, seeded by ``seed``).
    intrinsics : tuple of str
        Intrinsics estimated from the image too (of :data:`~checkerpose.render.image_jacobian.INTRINSIC_PARAMETERS`:
        ``f``, or ``fx``/``fy``, ``cx``, ``cy``): the pose block of the larger bound (a camera calibrated on the
        same image). One view of a plane determines at most two of them (its homography has 8 degrees of
        freedom, the pose 6): more are refused as an undetermined image.
    occluder : Occluder, optional
        A card in front of the board (with a scene or a model; a truth document names its own).
    spp, seed
        Mitsuba's samples per pixel and seed (``derivatives="mitsuba"``); ``seed`` also seeds the sampling of
        the expected mean errors.
    samples : int
        Draws for the expected mean errors.

    Returns
    -------
    PhotometricBound

    Raises
    ------
    UnmodelledImage
        Where the bound cannot be trusted (the module docstring); the message is the reason.
    ValueError
        Missing or inconsistent arguments.
    """
    from checkerpose.eval.items import Item

    _check_options(intrinsics, seed, samples)
    options = dict(derivatives=derivatives, intrinsics=intrinsics, spp=spp, seed=seed, samples=samples)
    if isinstance(source, (Item, dict, str, Path)):
        given = [
            name
            for name, value in (("pose", pose), ("camera", camera), ("sensor", sensor), ("occluder", occluder))
            if value is not None
        ]
        if given:
            raise ValueError(f"expected no {', '.join(given)} with an item or a truth document (it holds its own)")
    if isinstance(source, Item):
        if source.pose is None or source.camera is None or source.target is None:
            raise UnmodelledImage("the item has no ground truth (a photograph?): the image model needs the true pose")
        records = source.sensor, source.render, source.motion
        return photometric_bound_from_records(
            source.camera, source.target, source.pose, *records, source.occluder, **options
        )
    if isinstance(source, (str, Path)):
        source, where = read_json(source, "a truth JSON"), str(source)
    else:
        where = "the truth document"
    if isinstance(source, dict):
        from checkerpose.truth import parse_truth

        truth = parse_truth(source, where)
        records = source.get("sensor"), source.get("render"), source.get("motion")
        return photometric_bound_from_records(
            truth.camera, truth.target, truth.pose, *records, truth.occluder, **options
        )
    if not isinstance(source, (ImageModel, CheckerScene)):
        raise TypeError(
            "expected an Item, a CheckerScene, an ImageModel, a truth document (dict) or its path, found "
            f"{type(source).__name__}"
        )
    if not isinstance(sensor, SensorModel):
        raise TypeError(f"expected the sensor model (a SensorModel), found {type(sensor).__name__}")
    if pose is not None and not isinstance(pose, Pose):
        raise TypeError(f"expected the pose to be a Pose, found {type(pose).__name__}")
    model = _model(source, pose, camera, occluder)
    _check_in_view(model)
    if sensor.full_well_e is None:  # before any derivative is computed
        raise UnmodelledImage(NO_NOISE)
    parameters = check_parameters(POSE_PARAMETERS + tuple(intrinsics))
    if not set(parameters[6:]) <= set(INTRINSIC_PARAMETERS):
        raise ValueError(f"expected intrinsics from {list(INTRINSIC_PARAMETERS)}, found {list(intrinsics)}")
    image = _image_derivatives(model, sensor, parameters, derivatives, spp, seed)
    return bound_from_jacobian(image, sensor, model.camera, model.target, model.pose, model.occluder, seed, samples)


#: The entries of a truth's ``sensor`` and ``render`` records that say how its files were written (and the window
#: rendered), not what the pixels are: ignored by the bound. Any other key that is not a field of the models is
#: refused — it could be a term of the image the bound does not know.
FILE_KEYS = {
    "sensor": {"format", "png_shift", "image_bits", "raw_png_shift"},
    "render": {"texels_per_square", "window", "spp", "sampler", "crop", "crop_margin_px"},
}
#: The keys every record must have: those that set the radiances and the noise (the others default to the chain's
#: values from before they existed — a truth written then had them).
REQUIRED_KEYS = {
    "sensor": ("blur_sigma_px", "exposure", "full_well_e", "read_noise_e", "bits"),
    "render": ("lighting", "black", "white", "background", "rfilter", "aperture_radius_mm"),
}


#: The keys whose values must be numbers (the models check their ranges).
NUMBER_KEYS = {
    "sensor": ("blur_sigma_px", "exposure", "full_well_e", "read_noise_e"),
    "render": ("black", "white", "background", "environment", "aperture_radius_mm"),
}


def _record_fields(kind: str, model: type, record: Any) -> dict:
    """The model's fields of a truth's ``kind`` record, refused where keys are missing or unknown."""
    if record is not None and not isinstance(record, dict):
        raise UnmodelledImage(f"the truth's {kind} record is not an object (found {type(record).__name__})")
    if not record:
        what = (
            "sensor model: the image's noise is" if kind == "sensor" else "render settings: the board's radiances are"
        )
        raise UnmodelledImage(f"the truth records no {what} unknown")
    names = {field.name for field in fields(model)}
    missing = [key for key in REQUIRED_KEYS[kind] if key not in record]
    if kind == "render" and record.get("lighting") == "environment" and "environment" not in record:
        missing.append("environment")
    unknown = sorted(set(record) - names - FILE_KEYS[kind])
    for key in NUMBER_KEYS[kind]:
        value = record.get(key)
        if key in record and not (value is None and key == "full_well_e") and not is_finite_number(value):
            raise UnmodelledImage(
                f"the truth's {kind} record is not understood: expected {key} to be a number, found {value!r} "
                f"({type(value).__name__})"
            )
    if missing or unknown:
        raise UnmodelledImage(
            f"the truth's {kind} record is not understood: "
            + "; ".join(
                part
                for part in (f"missing {missing}" if missing else "", f"unknown keys {unknown}" if unknown else "")
                if part
            )
        )
    return {key: value for key, value in record.items() if key in names}


def photometric_bound_from_records(
    camera: Camera,
    target: Target,
    pose: Pose,
    sensor_record: dict,
    render_record: dict,
    motion_record: dict | None = None,
    occluder: Occluder | None = None,
    **options: Any,
) -> PhotometricBound:
    """The bound of a generated item from its truth's records: ``sensor`` (:meth:`SensorModel.to_dict`),
    ``render`` (:meth:`RenderSettings.to_dict`) and ``motion`` as written.

    ``options`` are :func:`photometric_bound`'s keywords (``derivatives``, ``intrinsics``, ``spp``, ``seed``,
    ``samples``).

    Raises
    ------
    UnmodelledImage
        Records missing or not understood (a key missing that sets the radiances or the noise, an unknown key, a
        texel count other than the board's), or what :func:`photometric_bound` refuses.
    """
    sensor_fields = _record_fields("sensor", SensorModel, sensor_record)
    render_fields = _record_fields("render", RenderSettings, render_record)
    try:
        sensor = SensorModel(**sensor_fields)
        settings = RenderSettings(**render_fields)
    except (TypeError, ValueError) as error:
        raise UnmodelledImage(f"the truth's sensor or render record is not understood: {error}") from None
    recorded_texels = render_record.get("texels_per_square")
    if recorded_texels is not None and recorded_texels != texels_per_square(target):
        raise UnmodelledImage(
            f"the truth's render record has {recorded_texels!r} texels per square, the board's texture "
            f"{texels_per_square(target)}: the image is not of the board the model draws"
        )
    _check_settings(settings, motion_record, occluder)
    model = _image_model(camera, target, pose, settings, occluder)
    return photometric_bound(model, sensor=sensor, **options)
