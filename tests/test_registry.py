"""The estimator registry: one spec per estimator, the views derived from it, the documented table
agreeing with it, a user's estimator getting a spec, and the several-exact-fits flag meaning what it says."""

from __future__ import annotations

import inspect
import re

import cv2
import numpy as np
import pytest

import checkerpose.estimate as estimate_package
from checkerpose import Camera, Pose
from checkerpose.estimate import (
    ESTIMATOR_SPECS,
    ESTIMATORS,
    MIN_POINTS,
    Estimate,
    EstimatorSpec,
    estimator_metadata,
    estimator_spec,
    perspective_batch,
    projective_batch,
)
from checkerpose.estimate.opencv import FIT_FLOOR_PX
from checkerpose.estimate.peers import missing_peer_estimators
from checkerpose.projection import project
from checkerpose.rotations import attitude_error, matrix_from_rotation_vector

CAMERA = Camera(800.0, 800.0, 320.0, 240.0, 640, 480)


def _documented_table() -> dict[str, tuple[str, str]]:
    """name → (method, points) from the table in checkerpose.estimate's docstring."""
    lines = estimate_package.__doc__.splitlines()
    rules = [i for i, line in enumerate(lines) if re.fullmatch(r"=+( +=+)+", line)]
    assert len(rules) == 3, rules
    rows = {}
    for line in lines[rules[1] + 1 : rules[2]]:
        name, method, points = re.split(r" {2,}", line.strip())
        rows[name.strip("`")] = (method, points)
    return rows


def test_the_documented_table_is_the_registry():
    """Every registered estimator is documented as it is registered; a documented one that is not registered
    is a peer's whose library is not installed here (checkerpose[peers])."""
    expected = {
        name: (spec.method, str(spec.exact_points) if spec.exact_points else f"≥ {spec.min_points}")
        for name, spec in ESTIMATOR_SPECS.items()
    }
    documented = _documented_table()
    assert {name: documented.get(name) for name in expected} == expected
    assert set(documented) - set(expected) == set(missing_peer_estimators())


def _parameters_section(function) -> list[tuple[str, list[str]]]:
    """(name, its description lines) of each entry of the numpydoc Parameters section of ``function``."""
    lines = inspect.cleandoc(function.__doc__).splitlines() + [""]
    start = lines.index("Parameters") + 2
    assert set(lines[start - 1]) == {"-"}
    entries: list[tuple[str, list[str]]] = []
    for line, following in zip(lines[start:], lines[start + 1 :]):
        if line and not line.startswith(" "):
            if following and set(following) == {"-"}:
                break  # the next section's title
            entries.append((line.split(" :")[0], []))
        elif line.strip():
            entries[-1][1].append(line.strip())
    return entries


@pytest.mark.parametrize("name", sorted(ESTIMATOR_SPECS))
def test_each_estimators_docstring_documents_its_signature_in_order_with_its_point_count(name):
    spec = ESTIMATOR_SPECS[name]
    for function, image_shape in ((spec.function, "(N, 2)"), (spec.batched, "(B, N, 2)")):
        if function is None:
            continue
        entries = dict(_parameters_section(function))
        assert list(entries) == list(inspect.signature(function).parameters), function.__name__
        # a batched form starts from the projective method: N ≥ 4 whatever the single estimator takes
        count = (
            f"N = {spec.exact_points}"
            if spec.exact_points is not None and function is spec.function
            else f"N ≥ {spec.min_points if function is spec.function else 4}"
        )
        assert count in " ".join(entries["object_points"]), (function.__name__, entries["object_points"])
        assert ("planar target points (z = 0)" in " ".join(entries["object_points"]).lower()) == spec.planar_only
        image_entry = next(
            line for line in inspect.cleandoc(function.__doc__).splitlines() if line.startswith("image_points :")
        )
        assert image_entry.endswith(f"shape {image_shape}")


