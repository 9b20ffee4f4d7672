"""End-to-end scoring: every item × detector × estimator × point subset against the truth.

Items are a generated dataset (``<id>.json`` ground truth beside each sensor
image) or a folder of photographs with a camera file (K and OpenCV
distortion coefficients): :mod:`checkerpose.eval.items`. Each item is scored
in three steps, detect, estimate and score (:mod:`checkerpose.eval.scoring`),
on every point subset (:mod:`checkerpose.subsets`: ``all``, ``outer4``,
``three``); the rows and the corner residuals are written by
:mod:`checkerpose.eval.results`. Without ground truth each row reports the
reprojection error, the agreement with the perspective estimate and the
estimated pose instead of the errors.

This module is the orchestration: items × workers, how each detector and
estimator is called (a time limit per call, user plugins in supervised child
processes), Ctrl-C, and the rows' order. Nothing untrusted is scored, and
one bad item never stops a run: a truth file that is not valid, an image that
cannot be read or whose size differs from its truth, and a detector or
estimator that raises, returns the wrong type or does not return in time
each become failed rows (``ok`` false) with a reason naming the file and what
was expected and found. A row that is a plugin's fault has a reason starting
with :data:`~checkerpose.eval.results.PLUGIN_ERROR_PREFIX`.

A run may name the user's image pipeline (:mod:`checkerpose.eval.pipeline`: ``fn(image, metadata) ->
image``, their ISP): it runs once per item on the sensor image, before every detector, as a user's
plugin (a supervised worker, the per-call time limit); one that raises, overruns or returns no image of
the input's size fails that item's rows with the reason (``plugin error: pipeline NAME …``).

A run may inject outliers (:class:`checkerpose.eval.outliers.OutlierSettings`): after detection, some of
each item × detector's found corners are moved, from a stream of the seed, the item's name and the
detector's (:mod:`checkerpose.eval.scoring`, "Outliers"), so the rows are the same at any worker count.
"""

from __future__ import annotations

import functools
import signal
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Executor
from concurrent.futures.process import BrokenProcessPool

from tqdm import tqdm

from checkerpose.detect import DETECTORS, get_detector, target_kinds
from checkerpose.detect.peers import peer_detectors
from checkerpose.estimate import ESTIMATORS, estimator_spec
from checkerpose.estimate.peers import peer_estimators
from checkerpose.eval.items import Item
from checkerpose.eval.outliers import OutlierSettings
from checkerpose.eval.parallel import configure_threads, in_supervised_worker, parallel_map, plugin_call, supervised_map
from checkerpose.eval.pipeline import load_pipeline, pipeline_name
from checkerpose.eval.results import PLUGIN_ERROR_PREFIX
from checkerpose.eval.scoring import PluginError, PluginTimeout, failed_rows
from checkerpose.eval.scoring import score_item as score_item_fully
from checkerpose.io import Argument, WordedValueError, is_finite_number
from checkerpose.plugins import load_callable, refuse_repeated

__all__ = ["CallTimeout", "call_plugin", "call_with_timeout", "is_builtin", "methods", "run", "score_item"]


# --- calling plugins ----------------------------------------------------------------------------


class CallTimeout(BaseException):
    """Raised in a call that overran its time limit.

    A BaseException, like KeyboardInterrupt, so that a plugin's ``except Exception`` cannot swallow it
    (a user plugin's worker process is killed if it swallows even this: see :func:`run`)."""


def _raise_timeout(signum, frame):
    raise CallTimeout()


def call_with_timeout(function: Callable, args: tuple, timeout_s: float | None):
    """``function(*args)``, raising :class:`CallTimeout` if it does not return within ``timeout_s`` seconds.

    In a process's main thread (in-process runs, the local pool's spawned workers) a SIGALRM timer
    interrupts the call: Python code stops at once, a long C call when it next returns to Python.
    Elsewhere (dask runs tasks in worker threads, where signals cannot be set) the call runs in a
    helper thread that is abandoned when it overruns: the caller goes on, the stuck call keeps its
    (daemon) thread until it ends or the worker exits.
    """
    if timeout_s is None:
        return function(*args)
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        previous = signal.signal(signal.SIGALRM, _raise_timeout)
        start = time.monotonic()
        outer_delay, outer_interval = signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            return function(*args)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
            if outer_delay > 0:  # someone else's timer was running: give it back what is left of it
                left = max(outer_delay - (time.monotonic() - start), 1e-6)
                signal.setitimer(signal.ITIMER_REAL, left, outer_interval)
    outcome: dict = {}

    def target():
        try:
            outcome["value"] = function(*args)
        except BaseException as error:  # handed to the caller below
            outcome["error"] = error

    helper = threading.Thread(target=target, name="checkerpose-plugin-call", daemon=True)
    helper.start()
    helper.join(timeout_s)
    if helper.is_alive():
        raise CallTimeout()
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def _name(plugin: str | Callable) -> str:
    if isinstance(plugin, str):
        return plugin
    return f"{getattr(plugin, '__module__', '?')}:{getattr(plugin, '__qualname__', repr(plugin))}"


