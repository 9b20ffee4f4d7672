"""The peers' corner detectors as detectors, registered when ``checkerpose[peers]`` is installed.

:func:`peer_detectors` names each peer's detector whose library imports here (libcbdetect,
chess-corners); a missing library registers nothing and says nothing.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["peer_detectors"]


def peer_detectors() -> dict[str, Callable]:
    """Name → detector function of every peer whose library is installed (none yet)."""
    return {}
