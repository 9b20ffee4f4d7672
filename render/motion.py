"""Motion blur: the target moves during the exposure; the image is the mean of sub-frame renders.

The target moves rigidly with a constant linear velocity ``v`` of its origin and a constant angular
velocity ``ω`` about its origin, both in the camera frame (OpenCV's: x right, y down, z forward). At a
time τ from the middle of the exposure (seconds) its pose is

    R(τ) = exp([ω τ]×) · R_mid,        t(τ) = t_mid + v τ,

so a target point X moves as X_c(τ) = R(τ) X + t(τ). **The ground truth is the pose at mid-exposure**
(τ = 0), ``pose_mid``. A shutter open for T seconds is integrated by the midpoint rule over K
sub-frames at τ_k = ((k + ½)/K − ½) · T, k = 0 … K − 1 (:meth:`MotionBlur.subframe_times_s`).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
from numpy.typing import NDArray

from checkerpose import Camera, Pose, Target
from checkerpose.render.scene import CheckerScene
from checkerpose.rotations import matrix_from_rotation_vector

__all__ = ["MAX_EXPOSURE_MS", "MAX_SUBFRAMES", "TRUTH_AT", "MotionBlur", "check_subframes", "render_motion_blur"]

#: The most sub-frames of one exposure (each is a whole render).
MAX_SUBFRAMES = 1024
#: The longest exposure, ms (1000 s: far past any photograph of a moving target).
MAX_EXPOSURE_MS = 1e6
#: What the ground truth of a motion-blurred image is, as recorded with it.
TRUTH_AT = "pose at mid-exposure"


def _vector(name: str, value: object) -> tuple[float, float, float]:
    if (
        isinstance(value, (str, bytes))
        or not hasattr(value, "__len__")
        or len(value) != 3
        or not all(isinstance(v, Real) and not isinstance(v, bool) and np.isfinite(v) for v in value)
    ):
        raise ValueError(f"expected {name} to be three finite numbers (x, y, z in the camera frame), found {value!r}")
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class MotionBlur:
    """The target's motion during the exposure.

    Attributes
    ----------
    velocity_mm_s : (float, float, float)
        Linear velocity of the target's origin, camera frame, mm/s.
    angular_deg_s : (float, float, float)
        Angular velocity about the target's origin, camera-frame axes, degrees/s (right-handed).
    exposure_ms : float
        How long the shutter is open, ms (> 0).
    subframes : int
        Sub-frames K the exposure is integrated over (1 … :data:`MAX_SUBFRAMES`); each is a full render
        at the scene's spp, so the image costs K renders. Pick K so that the image moves at most a
        fraction of a pixel between sub-frames (:meth:`largest_step_px`).
    """

    velocity_mm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_deg_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    exposure_ms: float = 10.0
    subframes: int = 16

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_mm_s", _vector("velocity_mm_s", self.velocity_mm_s))
        object.__setattr__(self, "angular_deg_s", _vector("angular_deg_s", self.angular_deg_s))
        exposure = self.exposure_ms
        if (
            isinstance(exposure, bool)
            or not isinstance(exposure, Real)
            or not (np.isfinite(exposure) and 0 < exposure <= MAX_EXPOSURE_MS)
        ):
            raise ValueError(
                f"expected exposure_ms to be a positive finite number ≤ {MAX_EXPOSURE_MS:g} (ms), found {exposure!r}"
            )
        count = self.subframes
        if isinstance(count, bool) or not isinstance(count, Integral) or not 1 <= count <= MAX_SUBFRAMES:
            raise ValueError(f"expected subframes to be an integer in [1, {MAX_SUBFRAMES}], found {count!r}")
        object.__setattr__(self, "exposure_ms", float(exposure))
        object.__setattr__(self, "subframes", int(count))

    @property
    def is_static(self) -> bool:
        """Whether the target does not move (then the image is the static render itself)."""
        return not any(self.velocity_mm_s) and not any(self.angular_deg_s)

    def subframe_times_s(self) -> NDArray[np.float64]:
        """τ_k = ((k + ½)/K − ½) · T, seconds from mid-exposure, shape (K,)."""
        k = np.arange(self.subframes, dtype=np.float64)
        return ((k + 0.5) / self.subframes - 0.5) * (self.exposure_ms / 1000.0)

    def pose_at(self, pose_mid: Pose, time_s: float) -> Pose:
        """The target's pose ``time_s`` seconds after mid-exposure (``pose_mid`` is the truth)."""
        omega = np.radians(np.asarray(self.angular_deg_s))
        rotation = matrix_from_rotation_vector(omega * time_s) @ pose_mid.R
        return Pose(rotation, pose_mid.t + np.asarray(self.velocity_mm_s) * time_s)

    def subframe_poses(self, pose_mid: Pose) -> list[Pose]:
        """The K sub-frame poses at :meth:`subframe_times_s`; ``pose_mid`` is the pose at mid-exposure."""
        return [self.pose_at(pose_mid, float(tau)) for tau in self.subframe_times_s()]

    def largest_step_px(self, camera: Camera, target: Target, pose_mid: Pose) -> float:
        """The farthest any corner of the printed target moves in the image between two sub-frames, pixels."""
        w, h = target.size_mm
        outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        tracks = np.array([camera.project(pose.apply(outline)) for pose in self.subframe_poses(pose_mid)])
        if len(tracks) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(tracks, axis=0), axis=2).max())

    def to_dict(self) -> dict:
        """Every field, JSON-ready."""
        return {
            "velocity_mm_s": list(self.velocity_mm_s),
            "angular_deg_s": list(self.angular_deg_s),
            "exposure_ms": self.exposure_ms,
            "subframes": self.subframes,
        }