def call_plugin(name: str, function: Callable, args: tuple, timeout_s: float | None = None):
    """Call a detector, estimator or pipeline (a :data:`~checkerpose.eval.scoring.PluginCall`); :class:`PluginError`
    if it raised or overran ``timeout_s`` seconds (:class:`PluginTimeout`).

    A ``ValueError`` from a built-in method (:func:`is_builtin`) is its documented refusal of an input
    (degenerate corners, an image too small) and is passed on; from a user's plugin it is the plugin's fault.
    """
    # a KeyboardInterrupt in a supervised worker (which ignores SIGINT) is the plugin's own doing
    caught = (Exception, SystemExit, KeyboardInterrupt) if in_supervised_worker() else (Exception, SystemExit)
    try:
        with plugin_call(name, timeout_s):
            return call_with_timeout(function, args, timeout_s)
    except CallTimeout:
        raise PluginTimeout(f"{PLUGIN_ERROR_PREFIX}{name} did not return within {timeout_s:g} s") from None
    except ValueError as error:
        if is_builtin(name):
            raise
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{name} raised ValueError: {error}") from None
    except caught as error:
        raise PluginError(f"{PLUGIN_ERROR_PREFIX}{name} raised {type(error).__name__}: {error}") from None


def _check_outliers(outliers: object) -> None:
    if outliers is not None and not isinstance(outliers, OutlierSettings):
        raise ValueError(
            "expected outliers to be a checkerpose.eval.outliers.OutlierSettings or None, "
            f"found {type(outliers).__name__}"
        )


def _check_timeout(call_timeout_s: float | None) -> None:
    if call_timeout_s is not None and (not is_finite_number(call_timeout_s) or call_timeout_s <= 0):
        raise ValueError(
            f"expected call_timeout_s to be a positive number of seconds or None, found {call_timeout_s!r}"
        )


# --- scoring ------------------------------------------------------------------------------------


def is_builtin(name: str) -> bool:
    """Whether ``name`` is a built-in detector or estimator (run in this process); else a user's plugin.

    A built-in named by its ``module:function`` (``checkerpose.estimate.perspective:perspective``, or the
    function itself, which :func:`methods` names so) is a built-in too: it is our code, so its ValueError is its
    documented refusal of an input (not a plugin error) and it needs no supervised worker process.
    """
    if name in PEERS:
        return False
    if name in DETECTORS or name in ESTIMATORS:
        return True
    if ":" not in name:
        return False
    try:
        function = load_callable(name)
    except ValueError:
        return False
    return any(
        function is builtin
        for registry in (DETECTORS, ESTIMATORS)
        for name, builtin in registry.items()
        if name not in PEERS
    )


def score_item(
    item: Item,
    detectors: Iterable[str],
    estimators: Iterable[str],
    threads: int = 1,
    *,
    call_timeout_s: float | None = None,
    pipeline: str | Callable | None = None,
    outliers: OutlierSettings | None = None,
    photometric: bool = False,
) -> list[dict]:
    """Every detector × subset × estimator row of one item, in this process (sorted as :func:`run`'s).

    Never raises for a bad item or a broken plugin: those are failed rows with their reason. A detector,
    estimator or ``pipeline`` call that does not return within ``call_timeout_s`` seconds is a plugin error
    (and that plugin is not called again for this item). The corner residuals too:
    :func:`checkerpose.eval.scoring.score_item`. ``pipeline``, ``outliers`` and ``photometric`` as for :func:`run`.

    Raises
    ------
    ValueError
        A bad ``call_timeout_s``, or a pipeline that cannot be loaded (usage errors).
    """
    _check_timeout(call_timeout_s)
    pipeline = _pipeline(pipeline)
    _check_outliers(outliers)
    detectors, estimators = [_name(d) for d in detectors], [_name(e) for e in estimators]
    rows, _ = _score_task(item, detectors, estimators, call_timeout_s, {}, pipeline, outliers, photometric, threads)
    return sorted(rows, key=_sort_key)


