"""The sensor model, applied to the linear radiance image.

In order: optional Gaussian PSF (σ px), exposure (radiance → fraction of the
full well), Poisson shot noise on the electrons, Gaussian read noise
(electrons), quantisation to 8, 12 or 16 bits. Seeded: the same seed gives
the same image. Every parameter is recorded with the image.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from checkerpose.io import Argument, WordedValueError

__all__ = ["MAX_BLUR_FRACTION", "NOISE_LEVELS", "SensorModel"]

#: The largest PSF σ allowed, as a fraction of the image's shorter side. A σ of a tenth of the image
#: is far beyond any lens (it erases every square of a board that fills the view) and keeps the
#: Gaussian filter's cost (a kernel of 8σ + 1 taps per axis) bounded; larger σ is refused.
MAX_BLUR_FRACTION = 0.1
# from_names' blur, named in messages (checkerpose.io.WordedError); a command's option may word it.
_BLUR = Argument("blur")

#: Named noise levels: (full well in electrons, read noise in electrons); "none" has no noise.
NOISE_LEVELS: dict[str, tuple[float | None, float]] = {
    "none": (None, 0.0),
    "low": (20_000.0, 5.0),
    "high": (5_000.0, 20.0),
}


@dataclass(frozen=True)
class SensorModel:
    """Radiance → digital numbers.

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
    """

    blur_sigma_px: float = 0.0
    exposure: float = 1.0
    full_well_e: float | None = None
    read_noise_e: float = 0.0
    bits: int = 16

    def __post_init__(self) -> None:
        for name in ("blur_sigma_px", "exposure", "full_well_e", "read_noise_e"):
            value = getattr(self, name)
            if (value is None and name == "full_well_e") or (isinstance(value, Real) and not isinstance(value, bool)):
                continue
            raise ValueError(f"expected {name} to be a number, found {value!r} ({type(value).__name__})")
        for name in ("blur_sigma_px", "read_noise_e"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"expected {name} to be a non-negative finite number, found {value!r}")
        if not np.isfinite(self.exposure) or self.exposure <= 0:
            raise ValueError(f"expected exposure > 0, found {self.exposure!r}")
        if self.full_well_e is not None and not (np.isfinite(self.full_well_e) and self.full_well_e > 0):
            raise ValueError(f"expected full_well_e > 0 or None, found {self.full_well_e!r}")
        if self.read_noise_e > 0 and self.full_well_e is None:
            raise ValueError("expected full_well_e with read_noise_e > 0 (read noise is in electrons)")
        if isinstance(self.bits, bool) or self.bits not in (8, 12, 16):
            raise ValueError(f"expected bits in (8, 12, 16), found {self.bits!r}")

    @classmethod
    def from_names(cls, noise: str = "none", blur: str | float = "none", **kwargs) -> SensorModel:
        """From the CLI's names: noise none|low|high, blur none|σ."""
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
        return 2**self.bits - 1

    def apply(self, radiance: NDArray, seed: int | np.random.SeedSequence) -> NDArray[np.uint16]:
        """The quantised sensor image, digital numbers in [0, 2^bits − 1], uint16."""
        signal = np.asarray(radiance, dtype=np.float64)
        if signal.ndim != 2:
            raise ValueError(f"expected a 2-D radiance image, found shape {signal.shape}")
        self.check_image_size(signal.shape[1], signal.shape[0])
        if self.blur_sigma_px > 0:
            signal = gaussian_filter(signal, self.blur_sigma_px, mode="nearest")
        signal = np.clip(signal * self.exposure, 0.0, None)  # fraction of the full well
        if self.full_well_e is not None:
            rng = np.random.default_rng(seed)
            electrons = rng.poisson(signal * self.full_well_e).astype(np.float64)
            if self.read_noise_e > 0:
                electrons += rng.normal(0.0, self.read_noise_e, size=electrons.shape)
            signal = electrons / self.full_well_e
        return np.clip(np.rint(signal * self.max_dn), 0, self.max_dn).astype(np.uint16)

    def to_dict(self) -> dict:
        return dict(self.__dict__)
