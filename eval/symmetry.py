"""Scoring a symmetric board, whose corners' labels and pose an image gives only up to the board's symmetry.

A symmetric board (:attr:`~checkerpose.Target.symmetric`: both square counts odd, or both even) maps
onto itself under a half turn about its normal (and a square one of odd counts under a quarter turn
too): labelling k of :meth:`~checkerpose.Target.labellings`, row k a permutation ``L_k`` of the corner
indices, identity first. A detector sees the board and returns one of these labellings of its corners
(the built-ins: the board as nearly upright as it can be), and an estimator given those labels returns
the pose of the board turned accordingly. With ground truth, both are compared with the truth up to
that symmetry:

- :func:`nearest_labelling` — the detection's labelling nearest the true corners, and the detection
  relabelled to it (what is then scored as usual);
- :func:`labelling_rotations` and :func:`equivalent_poses` — the in-plane turn ``M_k`` of each
  labelling, and the poses that look the same as a given one;
- :func:`attitude_error_up_to_symmetry` — the attitude error to the nearest of them.

Convention: a detection has labelling k when its corner i is the truth's corner ``L_k[i]``
(``corners[i] ≈ truth_corners[L_k[i]]``). Corner ``L_k[i]`` lies where ``M_k`` turns corner i
(``X[L_k[i]] = M_k · X[i]``, X the target's corners, turned about the board's centre), so the pose an
estimator recovers from such a detection is the true one with the board turned by ``M_k``:
``R · M_k`` (and the same k names it in both :func:`nearest_labelling` and
:func:`attitude_error_up_to_symmetry`). On an asymmetric board K = 1: everything is the identity.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from checkerpose import Pose, Target
from checkerpose.rotations import attitude_error, nearest_rotation

__all__ = ["attitude_error_up_to_symmetry", "equivalent_poses", "labelling_rotations", "nearest_labelling"]


def _points(value: object, name: str, n: int) -> NDArray[np.float64]:
    """``value`` as a real (n, 2) float array, or a ValueError naming ``name``."""
    array = np.asarray(value)
    if array.shape != (n, 2) or array.dtype.kind not in "iuf":
        raise ValueError(
            f"expected {name} of shape ({n}, 2) real pixels (the target's {n} inner corners), found shape "
            f"{array.shape} of dtype {array.dtype}"
        )
    return array.astype(np.float64)


def nearest_labelling(
    corners: ArrayLike, found: ArrayLike, truth_corners: ArrayLike, target: Target
) -> tuple[NDArray[np.float64], NDArray[np.bool_], int]:
    """A detection relabelled to the labelling of the board nearest the true corners.

    Parameters
    ----------
    corners : array_like, shape (N, 2)
        Detected corners, px, in ``target.corners()`` order as the detector labelled them (NaN where not found).
    found : array_like of bool, shape (N,)
        Which corners were found.
    truth_corners : array_like, shape (N, 2)
        The true corners, px, in ``target.corners()`` order; NaN where the truth has none (not compared).
    target : Target
        N = its inner corners; K = ``len(target.labellings())`` labellings are tried.

    Returns
    -------
    corners : ndarray, shape (N, 2)
        The detection relabelled so that corner i is the truth's corner i under labelling k
        (``relabelled[L_k[i]] = corners[i]``); with k = 0 a copy of the input.
    found : ndarray of bool, shape (N,)
        ``found`` relabelled the same way.
    k : int
        The detection's labelling, an index into ``target.labellings()``: the one of least RMS distance
        (px) between the relabelled found corners and the truth, over the same corners for every k (those
        found whose truth is finite under every labelling); the lowest k on a tie. 0 when no corner can be
        compared (nothing found, or no truth there) and on an asymmetric board.

    Raises
    ------
    ValueError
        ``corners`` or ``truth_corners`` not of shape (N, 2) real numbers, ``found`` not (N,) booleans, or
        a corner marked found that is NaN or infinite.
    """
    n = target.pattern[0] * target.pattern[1]
    corners = _points(corners, "corners", n)
    truth = _points(truth_corners, "truth_corners", n)
    found = np.asarray(found)
    if found.shape != (n,) or found.dtype != np.bool_:
        raise ValueError(f"expected found of shape ({n},) booleans, found shape {found.shape} of dtype {found.dtype}")
    if not np.all(np.isfinite(corners[found])):
        bad = int(np.flatnonzero(found & ~np.all(np.isfinite(corners), axis=1))[0])
        raise ValueError(f"expected finite corners where found is True, found {corners[bad].tolist()} at corner {bad}")
    labellings = target.labellings()
    # corner i of the detection is the truth's corner labelling[i]: compared where every labelling has a truth
    compared = found & np.all(np.isfinite(truth[labellings]), axis=(0, 2))
    best_k = 0
    if compared.any():
        mean_squares = [np.mean(np.sum((corners[compared] - truth[L[compared]]) ** 2, axis=1)) for L in labellings]
        best_k = int(np.argmin(mean_squares))
    labelling = labellings[best_k]
    relabelled = np.empty_like(corners)
    relabelled_found = np.empty_like(found)
    relabelled[labelling], relabelled_found[labelling] = corners, found
    return relabelled, relabelled_found, best_k


def labelling_rotations(target: Target) -> NDArray[np.float64]:
    """The turn of the board in its plane behind each labelling, shape (K, 3, 3).

    Parameters
    ----------
    target : Target

    Returns
    -------
    ndarray, shape (K, 3, 3)
        ``M_k``, a rotation about the target's z axis with ``X[L_k[i]] = M_k · X[i]`` for every corner
        (X = ``target.corners()``, mm, centred on the board): the identity, then diag(−1, −1, 1) for the half
        turn, then the quarter turns on a square board of odd counts. Fitted to the corners (least squares,
        then the nearest rotation), so each row of :meth:`~checkerpose.Target.labellings` is checked to be a
        rotation of the board.

    Raises
    ------
    ValueError
        If a labelling is not a rotation of the board's corners (a bug in ``labellings``, never a user's board).
    """
    points = target.corners()
    centre = points.mean(axis=0)
    planar = points[:, :2] - centre[:2]
    rotations = []
    for k, labelling in enumerate(target.labellings()):
        # planar[labelling] = planar @ M2ᵀ, solved for M2ᵀ
        transposed, *_ = np.linalg.lstsq(planar, planar[labelling], rcond=None)
        M = np.eye(3)
        M[:2, :2] = transposed.T
        M = nearest_rotation(M)
        residual = np.max(np.abs(planar @ M[:2, :2].T - planar[labelling]))
        if residual > 1e-9 * target.square_mm * max(target.pattern):
            raise ValueError(
                f"expected labelling {k} of the target to be a rotation of its corners, off by {residual} mm"
            )
        rotations.append(M)
    return np.stack(rotations)


def equivalent_poses(pose: Pose, target: Target) -> list[Pose]:
    """The poses of ``target`` that an image cannot tell from ``pose``: the board turned by each labelling.

    Parameters
    ----------
    pose : Pose
        camera_from_target, mm.
    target : Target

    Returns
    -------
    list of K Pose
        Pose k = ``pose`` with the board turned by ``M_k`` (:func:`labelling_rotations`) about its normal
        through its centre c: ``R_k = R · M_k``, ``t_k = t + R·c − R_k·c`` (c = 0 for a :class:`Target`,
        so t_k = t). Pose k puts corner i where ``pose`` puts corner ``L_k[i]``: it is the pose recovered
        from a detection of labelling k. The first is ``pose`` itself.
    """
    centre = target.corners().mean(axis=0)
    return [Pose(pose.R @ M, pose.t + pose.R @ centre - pose.R @ M @ centre) for M in labelling_rotations(target)]


def attitude_error_up_to_symmetry(R_true: ArrayLike, R_estimated: ArrayLike, target: Target) -> tuple[float, int]:
    """The attitude error of an estimate of a symmetric board's pose, up to the board's symmetry.

    Parameters
    ----------
    R_true, R_estimated : array_like, shape (3, 3)
        Rotations, camera_from_target.
    target : Target

    Returns
    -------
    error_deg : float
        ``min_k δθ(R_true · M_k, R_estimated)`` in degrees (δθ the angle of ``R_a R_bᵀ``, Horn 1999;
        :func:`~checkerpose.rotations.attitude_error`), in [0, 180].
    k : int
        The labelling of the nearest equivalent (lowest on a tie): the estimate is a pose of the board turned
        by ``M_k`` — the k :func:`nearest_labelling` gives for the detection it was estimated from.

    Raises
    ------
    ValueError
        If a rotation is not of shape (3, 3).
    """
    R_true, R_estimated = (np.asarray(R, dtype=np.float64) for R in (R_true, R_estimated))
    for name, R in (("R_true", R_true), ("R_estimated", R_estimated)):
        if R.shape != (3, 3):
            raise ValueError(f"expected {name} of shape (3, 3), found shape {R.shape}")
    errors = np.degrees(attitude_error(R_true @ labelling_rotations(target), R_estimated))
    k = int(np.argmin(errors))
    return float(errors[k]), k
