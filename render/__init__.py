"""checkerpose.render: camera + target + pose → image + ground truth (Mitsuba 3, OpenEXR).

:class:`CheckerScene` builds one Mitsuba scene and re-poses it through
``mi.traverse``; a camera with lens distortion is photographed through it exactly
(:mod:`~checkerpose.render.distorted_sensor`: every sample undistorted, then a
pinhole ray); :mod:`~checkerpose.render.sensor` turns radiance into a
noisy, blurred, quantised sensor image; :mod:`~checkerpose.render.oracle` is
the exact analytic box-filtered image that guards the ground truth;
:mod:`~checkerpose.render.output` writes the files.
"""

from checkerpose.render.scene import VARIANTS, CheckerScene, RenderSettings, choose_variant, target_window, use_variant

__all__ = ["VARIANTS", "CheckerScene", "RenderSettings", "choose_variant", "target_window", "use_variant"]