def check_subframes(scene: CheckerScene, motion: MotionBlur, pose_mid: Pose) -> list[Pose]:
    """The sub-frame poses of ``motion`` about ``pose_mid`` once the scene can frame each (:meth:`CheckerScene.window`).

    Raises
    ------
    ValueError
        The scene's refusal of the first sub-frame with the target behind the camera or outside the view,
        saying which sub-frame k of K it is and its time τ from mid-exposure (ms).
    """
    poses = motion.subframe_poses(pose_mid)
    for k, (pose, tau) in enumerate(zip(poses, motion.subframe_times_s())):
        try:
            scene.window(pose)
        except ValueError as error:
            raise ValueError(
                f"at sub-frame {k + 1} of {motion.subframes} (τ = {tau * 1000:+.4g} ms from mid-exposure, "
                f"exposure_ms = {motion.exposure_ms:g}, velocity_mm_s = {_g(motion.velocity_mm_s)}, angular_deg_s = "
                f"{_g(motion.angular_deg_s)}): {error}"
            ) from None
    return poses


def _g(vector: tuple[float, ...]) -> str:
    """A vector's numbers in :g form, ``[0, 0, -2e+05]``."""
    return "[" + ", ".join(f"{v:g}" for v in vector) + "]"


def render_motion_blur(scene: CheckerScene, motion: MotionBlur, pose_mid: Pose, seed: int = 0) -> NDArray[np.float32]:
    """The motion-blurred linear radiance: the mean of the K sub-frame renders.

    Parameters
    ----------
    scene : CheckerScene
    motion : MotionBlur
    pose_mid : Pose
        The pose at mid-exposure (the ground truth).
    seed : int
        0 ≤ seed < 2³². Sub-frame k renders with its own seed drawn from ``SeedSequence([seed, k])``, so
        the pixel-area sampling errors of the sub-frames are independent; each renders at the scene's spp
        (K · spp samples per pixel in all). A static motion (:attr:`MotionBlur.is_static`) renders once,
        with ``seed`` itself: the static render, bit for bit.

    Returns
    -------
    image : ndarray, shape (height, width), float32

    Raises
    ------
    ValueError
        If the target is behind the camera or outside the view at any sub-frame — before rendering.
    """
    if motion.is_static:
        return scene.render(pose_mid, seed=seed)
    poses = check_subframes(scene, motion, pose_mid)
    total = np.zeros((scene.camera.height, scene.camera.width))
    for k, pose in enumerate(poses):
        subframe_seed = int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0])
        total += scene.render(pose, seed=subframe_seed)
    return (total / len(poses)).astype(np.float32)