def _pipeline(pipeline: str | Callable | None) -> str | None:
    """The pipeline's name, checked to load (the workers load it by name); None without one."""
    if pipeline is None:
        return None
    name = pipeline_name(pipeline)
    load_pipeline(name)
    return name


def _score_task(
    item: Item,
    detectors: list[str],
    estimators: list[str],
    call_timeout_s: float | None,
    broken: dict[str, str],
    pipeline: str | None,
    outliers: OutlierSettings | None,
    photometric: bool,
    threads: int,
) -> tuple[list[dict], list[dict]]:
    """A worker's task: the rows and corner rows of one item. ``broken``: plugins not to call on this item
    (they ended or hung their worker process), with the reason of their rows; ``pipeline``: the image
    pipeline's ``module:function`` or None; ``outliers``: the injection or None; ``photometric``: whether
    to compute the item's photometric bound."""
    try:
        configure_threads(threads)
        call = functools.partial(call_plugin, timeout_s=call_timeout_s)
        scored = score_item_fully(item, detectors, estimators, call, broken, pipeline, outliers, photometric)
    except Exception as error:  # e.g. a thread setting failing in a worker: the item fails, the run goes on
        return _internal_failure(item, detectors, f"{type(error).__name__}: {error}")
    return scored.rows, scored.corners


def _internal_failure(item: Item, detectors: list[str], why: str) -> tuple[list[dict], list[dict]]:
    return failed_rows(item, detectors, f"internal error scoring {item.name}: {why}"), []


def _on_worker_death(task: tuple, plugin: str | None, why: str) -> tuple:
    """A supervised worker died or hung on ``task``: score the item again without that plugin (its rows
    carry the reason), or — if it died outside any plugin call — fail the item."""
    item, detectors, estimators, call_timeout_s, broken, pipeline, outliers, photometric = task
    if plugin is None or plugin in broken:
        return "result", _internal_failure(
            item, detectors, f"its worker process failed outside any detector, estimator or pipeline call: it {why}"
        )
    reason = f"{PLUGIN_ERROR_PREFIX}{plugin} {why} while scoring {item.name}"
    return "task", (
        item,
        detectors,
        estimators,
        call_timeout_s,
        {**broken, plugin: reason},
        pipeline,
        outliers,
        photometric,
    )


def _sort_key(row: dict) -> tuple:
    return (row["item"], row["detector"], row["subset"] or "", row["estimator"] or "")


#: The peers' detectors and estimators registered here (checkerpose[peers]): run by name only, and like a user's
#: plugin in a supervised worker (a peer's native code may end its process).
PEERS = frozenset(peer_detectors()) | frozenset(peer_estimators())


def default_detectors(kinds: Iterable[str] = ("checker",)) -> list[str]:
    """The built-in detectors (not the peers') that take a target of any of ``kinds``, in registry order."""
    wanted = set(kinds)
    return [name for name, function in DETECTORS.items() if name not in PEERS and wanted & set(target_kinds(function))]


def methods(
    detectors: Iterable[str | Callable] | None = None,
    estimators: Iterable[str | Callable] | None = None,
    kinds: Iterable[str] | None = None,
) -> tuple[list[str], list[str]]:
    """The detectors and estimators a run calls, by name, each checked to resolve.

    Parameters
    ----------
    detectors, estimators : iterable of (name, ``module:function`` or callable), optional
        None: every built-in one (:data:`~checkerpose.detect.DETECTORS`, :data:`~checkerpose.estimate.ESTIMATORS`,
        without the peers', which run only when named); the detectors those that take a target of ``kinds``.
    kinds : iterable of str, optional
        The items' target kinds (:data:`~checkerpose.target.TARGET_KINDS`) the default detectors must take
        (default: every kind).

    Returns
    -------
    detectors, estimators : list of str
        The names as given (a callable as its ``module:function``): the rows' ``detector`` and ``estimator``.

    Raises
    ------
    ValueError
        An unknown name or a ``module:function`` that cannot be loaded
        (:func:`checkerpose.detect.get_detector`, :func:`checkerpose.estimate.estimator_spec`), or one
        function named twice (a name given twice, or a built-in by its name and by its ``module:function``:
        their rows would share one key).
    """
    if detectors is None:
        detectors = default_detectors(("checker", "charuco") if kinds is None else kinds)
    if estimators is None:
        estimators = [name for name in ESTIMATORS if name not in PEERS]
    detectors = [_name(d) for d in detectors]
    estimators = [_name(e) for e in estimators]
    refuse_repeated([(name, get_detector(name)) for name in detectors], "detector")
    refuse_repeated([(name, estimator_spec(name).function) for name in estimators], "estimator")
    return detectors, estimators


