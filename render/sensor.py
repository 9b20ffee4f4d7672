"""The sensor model: a camera's chain from the linear radiance image to the image the detectors read.

In this physical order, every step a field of :class:`SensorModel` (seeded: the same seed gives the
same images; every field is recorded with the image by :meth:`SensorModel.to_dict`):

1. vignetting (``vignetting``, ``vignetting_falloff``): the lens' natural cos⁴ falloff and an extra
   radial falloff, gains ≤ 1 per pixel — they need the camera's intrinsics;
2. the Gaussian PSF (``blur_sigma_px``);
3. exposure (``exposure``): radiance → fraction of the full well;
4. the colour filter array (``bayer``, ``bayer_gains``): each pixel sees its channel's sensitivity ×
   the radiance;
5. Poisson shot noise on the electrons and Gaussian read noise (``full_well_e``, ``read_noise_e``);
6. quantisation to ``bits``: **the raw image** (the mosaic when ``bayer`` is set);
7. demosaicing through OpenCV (``demosaic``) and white balance (÷ ``bayer_gains``), then grey;
8. the tone curve (``tone``: linear keeps ``bits``; sRGB, IEC 61966-2-1, quantises to 8 bits);
9. JPEG at ``jpeg_quality`` (OpenCV's encoder and decoder): **the sensor image**.

With the fields of steps 1, 4, 7, 8 and 9 at their defaults the chain is the one this module always
had (PSF, exposure, noise, quantisation), bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from checkerpose.io import Argument, WordedValueError

if TYPE_CHECKING:
    from checkerpose import Camera

__all__ = [
    "BAYER_PATTERNS",
    "DEMOSAIC_METHODS",
    "GREY_WEIGHTS_RGB",
    "MAX_BLUR_FRACTION",
    "NOISE_LEVELS",
    "TONE_CURVES",
    "VIGNETTING_MODELS",
    "SensorImages",
    "SensorModel",
    "srgb_encode",
    "vignetting_gain",
]

#: The largest PSF σ allowed, as a fraction of the image's shorter side. A σ of a tenth of the image
#: is far beyond any lens (it erases every square of a board that fills the view) and keeps the
#: Gaussian filter's cost (a kernel of 8σ + 1 taps per axis) bounded; larger σ is refused.
MAX_BLUR_FRACTION = 0.1
# from_names' blur, named in messages (checkerpose.io.WordedError); a command's option may word it.
_BLUR = Argument("blur")

#: The largest exposure (full-well fraction per unit radiance): 10⁶ saturates any scene a million times
#: over, and keeps the electron counts within what a Poisson draw takes.
MAX_EXPOSURE = 1e6

#: Named noise levels: (full well in electrons, read noise in electrons); "none" has no noise.
NOISE_LEVELS: dict[str, tuple[float | None, float]] = {
    "none": (None, 0.0),
    "low": (20_000.0, 5.0),
    "high": (5_000.0, 20.0),
}

VIGNETTING_MODELS = ("none", "cos4")
#: Colour filter arrays, named by the 2×2 tile read row by row from the image's top-left pixel (0, 0):
#: "RGGB" has red at (row 0, column 0), green at (0, 1) and (1, 0), blue at (1, 1).
BAYER_PATTERNS = ("none", "RGGB", "BGGR", "GRBG", "GBRG")
DEMOSAIC_METHODS = ("bilinear", "edge_aware")
TONE_CURVES = ("linear", "srgb")
#: Grey from white-balanced colour: Rec. 601 luma weights (R, G, B), those of OpenCV's COLOR_BGR2GRAY
#: and of :func:`checkerpose.eval.items.read_image` for a colour file.
GREY_WEIGHTS_RGB = (0.299, 0.587, 0.114)

# OpenCV names its Bayer codes by the second row's second and third pixels (BayerBG is the RGGB tile);
# verified in tests/test_sensor_chain.py by demosaicing mosaics of known colours.
_OPENCV_BAYER = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}


def _bayer_code(pattern: str, method: str) -> int:
    """OpenCV's COLOR_Bayer??2BGR[_EA] code for ``pattern`` and ``method``."""
    import cv2

    suffix = "_EA" if method == "edge_aware" else ""
    return getattr(cv2, f"COLOR_Bayer{_OPENCV_BAYER[pattern]}2BGR{suffix}")


