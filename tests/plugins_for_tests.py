"""Plugins for the run and regression-gate tests, loaded as ``plugins_for_tests:NAME`` (tests/ is on sys.path)."""

from __future__ import annotations

import os
import time

from checkerpose.detect import Detection, classic
from checkerpose.estimate import Estimate


def biased(image, target):
    """The classic detector with every corner moved by +0.3 px in u: a pipeline regression."""
    detection = classic(image, target)
    corners = detection.corners.copy()
    corners[:, 0] += 0.3
    return Detection(corners, detection.status, detection.reason, detection.found, "biased")


# --- broken plugins: each must be a recorded "plugin error: …" row in `run` and exit 2 in `regress` ---


def raises(image, target):
    """A detector that raises."""
    raise RuntimeError("boom from the detector plugin")


def wrong_type(image, target):
    """A detector that returns corners as a bare array instead of a Detection."""
    return classic(image, target).corners


def wrong_shape(image, target):
    """A detector whose Detection holds one corner too few."""
    detection = classic(image, target)
    return Detection(detection.corners[:-1], "partial", "", detection.found[:-1], "wrong_shape")


def hangs(image, target):
    """A detector that never returns (sleeps for an hour)."""
    time.sleep(3600)


def estimator_raises(object_points, image_points, camera):
    """An estimator that raises."""
    raise ZeroDivisionError("boom from the estimator plugin")


def estimator_wrong_type(object_points, image_points, camera):
    """An estimator that returns a dict instead of an Estimate."""
    return {"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 1]}


def estimator_ok_without_pose(object_points, image_points, camera):
    """An estimator that claims success and gives no pose."""
    return Estimate(ok=True, rms=0.1, method="ok_without_pose")


def estimator_hangs(object_points, image_points, camera):
    """An estimator that never returns (sleeps for an hour)."""
    time.sleep(3600)


def estimator_fails_politely(object_points, image_points, camera):
    """An estimator that fails the documented way: a recorded failure, not a plugin error."""
    return Estimate(ok=False, reason="declined", method="fails_politely")


def finds_nothing(image, target):
    """A detector that (correctly, by the API) reports the board not found: every metric inf, no plugin error."""
    return Detection.not_found(len(target.corners()), "finds nothing by design", "finds_nothing")


def records_calls(image, target):
    """The classic detector, noting each call in the file named by $CHECKERPOSE_TEST_CALLS."""
    with open(os.environ["CHECKERPOSE_TEST_CALLS"], "a") as stream:
        stream.write("called\n")
    return classic(image, target)


def kills_the_process(image, target):
    """A detector that ends its process at once, as a crash in native code would."""
    os._exit(3)


# --- estimator plugins for the Monte Carlo: every broken trial is a counted failure with its reason ---


def estimator_returns_none(object_points, image_points, camera):
    """An estimator that returns None."""
    return None


def estimator_nan_pose(object_points, image_points, camera):
    """The perspective estimate with its translation overwritten by NaN after the Pose checked it."""
    import numpy as np

    from checkerpose.estimate import perspective

    estimate = perspective(object_points, image_points, camera)
    object.__setattr__(estimate.pose, "t", np.full(3, np.nan))
    return estimate


def estimator_nan_pose_when_u0_fraction_below_half(object_points, image_points, camera):
    """The perspective estimate, but a NaN pose whenever the first image point's u has a fractional part
    below 0.5 (some of the noisy trials): a plugin that breaks now and then."""
    import numpy as np

    if float(np.asarray(image_points)[0, 0]) % 1.0 < 0.5:
        return estimator_nan_pose(object_points, image_points, camera)
    from checkerpose.estimate import perspective

    return perspective(object_points, image_points, camera)


# --- plugins that end, hang or fool their process (QA findings): each is a plugin error or a refused row ---


def exits_0(image, target):
    """A detector that ends its interpreter with status 0, as if all went well."""
    os._exit(0)


def segfaults(image, target):
    """A detector that reads address 0: a segmentation fault in native code."""
    import ctypes

    ctypes.string_at(0)


def hangs_swallowing_everything(image, target):
    """A detector that never returns and swallows every exception, the timeout's included."""
    while True:
        try:
            time.sleep(0.05)
        except BaseException:
            pass


def hangs_swallowing_exceptions(image, target):
    """A detector that never returns and swallows every Exception (not BaseException)."""
    while True:
        try:
            time.sleep(0.05)
        except Exception:
            pass


def blanks_the_image(image, target):
    """A detector that writes zeros into the image it is given, then finds nothing."""
    image[...] = 0
    return Detection.not_found(len(target.corners()), "blanked", "blanks_the_image")


def complex_corners(image, target):
    """The classic detection with corners as complex numbers (5 px imaginary parts)."""
    detection = classic(image, target)
    return Detection(
        detection.corners.astype(complex) + 5j, detection.status, detection.reason, detection.found, "complex_corners"
    )


def estimator_ok_is_a_string(object_points, image_points, camera):
    """The perspective estimate with ok="no" (a string whose truth value is True)."""
    from checkerpose.estimate import perspective

    estimate = perspective(object_points, image_points, camera)
    return Estimate(ok="no", poses=estimate.poses, rms=estimate.rms)


def estimator_behind_the_camera(object_points, image_points, camera):
    """The perspective pose with t negated (the target behind the camera), claiming rms 0."""
    from checkerpose.estimate import perspective
    from checkerpose.pose import Pose

    pose = perspective(object_points, image_points, camera).poses[0]
    return Estimate(ok=True, poses=(Pose(pose.R, -pose.t),), rms=0.0)


def estimator_claims_rms_0(object_points, image_points, camera):
    """A wrong pose (identity attitude, 1 m ahead) that claims a reprojection RMS of 0 px."""
    import numpy as np

    from checkerpose.pose import Pose

    return Estimate(ok=True, poses=(Pose(np.eye(3), np.array([0.0, 0.0, 1000.0])),), rms=0.0)


def estimator_first_pose_behind_the_camera(object_points, image_points, camera):
    """The perspective pose, preceded by its mirror image through the camera centre (R, −t: the target behind
    the camera). It ranks its poses, so its first is the one scored — and refused."""
    from checkerpose.estimate import perspective
    from checkerpose.pose import Pose

    pose = perspective(object_points, image_points, camera).poses[0]
    return Estimate(ok=True, poses=(Pose(pose.R, -pose.t), pose), rms=0.0)


def p3p_first_pose_behind_the_camera(object_points, image_points, camera):
    """Church's solutions on three points, preceded by the first one mirrored through the camera centre
    (behind the camera); it declares several exact fits, so those behind are dropped and the nearest is scored."""
    from checkerpose.estimate import church
    from checkerpose.pose import Pose

    poses = church(object_points, image_points, camera).poses
    return Estimate(ok=True, poses=(Pose(poses[0].R, -poses[0].t), *poses), rms=0.0)


p3p_first_pose_behind_the_camera.exact_points = 3
p3p_first_pose_behind_the_camera.several_exact_fits = True