def test_a_users_docstring_gets_the_shared_entries_it_lacks_and_keeps_its_own():
    @estimator_metadata(min_points=5, method="mine", planar_only=False)
    def mine(object_points, image_points, camera, *, gain=1.0, max_rms_px=3.0):
        """My estimator.

        Parameters
        ----------
        camera : Camera
            Mine, with square pixels.
        gain : float
            How much.

        Returns
        -------
        Estimate
        """

    assert (
        mine.__doc__
        == """My estimator.

Parameters
----------
object_points : array_like, shape (N, 2) or (N, 3)
    Target points (planar or not), mm; N ≥ 5.
image_points : array_like, shape (N, 2)
    Their images, px (OpenCV convention).
camera : Camera
    Mine, with square pixels.
gain : float
    How much.
max_rms_px : float
    A best pose whose reprojection RMS exceeds this (px) is a failure, not a success.

Returns
-------
Estimate"""
    )

    @estimator_metadata(min_points=3, exact_points=3, method="other names")
    def three(obj, img, camera):
        """Three points."""

    assert (
        three.__doc__
        == """Three points.

Parameters
----------
camera : Camera
    The intrinsics.

Returns
-------
Estimate"""
    )


def test_the_old_names_are_views_of_the_specs():
    assert list(ESTIMATORS) == list(ESTIMATOR_SPECS)
    assert all(
        ESTIMATORS[name] is spec.function and MIN_POINTS[name] == spec.min_points
        for name, spec in ESTIMATOR_SPECS.items()
    )
    assert all(spec.name == name for name, spec in ESTIMATOR_SPECS.items())
    assert {name for name, spec in ESTIMATOR_SPECS.items() if spec.batched} == {"projective", "perspective"}
    assert ESTIMATOR_SPECS["projective"].batched is projective_batch
    assert ESTIMATOR_SPECS["perspective"].batched is perspective_batch


@pytest.mark.parametrize(
    "exact, counts, accepted",
    [
        (None, (2, 3, 4, 100), (False, False, True, True)),
        (4, (3, 4, 5), (False, True, False)),
    ],
)
def test_accepts_is_the_minimum_or_the_exact_count(exact, counts, accepted):
    spec = EstimatorSpec("x", lambda *a: None, 4 if exact is None else exact, exact, True, None, False, "")
    assert tuple(spec.accepts(n) for n in counts) == accepted


def test_a_registered_name_and_its_function_and_module_function_give_the_registered_spec():
    spec = ESTIMATOR_SPECS["church"]
    assert estimator_spec("church") is spec
    assert estimator_spec(spec.function) is spec
    assert estimator_spec("checkerpose.estimate.church:church") is spec


def _plain(object_points, image_points, camera):
    """Returns nothing useful."""
    return Estimate(ok=False, reason="never")


def _declared(object_points, image_points, camera):
    return Estimate(ok=False, reason="never")


_declared.min_points = 5
_declared.exact_points = 5
_declared.planar_only = True
_declared.several_exact_fits = True
_declared.method = "a five-point method"


def test_a_users_estimator_gets_a_spec_from_its_attributes_or_the_defaults():
    plain = estimator_spec(_plain)
    assert (
        plain.name,
        plain.min_points,
        plain.exact_points,
        plain.planar_only,
        plain.batched,
        plain.several_exact_fits,
        plain.method,
    ) == ("_plain", 3, None, False, None, False, "Returns nothing useful.")
    declared = estimator_spec(f"{__name__}:_declared")
    assert (
        declared.name,
        declared.min_points,
        declared.exact_points,
        declared.planar_only,
        declared.several_exact_fits,
        declared.method,
    ) == (f"{__name__}:_declared", 5, 5, True, True, "a five-point method")
    assert declared.accepts(5) and not declared.accepts(6)


