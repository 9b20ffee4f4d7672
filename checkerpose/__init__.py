"""checkerpose: validation of camera pose estimation from planar checker targets.

The core — :class:`Camera`, :class:`Pose`, :class:`Target`, rotations,
projection, point subsets (:mod:`checkerpose.subsets`), the truth-JSON format
(:mod:`checkerpose.truth`), atomic and strict JSON IO and the checks of the values read
(:mod:`checkerpose.io`), provenance (:mod:`checkerpose.provenance`) and plugin loading — imports no
stage. The stages (``checkerpose.render``,
``checkerpose.detect``, ``checkerpose.estimate``) import only the core;
``checkerpose.eval`` orchestrates them and nothing imports it.

Conventions: camera frame x right, y down, z forward; pixel centres at
integers; ``X_c = R · X_t + t`` in millimetres; quaternions ``(w, x, y, z)``.
See :mod:`checkerpose.camera`, :mod:`checkerpose.pose`,
:mod:`checkerpose.target` and :mod:`checkerpose.rotations`.
"""

from checkerpose.camera import Camera
from checkerpose.pose import Pose
from checkerpose.target import Target

__all__ = ["Camera", "Pose", "Target"]
__version__ = "0.1.0"