def run(
    items: list[Item],
    detectors: Iterable[str | Callable] | None = None,
    estimators: Iterable[str | Callable] | None = None,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    progress: bool = False,
    corners: list[dict] | None = None,
    call_timeout_s: float | None = None,
    pipeline: str | Callable | None = None,
    outliers: OutlierSettings | None = None,
    photometric: bool = False,
) -> list[dict]:
    """Score every item; rows sorted by item, detector, subset, estimator.

    ``detectors`` and ``estimators`` as in :func:`methods` (None: every built-in one; the detectors those that
    take the items' targets, e.g. ``charuco`` only on ChArUco boards). If ``corners`` is a
    list, it is extended with the per-corner detection residuals. Bad items and broken plugins are failed
    rows (see :func:`score_item`); ``call_timeout_s`` bounds each detector, estimator and pipeline call.

    ``pipeline`` is the user's image pipeline, ``"module:function"`` or a callable importable by its
    ``module:qualname`` (:mod:`checkerpose.eval.pipeline`): ``fn(image, metadata) -> image`` on each item's
    sensor image, once, before every detector. Its failure on an item (it raised, overran, or returned no
    image of the input's height and width, a dtype other than uint8/uint16/float32/float64, or NaN) fails
    that item's rows with the reason, which starts ``"plugin error: pipeline NAME"``.

    ``outliers`` injects outliers into each item × detector's found corners after detection (the module's
    docstring); the rows carry ``n_outliers`` and the inlier columns, the corner rows ``outlier``.

    ``photometric`` computes each item's photometric bound (:func:`checkerpose.eval.scoring.photometric_columns`):
    ``photometric_crlb_rot_deg`` on every row of the item, or ``photometric_reason`` saying why there is none.
    It is computed once per item from its truth alone (the same at any worker count), in the item's worker,
    at ~0.4 s of one core an item of 640×480 (the exact oracle's central differences; ~3 s through a lens),
    as much as scoring it with every built-in detector and estimator. Off by default here: the gate and the
    sweeps call this once per detector × estimator and need no bound; ``checkerpose run`` turns it on.

    When a user's plugin (not a built-in) or a pipeline is named and no executor is given, every item is
    scored in a supervised child process (``workers`` of them; the first costs a few seconds to start): a plugin
    that ends its process (``os._exit``, a segfault) or does not return within ``call_timeout_s`` plus
    :data:`~checkerpose.eval.parallel.KILL_GRACE_S` (its process is killed, even if it catches
    :class:`CallTimeout`) is a plugin error on that item, whose rows of the other methods are scored
    again in a fresh process; the run goes on.

    Raises
    ------
    ValueError
        An unknown detector or estimator name, a pipeline that cannot be loaded, a bad ``call_timeout_s``
        or ``outliers`` (usage errors).
    """
    _check_timeout(call_timeout_s)
    _check_outliers(outliers)
    kinds = {item.target.kind for item in items if item.target is not None} or {"checker"}
    detectors, estimators = methods(detectors, estimators, kinds)
    pipeline = _pipeline(pipeline)
    rows: list[dict] = []
    tasks = [(item, detectors, estimators, call_timeout_s, {}, pipeline, outliers, bool(photometric)) for item in items]
    supervised = executor is None and (
        pipeline is not None or not all(is_builtin(name) for name in detectors + estimators)
    )
    results = (
        supervised_map(_score_task, tasks, workers, _on_worker_death)
        if supervised
        else parallel_map(_score_task, tasks, workers, executor)
    )
    with tqdm(total=len(items), desc="run", unit="image", disable=not progress) as bar:
        try:
            for item_rows, item_corners in results:
                rows.extend(item_rows)
                if corners is not None:
                    corners.extend(item_corners)
                bar.update(1)
        except BrokenProcessPool as error:
            raise WordedValueError(
                f"a worker process died while scoring ({error}): a detector or estimator may "
                "have crashed the interpreter; rerun with ",
                Argument("workers", 1),
                " to see which item",
            ) from error
    if corners is not None:
        corners.sort(key=lambda c: (c["item"], c["detector"], c["corner"]))
    return sorted(rows, key=_sort_key)