def srgb_encode(linear: NDArray) -> NDArray[np.float64]:
    """The sRGB transfer curve (IEC 61966-2-1): linear [0, 1] → encoded [0, 1].

    ``12.92 L`` for ``L ≤ 0.0031308``, else ``1.055 L^(1/2.4) − 0.055``; the input is clipped to [0, 1].
    """
    value = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(value <= 0.0031308, 12.92 * value, 1.055 * np.power(value, 1.0 / 2.4) - 0.055)


def vignetting_gain(camera: Camera, cos4: bool, falloff: float) -> NDArray[np.float64]:
    """The vignetting gain of every pixel centre, shape (height, width), values in (0, 1].

    With ``(x, y)`` the normalised coordinates of the ray through pixel centre (u, v) (u the column, v the
    row): ``((u − cx)/fx, (v − cy)/fy)`` for a pinhole camera, and those of the undistorted ray
    (:meth:`~checkerpose.Camera.undistort_pixels`) for a camera with lens distortion, ``ρ² = x² + y²`` is
    tan² of the ray's off-axis angle θ, and

    * the natural falloff is ``cos⁴θ = 1 / (1 + ρ²)²`` (``cos4``; 1 otherwise);
    * the extra radial falloff is ``1 − a · (ρ / ρ_max)²``, ``a = falloff``, where ``ρ_max`` is the largest
      ρ of any pixel centre (for a pinhole camera: that of the corner farthest from the principal point):
      the gain is 1 − a there, so 0 ≤ a < 1 keeps every gain positive.

    The gain is the product, evaluated at the pixel centre (not averaged over the pixel).

    Raises
    ------
    ValueError
        If the lens model cannot be inverted at some pixel.
    """
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    pixels = np.stack([u, v], axis=-1)
    if camera.is_distorted:
        pixels, ok = camera.undistort_pixels(pixels)
        if not np.all(ok):
            raise ValueError(
                "expected the lens model to be invertible at every pixel for vignetting (the off-axis angle of "
                f"each pixel's ray), found it not at {int(np.size(ok) - np.count_nonzero(ok))} pixels"
            )
    normalised = camera.pinhole.normalise(pixels)
    rho2 = normalised[..., 0] ** 2 + normalised[..., 1] ** 2
    gain = 1.0 / (1.0 + rho2) ** 2 if cos4 else np.ones_like(rho2)
    if falloff > 0 and rho2.max() > 0:  # a one-pixel image at its principal point has no radius to fall along
        gain = gain * (1.0 - falloff * rho2 / rho2.max())
    return gain


@dataclass(frozen=True)
class SensorImages:
    """Every stage a :meth:`SensorModel.develop` keeps.

    Attributes
    ----------
    raw : ndarray, shape (H, W), uint16
        The raw image, digital numbers in [0, 2^bits − 1]: the Bayer mosaic when ``bayer`` is set (each
        pixel its own channel), else the grey sensor before any tone curve.
    colour : ndarray, shape (H, W, 3), float64, or None
        The demosaiced, white-balanced linear colour image in OpenCV's BGR order, fraction of full scale
        in [0, 1] (clipped at 1 after white balance, as a camera clips highlights); None without ``bayer``.
    image : ndarray, shape (H, W), uint16
        The sensor image the detectors read, digital numbers in [0, 2^image_bits − 1] (after the tone
        curve and JPEG).
    raw_bits, image_bits : int
        The bit depth of ``raw`` and of ``image``.
    jpeg : bytes or None
        The JPEG file ``image`` was decoded from (``jpeg_quality`` > 0), else None.
    """

    raw: NDArray[np.uint16]
    colour: NDArray[np.float64] | None
    image: NDArray[np.uint16]
    raw_bits: int
    image_bits: int
    jpeg: bytes | None = None