def test_a_users_attribute_of_the_wrong_type_is_refused_naming_it():
    def estimator(object_points, image_points, camera):
        return Estimate(ok=False)

    estimator.min_points = "4"
    with pytest.raises(ValueError, match=r"expected .*estimator\.min_points to be int, found '4'"):
        estimator_spec(estimator)
    estimator.min_points = True
    with pytest.raises(ValueError, match=r"min_points to be int, found True"):
        estimator_spec(estimator)
    estimator.min_points = 0
    with pytest.raises(ValueError, match="min_points to be ≥ 1, found 0"):
        estimator_spec(estimator)


def test_unknown_names_are_refused_as_plugins_resolve_refuses_them():
    with pytest.raises(ValueError, match=r"unknown estimator 'nope': expected one of \[.*'church'.*\]"):
        estimator_spec("nope")
    with pytest.raises(ValueError, match="cannot import module 'no_such_module'"):
        estimator_spec("no_such_module:fn")


def _triangles_with_several_solutions(count):
    """(points mm, pixels, OpenCV's P3P rotations, the true pose) of random views with at least two P3P
    solutions (cv2.solveP3P with the P3P flag)."""
    rng = np.random.default_rng(7)
    found = []
    while len(found) < count:
        obj = np.column_stack([rng.uniform(-100, 100, (3, 2)), np.zeros(3)])
        pose = Pose(
            matrix_from_rotation_vector(rng.normal(0, 0.5, 3)),
            [rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(500, 1500)],
        )
        img = project(obj, pose, CAMERA)
        n, rvecs, _tvecs = cv2.solveP3P(obj, img, CAMERA.K, None, flags=cv2.SOLVEPNP_P3P)
        if n >= 2:
            found.append((obj, img, [matrix_from_rotation_vector(np.ravel(r)) for r in rvecs], pose))
    return found


SEVERAL = sorted(name for name, spec in ESTIMATOR_SPECS.items() if spec.several_exact_fits)
#: The estimators that return every P3P solution (their docstrings: Church's all solutions, cv2.solveP3P's,
#: and the perspective method polishing each of Church's).
EVERY_SOLUTION = ["church", "cv_ap3p", "perspective"]


def test_the_several_exact_fits_estimators_are_the_three_point_ones():
    """On three points each built-in that takes them returns the P3P solutions it finds, unranked."""
    assert SEVERAL == ["church", "cv_ap3p", "cv_sqpnp", "perspective"]
    assert SEVERAL == sorted(name for name, spec in ESTIMATOR_SPECS.items() if spec.accepts(3))


@pytest.mark.parametrize("name", SEVERAL)
def test_several_exact_fits_means_several_poses_that_fit_the_three_points(name):
    """On views with at least two P3P solutions (OpenCV's P3P, an independent solver): the truth is among
    the poses, and in some view more than one pose fits the three points to below what a detector
    resolves (FIT_FLOOR_PX) — the data cannot choose."""
    several = 0
    for obj, img, _, truth in _triangles_with_several_solutions(20):
        estimate = ESTIMATORS[name](obj, img, CAMERA)
        assert estimate, estimate.reason
        fitting = [pose for pose, rms in zip(estimate.poses, estimate.rms_all) if rms < FIT_FLOOR_PX]
        assert min(attitude_error(truth.R, pose.R) for pose in fitting) < 1e-6
        several += len(fitting) >= 2
    assert several > 0


@pytest.mark.parametrize("name", EVERY_SOLUTION)
def test_every_p3p_solution_is_returned_each_fitting_exactly(name):
    """Each pose images the three points to 1e-6 px (rounding, far below FIT_FLOOR_PX), and every solution
    of OpenCV's P3P (accurate to ~1e-6) is among them."""
    for obj, img, opencv_rotations, _ in _triangles_with_several_solutions(20):
        estimate = ESTIMATORS[name](obj, img, CAMERA)
        assert estimate, estimate.reason
        assert max(estimate.rms_all) < 1e-6, estimate.rms_all
        for R in opencv_rotations:
            assert min(attitude_error(R, pose.R) for pose in estimate.poses) < 1e-5
