"""Name → function lookup, and loading a user's own ``module:function``.

Each stage keeps its own table (estimators in ``checkerpose.estimate``,
detectors in ``checkerpose.detect``); this module only knows how to find a
name in a table or import ``package.module:function``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import TypeVar

__all__ = ["installed_plugins", "load_callable", "missing_plugins", "refuse_repeated", "resolve"]


def load_callable(spec: str, kind: str = "") -> Callable:
    """Import ``"package.module:function"`` and return the callable.

    Parameters
    ----------
    spec : str
    kind : str
        What it is loaded as, for the message ("pipeline", "detector"); "" for none.

    Raises
    ------
    ValueError
        If ``spec`` is not of that form, the module cannot be imported — whatever its import raised
        (an ImportError, a SyntaxError, any exception, even ``SystemExit``; ``KeyboardInterrupt`` is passed
        on) —, or the attribute is missing or not callable.
    """
    module_name, sep, attribute = spec.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(f"expected 'module:function', found {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except (Exception, SystemExit) as error:  # the user's module, broken at import: their fault, worded
        where = f" for {kind}" if kind else ""
        raise ValueError(
            f"cannot import module {module_name!r}{where} (named in {spec!r}): {type(error).__name__}: {error}"
        ) from None
    target = module
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"module {module_name!r} has no attribute {attribute!r} (from {spec!r})")
        target = getattr(target, part)
    if not callable(target):
        raise ValueError(f"expected {spec!r} to name a callable, found {type(target).__name__}")
    return target


def refuse_repeated(named: Iterable[tuple[str, Callable]], kind: str, where: str = "") -> None:
    """Refuse a callable named twice: one name given twice, or a registered name and its ``module:function``.

    Parameters
    ----------
    named : iterable of (str, callable)
        Each name as given and what it resolved to (:func:`resolve`); callables are compared by identity.
    kind : str
        What they are, for the message ("estimator", "detector").
    where : str
        Said after the names (e.g. " on subset 'all'").

    Raises
    ------
    ValueError
        Naming both spellings of the first callable named twice.
    """
    first: dict[int, tuple[str, Callable]] = {}  # id → (its first name, the callable, kept alive for its id)
    for name, function in named:
        if id(function) in first:
            earlier = first[id(function)][0]
            twice = (
                f"{kind} {name!r} is named twice{where}"
                if earlier == name
                else f"{kind}s {earlier!r} and {name!r} are the same function{where}"
            )
            raise ValueError(f"{twice}: expected each {kind} once")
        first[id(function)] = (name, function)


def resolve(
    name: str | Callable, registry: Mapping[str, Callable], kind: str, missing: Mapping[str, str] | None = None
) -> Callable:
    """A registered name, a ``module:function`` spec, or a callable → the callable.

    Parameters
    ----------
    name : str or callable
    registry : mapping of str to callable
    kind : str
        What is looked up, for the error message ("estimator", "detector").
    missing : mapping of str to str, optional
        Names that are not registered here because something is not installed → what to install (e.g. a
        peer's name → "checkerpose[peers] (PoseLib)"): the error then says so.
    """
    if callable(name):
        return name
    if name in registry:
        return registry[name]
    if ":" in name:
        return load_callable(name, kind)
    if missing and name in missing:
        raise ValueError(f"{kind} {name!r} is not installed here: install {missing[name]} to use it")
    raise ValueError(f"unknown {kind} {name!r}: expected one of {sorted(registry)} or 'module:function'")


C = TypeVar("C", bound=Callable)


def installed_plugins(by_library: Mapping[str, Mapping[str, C]]) -> dict[str, C]:
    """Name → function of every optional plugin whose library imports here.

    Parameters
    ----------
    by_library : mapping of str to (mapping of str to callable)
        Each library's importable name → the plugins it provides, by the name each is registered under.
    """
    found: dict[str, C] = {}
    for library, plugins in by_library.items():
        try:
            importlib.import_module(library)
        except ImportError:
            continue
        found.update(plugins)
    return found


def missing_plugins(by_library: Mapping[str, Mapping[str, Callable]], install: Mapping[str, str]) -> dict[str, str]:
    """Name → what to install (``install[library]``), for every plugin of ``by_library`` whose library does not
    import here: the ``missing`` of :func:`resolve`, so that asking for one says what to install."""
    registered = installed_plugins(by_library)
    return {
        name: install[library] for library, plugins in by_library.items() for name in plugins if name not in registered
    }
