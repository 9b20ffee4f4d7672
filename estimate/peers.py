"""The peers' solvers as estimators, registered when ``checkerpose[peers]`` is installed.

:func:`peer_estimators` names each peer's estimator whose library imports here (PoseLib, pycolmap); a
missing library registers nothing and says nothing.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["peer_estimators"]


def peer_estimators() -> dict[str, Callable]:
    """Name → estimator function of every peer whose library is installed (none yet)."""
    return {}