def _is_number(value: object) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class SensorModel:
    """Radiance → digital numbers, through the chain of the module docstring.

    Attributes
    ----------
    blur_sigma_px : float
        σ of the Gaussian PSF, pixels (0: none).
    exposure : float
        Fraction of the full well reached per unit radiance.
    full_well_e : float or None
        Full-well capacity in electrons; None disables shot noise.
    read_noise_e : float
        Standard deviation of the read noise, electrons (needs ``full_well_e``).
    bits : {8, 12, 16}
        Bit depth of the raw image (and of the sensor image with the linear tone curve).
    vignetting : {"none", "cos4"}
        The natural cos⁴ falloff of the off-axis angle (:func:`vignetting_gain`); needs the camera.
    vignetting_falloff : float
        0 ≤ a < 1: an extra radial gain ``1 − a · (ρ / ρ_max)²`` (:func:`vignetting_gain`); > 0 needs
        the camera.
    bayer : {"none", "RGGB", "BGGR", "GRBG", "GBRG"}
        The colour filter array (:data:`BAYER_PATTERNS`): the raw image is then its mosaic.
    bayer_gains : (float, float, float)
        Sensitivities (red, green, blue) of the filter's channels, > 0: a pixel of channel c sees
        ``gain_c ×`` the radiance (the scene is grey).
    demosaic : {"bilinear", "edge_aware"}
        OpenCV's bilinear (``COLOR_Bayer??2BGR``) or edge-aware (``…2BGR_EA``) demosaicing.
    tone : {"linear", "srgb"}
        The tone curve before the sensor image's quantisation: linear keeps ``bits``; sRGB
        (IEC 61966-2-1, :func:`srgb_encode`) quantises to 8 bits.
    jpeg_quality : int
        0: none; 1 … 100: the sensor image is JPEG-encoded and decoded at this quality (OpenCV), and is
        written as a .jpg. JPEG holds 8 bits: it needs ``tone="srgb"`` or ``bits=8``.
    """

    blur_sigma_px: float = 0.0
    exposure: float = 1.0
    full_well_e: float | None = None
    read_noise_e: float = 0.0
    bits: int = 16
    vignetting: str = "none"
    vignetting_falloff: float = 0.0
    bayer: str = "none"
    bayer_gains: tuple[float, float, float] = (0.55, 1.0, 0.45)
    demosaic: str = "bilinear"
    tone: str = "linear"
    jpeg_quality: int = 0

    def __post_init__(self) -> None:
        for name in ("blur_sigma_px", "exposure", "full_well_e", "read_noise_e", "vignetting_falloff"):
            value = getattr(self, name)
            if (value is None and name == "full_well_e") or _is_number(value):
                continue
            raise ValueError(f"expected {name} to be a number, found {value!r} ({type(value).__name__})")
        for name in ("blur_sigma_px", "read_noise_e"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"expected {name} to be a non-negative finite number, found {value!r}")
        if not np.isfinite(self.exposure) or not 0 < self.exposure <= MAX_EXPOSURE:
            raise ValueError(
                f"expected exposure in (0, {MAX_EXPOSURE:g}] (the full-well fraction per unit radiance), "
                f"found {self.exposure!r}"
            )
        if self.full_well_e is not None and not (np.isfinite(self.full_well_e) and self.full_well_e > 0):
            raise ValueError(f"expected full_well_e > 0 or None, found {self.full_well_e!r}")
        if self.read_noise_e > 0 and self.full_well_e is None:
            raise ValueError("expected full_well_e with read_noise_e > 0 (read noise is in electrons)")
        if isinstance(self.bits, bool) or self.bits not in (8, 12, 16):
            raise ValueError(f"expected bits in (8, 12, 16), found {self.bits!r}")
        for name, allowed in (
            ("vignetting", VIGNETTING_MODELS),
            ("bayer", BAYER_PATTERNS),
            ("demosaic", DEMOSAIC_METHODS),
            ("tone", TONE_CURVES),
        ):
            value = getattr(self, name)
            if not isinstance(value, str) or value not in allowed:
                raise ValueError(f"expected {name} in {list(allowed)}, found {value!r}")
        if not (np.isfinite(self.vignetting_falloff) and 0 <= self.vignetting_falloff < 1):
            raise ValueError(
                "expected vignetting_falloff in [0, 1) (the gain 1 − vignetting_falloff at the farthest corner "
                f"must stay positive), found {self.vignetting_falloff!r}"
            )
        gains = self.bayer_gains
        if (
            isinstance(gains, (str, bytes))
            or not hasattr(gains, "__len__")
            or len(gains) != 3
            or not all(_is_number(g) and np.isfinite(g) and g > 0 for g in gains)
        ):
            raise ValueError(
                "expected bayer_gains to be three positive finite numbers (red, green, blue sensitivities), "
                f"found {gains!r}"
            )
        object.__setattr__(self, "bayer_gains", tuple(float(g) for g in gains))
        quality = self.jpeg_quality
        if isinstance(quality, bool) or not isinstance(quality, Integral) or not 0 <= quality <= 100:
            raise ValueError(
                f"expected jpeg_quality to be an integer in [0, 100] (0: no JPEG), found {quality!r} "
                f"({type(quality).__name__})"
            )
        object.__setattr__(self, "jpeg_quality", int(quality))
        if self.jpeg_quality > 0 and self.image_bits != 8:
            raise ValueError(
                f"expected jpeg_quality 0 with a {self.image_bits}-bit sensor image (JPEG holds 8 bits: use "
                f"tone 'srgb' or bits 8), found jpeg_quality {self.jpeg_quality} with tone {self.tone!r} and "
                f"bits {self.bits}"
            )

    @classmethod
    def from_names(cls, noise: str = "none", blur: str | float = "none", **kwargs) -> SensorModel:
        """From the CLI's names: noise none|low|high, blur none|σ; ``kwargs`` are the other fields."""
        if noise not in NOISE_LEVELS:
            raise ValueError(f"unknown noise level {noise!r}: expected one of {list(NOISE_LEVELS)}")
        full_well, read = NOISE_LEVELS[noise]
        if blur in ("none", None):
            sigma = 0.0
        else:
            try:
                sigma = float(blur)
            except (TypeError, ValueError):
                raise ValueError(f"expected blur to be 'none' or a σ in pixels, found {blur!r}") from None
        return cls(blur_sigma_px=sigma, full_well_e=full_well, read_noise_e=read, **kwargs)

    def max_blur_sigma_px(self, width: int, height: int) -> float:
        """The largest PSF σ accepted for a ``width`` × ``height`` image, pixels (:data:`MAX_BLUR_FRACTION`)."""
        return MAX_BLUR_FRACTION * min(int(width), int(height))

    def check_image_size(self, width: int, height: int) -> None:
        """Refuse a PSF too wide for a ``width`` × ``height`` image, before anything is rendered.

        Raises
        ------
        WordedValueError
            If ``blur_sigma_px`` exceeds :meth:`max_blur_sigma_px`; the message names :meth:`from_names`'
            ``blur`` too (a :class:`~checkerpose.io.WordedError`: a command's option may word it).
        """
        bound = self.max_blur_sigma_px(width, height)
        if self.blur_sigma_px > bound:
            raise WordedValueError(
                "expected blur_sigma_px (σ of the PSF, ",
                _BLUR,
                f") ≤ {bound:g} px ({MAX_BLUR_FRACTION:g} of the "
                f"shorter side of the {width}×{height} image; a wider PSF leaves no board to detect), "
                f"found {self.blur_sigma_px:g}",
            )

    @property
    def max_dn(self) -> int:
        """The raw image's largest digital number, 2^bits − 1."""
        return 2**self.bits - 1

    @property
    def image_bits(self) -> int:
        """The sensor image's bit depth: 8 after the sRGB tone curve, else ``bits``."""
        return 8 if self.tone == "srgb" else self.bits

    @property
    def needs_camera(self) -> bool:
        """Whether :meth:`develop` needs the camera's intrinsics (for vignetting)."""
        return self.vignetting != "none" or self.vignetting_falloff > 0

    def check_camera(self, camera: Camera | None, shape: tuple[int, ...] | None = None) -> None:
        """Refuse a missing camera where vignetting needs one, or a camera of another size than the image.

        Raises
        ------
        ValueError
        """
        if camera is None:
            if self.needs_camera:
                raise ValueError(
                    f"expected the camera's intrinsics (fx, fy, cx, cy) for vignetting {self.vignetting!r} with "
                    f"vignetting_falloff {self.vignetting_falloff:g}, found camera=None"
                )
            return
        if shape is not None and tuple(shape) != (camera.height, camera.width):
            raise ValueError(
                f"expected a radiance image of the camera's size {camera.height}×{camera.width} (rows × columns), "
                f"found shape {tuple(shape)}"
            )

    def apply(
        self, radiance: NDArray, seed: int | np.random.SeedSequence, camera: Camera | None = None
    ) -> NDArray[np.uint16]:
        """The sensor image, digital numbers in [0, 2^image_bits − 1], uint16: :meth:`develop`'s ``image``.

        Parameters
        ----------
        radiance : ndarray, shape (H, W)
            Linear radiance.
        seed : int or SeedSequence
            Seed of the noise.
        camera : Camera, optional
            The intrinsics, needed for vignetting (:attr:`needs_camera`); its size must be the image's.
        """
        return self.develop(radiance, seed, camera).image

    def develop(
        self, radiance: NDArray, seed: int | np.random.SeedSequence, camera: Camera | None = None
    ) -> SensorImages:
        """Every stage of the chain: the raw image, the colour image and the sensor image.

        Parameters
        ----------
        radiance : ndarray, shape (H, W)
            Linear radiance (a grey scene).
        seed : int or SeedSequence
            Seed of the shot and read noise (``numpy.random.default_rng(seed)``: Poisson, then normal).
        camera : Camera, optional
            The intrinsics, needed for vignetting (:attr:`needs_camera`); its size must be the image's.

        Returns
        -------
        SensorImages

        Raises
        ------
        ValueError
            A radiance image that is not 2-D, a PSF too wide for it, vignetting without a camera, or a
            camera of another size.
        """
        signal = np.asarray(radiance, dtype=np.float64)
        if signal.ndim != 2:
            raise ValueError(f"expected a 2-D radiance image, found shape {signal.shape}")
        self.check_image_size(signal.shape[1], signal.shape[0])
        self.check_camera(camera, signal.shape)
        if self.needs_camera:
            signal = signal * vignetting_gain(camera, self.vignetting == "cos4", float(self.vignetting_falloff))
        if self.blur_sigma_px > 0:
            signal = gaussian_filter(signal, self.blur_sigma_px, mode="nearest")
        if self.bayer == "none":
            signal = np.clip(signal * self.exposure, 0.0, None)  # fraction of the full well
        else:
            signal = np.clip(signal * self.exposure * self.channel_gains(signal.shape), 0.0, None)
        if self.full_well_e is not None:
            rng = np.random.default_rng(seed)
            electrons = rng.poisson(signal * self.full_well_e).astype(np.float64)
            if self.read_noise_e > 0:
                electrons += rng.normal(0.0, self.read_noise_e, size=electrons.shape)
            signal = electrons / self.full_well_e
        raw = np.clip(np.rint(signal * self.max_dn), 0, self.max_dn).astype(np.uint16)
        colour = None
        if self.bayer == "none":
            if self.tone == "linear":
                return self._images(raw, None, raw)
            grey = raw / float(self.max_dn)
        else:
            colour, grey = self._colour(raw)
        if self.tone == "srgb":
            image = np.clip(np.rint(srgb_encode(grey) * 255.0), 0, 255).astype(np.uint16)
        else:
            image = np.clip(np.rint(grey * self.max_dn), 0, self.max_dn).astype(np.uint16)
        return self._images(raw, colour, image)

    def _images(
        self, raw: NDArray[np.uint16], colour: NDArray[np.float64] | None, image: NDArray[np.uint16]
    ) -> SensorImages:
        """The stages, ``image`` through the JPEG step."""
        decoded, jpeg = self._jpeg(image)
        return SensorImages(raw, colour, decoded, self.bits, self.image_bits, jpeg)

    # --- the chain's expected value and noise: what the photometric bound needs ---------------------------
    def _on_window(
        self, camera: Camera | None, window: tuple[int, int, int, int] | None, shape: tuple[int, int]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The gains before and after the PSF of each pixel of ``window`` (the whole image of ``shape``, (h, w), by
        default): (vignetting gain, DN per unit of PSF-blurred radiance), each of shape ``shape``."""
        height, width = shape
        x, y = (0, 0) if window is None else (int(window[0]), int(window[1]))
        full = (camera.height, camera.width) if camera is not None else (y + height, x + width)
        rows, columns = slice(y, y + height), slice(x, x + width)
        before = np.ones((height, width))
        if self.needs_camera:
            self.check_camera(camera)
            before = vignetting_gain(camera, self.vignetting == "cos4", float(self.vignetting_falloff))[rows, columns]
        after = np.full((height, width), self.exposure * self.max_dn)
        if self.bayer != "none":
            after = after * self.channel_gains(full)[rows, columns]
        return before, after

    def expected_raw(
        self, radiance: NDArray, camera: Camera | None = None, window: tuple[int, int, int, int] | None = None
    ) -> NDArray[np.float64]:
        """The expected raw image, DN, before rounding and clipping: ``max_dn · exposure · filter gain ·
        (PSF ∗ (vignetting · radiance))`` — the mean of the noise (shot noise is Poisson about it).

        Parameters
        ----------
        radiance : ndarray, shape (h, w)
            Linear radiance on ``window`` (the whole image by default).
        camera : Camera, optional
            Needed for vignetting, and to place ``window`` in the image.
        window : (x, y, w, h), optional
            Where ``radiance`` sits in the image; its border must be far enough from anything that changes
            (≥ 4 σ of the PSF) for the PSF on the window to equal the PSF on the image.
        """
        return self.linear_response(np.asarray(radiance, dtype=np.float64)[..., None], camera, window)[..., 0]

    def linear_response(
        self, images: NDArray, camera: Camera | None = None, window: tuple[int, int, int, int] | None = None
    ) -> NDArray[np.float64]:
        """The chain's linear part (vignetting, PSF, exposure, colour filter, full scale) applied to each image.

        Parameters
        ----------
        images : ndarray, shape (h, w, P)
            P images on ``window`` (e.g. derivatives of the radiance: radiance per unit of a parameter).
        camera : Camera, optional
            Needed for vignetting, and to place ``window`` in the image (the filter's mosaic parity).
        window : (x, y, w, h), optional
            Where the images sit (the whole image by default); as in :meth:`expected_raw`.

        Returns
        -------
        ndarray, shape (h, w, P)
            The images in the raw image's digital numbers (DN per unit of whatever ``images`` were in).
        """
        images = np.asarray(images, dtype=np.float64)
        if images.ndim != 3:
            raise ValueError(f"expected images of shape (h, w, P), found shape {images.shape}")
        before, after = self._on_window(camera, window, images.shape[:2])
        out = images * before[..., None]
        if self.blur_sigma_px > 0:
            out = gaussian_filter(out, (self.blur_sigma_px, self.blur_sigma_px, 0.0), mode="nearest")
        return out * after[..., None]

    def raw_variance(self, mean_dn: NDArray) -> NDArray[np.float64]:
        """The variance of each raw pixel about its mean, DN²: shot noise ``mean · max_dn / full_well`` (Poisson
        electrons), read noise ``(read_noise_e · max_dn / full_well)²`` and quantisation 1/12 (noise-like where
        the noise before rounding spans a DN or so).

        Parameters
        ----------
        mean_dn : ndarray
            The expected raw values (:meth:`expected_raw`), DN; negative values count as 0.

        Returns
        -------
        ndarray, the shape of ``mean_dn``
            DN².

        Raises
        ------
        ValueError
            Without a noise model (``full_well_e`` None): the image is then deterministic.
        """
        if self.full_well_e is None:
            raise ValueError("expected a sensor with noise (full_well_e), found none: its image is deterministic")
        scale = self.max_dn / self.full_well_e
        mean = np.clip(np.asarray(mean_dn, dtype=np.float64), 0.0, None)
        return mean * scale + (self.read_noise_e * scale) ** 2 + 1.0 / 12.0

    def channel_gains(self, shape: tuple[int, int]) -> NDArray[np.float64]:
        """Each pixel's colour-filter sensitivity for ``bayer``, shape ``shape`` (all 1 without a filter)."""
        gains = np.ones(shape)
        if self.bayer == "none":
            return gains
        by_channel = dict(zip("RGB", self.bayer_gains, strict=True))
        for index, channel in enumerate(self.bayer):
            gains[index // 2 :: 2, index % 2 :: 2] = by_channel[channel]
        return gains

    def _colour(self, raw: NDArray[np.uint16]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Demosaic the mosaic ``raw`` (OpenCV), white-balance, clip at 1: (colour BGR, grey), fractions."""
        import cv2

        bgr = cv2.demosaicing(raw, _bayer_code(self.bayer, self.demosaic)).astype(np.float64) / self.max_dn
        red, green, blue = self.bayer_gains
        colour = np.clip(bgr / np.array([blue, green, red]), 0.0, 1.0)
        weight_r, weight_g, weight_b = GREY_WEIGHTS_RGB
        grey = weight_b * colour[..., 0] + weight_g * colour[..., 1] + weight_r * colour[..., 2]
        return colour, grey

    def _jpeg(self, image: NDArray[np.uint16]) -> tuple[NDArray[np.uint16], bytes | None]:
        """(``image`` through OpenCV's JPEG encoder and decoder at ``jpeg_quality``, the JPEG file); at
        quality 0, (``image``, None)."""
        if self.jpeg_quality == 0:
            return image, None
        import cv2

        ok, encoded = cv2.imencode(".jpg", image.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RuntimeError("OpenCV could not JPEG-encode the sensor image")
        return cv2.imdecode(encoded, cv2.IMREAD_UNCHANGED).astype(np.uint16), encoded.tobytes()

    def to_dict(self) -> dict:
        """Every field, JSON-ready (``bayer_gains`` as a list)."""
        return dict(self.__dict__) | {"bayer_gains": list(self.bayer_gains)}
