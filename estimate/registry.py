"""The estimator registry: one :class:`~checkerpose.estimate._spec.EstimatorSpec` per estimator.

Each spec is built from the metadata its function declares where it is
defined (:func:`~checkerpose.estimate._spec.estimator_metadata`), plus its
batched form. :data:`ESTIMATORS` and :data:`MIN_POINTS` are views of
:data:`ESTIMATOR_SPECS`; a user's ``module:function`` (or callable) gets a
spec from the same optional attributes on its function.
"""

from __future__ import annotations

from collections.abc import Callable
from types import MappingProxyType

from checkerpose.estimate._estimate import Estimate
from checkerpose.estimate._spec import EstimatorSpec, spec_from_function
from checkerpose.estimate.batch import perspective_batch, projective_batch
from checkerpose.estimate.church import church, church4
from checkerpose.estimate.opencv import cv_ap3p, cv_epnp, cv_ippe, cv_iterative, cv_ransac, cv_sqpnp
from checkerpose.estimate.peers import missing_peer_estimators, peer_estimators
from checkerpose.estimate.perspective import perspective
from checkerpose.estimate.projective import projective
from checkerpose.estimate.projective_svd import projective_svd
from checkerpose.estimate.ransac import ransac
from checkerpose.plugins import resolve

__all__ = ["ESTIMATORS", "ESTIMATOR_SPECS", "MIN_POINTS", "EstimatorSpec", "estimator_spec", "get_estimator"]

_BATCHED: dict[Callable, Callable] = {projective: projective_batch, perspective: perspective_batch}

#: Every built-in estimator's spec, by name, in display order.
ESTIMATOR_SPECS: dict[str, EstimatorSpec] = {
    function.__name__: spec_from_function(function.__name__, function, _BATCHED.get(function))
    for function in (
        projective,
        projective_svd,
        perspective,
        church,
        church4,
        cv_iterative,
        cv_ippe,
        cv_sqpnp,
        cv_epnp,
        cv_ap3p,
        ransac,
        cv_ransac,
    )
}
# The peers' estimators (checkerpose[peers]), after the built-ins, where their libraries are installed.
ESTIMATOR_SPECS.update({name: spec_from_function(name, function) for name, function in peer_estimators().items()})

#: Name → estimator function (derived from :data:`ESTIMATOR_SPECS`).
ESTIMATORS: MappingProxyType[str, Callable[..., Estimate]] = MappingProxyType(
    {name: spec.function for name, spec in ESTIMATOR_SPECS.items()}
)

#: Fewest points each estimator accepts (derived from :data:`ESTIMATOR_SPECS`; ``church`` and
#: ``church4`` take exactly that many, see :attr:`EstimatorSpec.exact_points`).
MIN_POINTS: MappingProxyType[str, int] = MappingProxyType(
    {name: spec.min_points for name, spec in ESTIMATOR_SPECS.items()}
)


def get_estimator(name: str | Callable[..., Estimate]) -> Callable[..., Estimate]:
    """A registered name, ``"module:function"``, or a callable → the estimator."""
    return resolve(name, ESTIMATORS, "estimator", missing_peer_estimators())


def estimator_spec(name: str | Callable[..., Estimate]) -> EstimatorSpec:
    """A registered name, ``"module:function"``, or a callable → its :class:`EstimatorSpec`.

    A registered name (or a built-in estimator's function) gives its registered spec. Any other
    function gets one from its optional attributes ``min_points``, ``exact_points``,
    ``planar_only``, ``several_exact_fits`` and ``method`` (defaults: 3, None, False, False, its
    docstring's first line); its name is the ``module:function`` given, or the function's
    ``__name__``.

    Raises
    ------
    ValueError
        An unknown name, a ``module:function`` that cannot be loaded (see
        :func:`checkerpose.plugins.resolve`), or an attribute of the wrong type.
    """
    if isinstance(name, str) and name in ESTIMATOR_SPECS:
        return ESTIMATOR_SPECS[name]
    function = get_estimator(name)
    for spec in ESTIMATOR_SPECS.values():
        if spec.function is function:
            return spec
    label = name if isinstance(name, str) else getattr(function, "__name__", repr(function))
    return spec_from_function(label, function)
