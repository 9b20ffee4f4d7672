"""Dataset generation: a config → N rendered items with exact ground truth, deterministic and resumable.

This module orchestrates the rendering and owns the folder (what checkerpose may write, remove and
record there). The config is parsed and checked in :mod:`checkerpose.eval.config`, the poses and
seeds are drawn in :mod:`checkerpose.eval.sampling`, the manifest is read by
:mod:`checkerpose.eval.manifest` and the BOP layout written by :mod:`checkerpose.eval.bop`.

* Each item's seed is ``SeedSequence(root_seed, spawn_key=(i,))``: its pose,
  its render and its noise depend on nothing but the config and i — not on
  the worker that made it or when.
* Every file is written to a temporary name and renamed; an item's JSON is
  written last, so an item is complete exactly when its JSON exists. Re-running
  skips complete items and removes temporary files a killed run left.
* ``manifest.json`` holds the config, its hash, the root seed, the versions and
  every file checkerpose wrote. The same config with a count no smaller resumes
  (a larger count adds items); another config is refused unless ``force``, and
  ``force`` removes only the files the manifest lists. A ``manifest.json`` that
  is not checkerpose's is refused even with ``force``; a file checkerpose did not
  write is never deleted or overwritten.
* Work goes through a ``concurrent.futures.Executor``: a local process pool,
  or ``dask.distributed.Client(address).get_executor()``. Each worker sets
  its own thread counts (Dr.Jit, OpenCV, numba) so workers × threads ≤ cores.
"""

from __future__ import annotations

import json
import re
from concurrent.futures import Executor
from pathlib import Path, PurePosixPath

import numpy as np
from tqdm import tqdm

from checkerpose import Pose
from checkerpose.eval import bop
from checkerpose.eval.config import ConfigError, DatasetConfig, parse_dataset
from checkerpose.eval.manifest import (
    FAILURES_FILE,
    MANIFEST_FILE,
    MANIFEST_SCHEMA,
    Manifest,
    ManifestError,
    read_manifest,
)
from checkerpose.eval.parallel import configure_threads, discard_idle, parallel_map, supervised_map
from checkerpose.eval.pipeline import apply_pipeline, load_pipeline, pipeline_metadata, pipeline_provenance
from checkerpose.eval.sampling import item_occluder, item_pose, item_seed
from checkerpose.io import (
    FORCE,
    Argument,
    ExistingFileError,
    JSONFileError,
    atomic_path,
    is_finite_number,
    path_inside,
    read_json,
    write_json,
)
from checkerpose.provenance import provenance
from checkerpose.render import CheckerScene
from checkerpose.render.output import item_paths, photograph, write_exr
from checkerpose.render.sensor import SensorModel
from checkerpose.visibility import VISIBLE_MARGIN_PX, Occluder, visible_corners

__all__ = [
    "RENDER_VERSIONS",
    "generate",
    "make_item",
    "manifest_document",
    "read_own_manifest",
    "write_bop",
]

#: The versions a dataset's renders depend on (:func:`checkerpose.provenance.provenance`'s keys): its
#: manifest records them, and a folder rendered with others is not resumed.
RENDER_VERSIONS = ("checkerpose", "mitsuba", "drjit")
# The dataset folder, named in messages (checkerpose.io.WordedError); a command's option may word it.
_OUT_DIR = Argument("out_dir")

# --- workers ------------------------------------------------------------------------------------
_SCENES: dict[str, CheckerScene] = {}


def _scene_for(config: DatasetConfig) -> CheckerScene:
    scene = _SCENES.get(config.digest)
    if scene is None:
        radiance = None if config.occluder is None else config.occluder.radiance
        scene = CheckerScene(config.camera, config.target, config.render, occluder_radiance=radiance)
        _SCENES.clear()
        _SCENES[config.digest] = scene
    return scene


def make_item(
    config: DatasetConfig, index: int, out_dir: str, threads: int, timeout_s: float | None = None
) -> tuple[int, str]:
    """Render item ``index`` into ``out_dir`` (a worker task); returns (index, "" or the reason it failed).

    With a config's ``[occluder]`` the item's card (:func:`checkerpose.eval.sampling.item_occluder`) is
    rendered in front of the board. Every item's truth records ``occluder`` (its record, or null),
    ``visible`` and ``visible_margin_px`` (:func:`_add_visibility`). With a config's ``pipeline``, the sensor
    image is then replaced by the pipeline's output (:func:`_apply_pipeline`); a pipeline that raises, returns
    no image of the item's size or does not return within ``timeout_s`` seconds (None: no limit) fails the item.
    """
    configure_threads(threads)
    item_id = f"{index:06d}"
    try:
        pose = item_pose(config, index)
        occluder = item_occluder(config, index, pose)
        truth = photograph(
            _scene_for(config).with_occluder(occluder),
            pose,
            config.sensor,
            int(item_seed(config, index).generate_state(1)[0]),
            out_dir,
            item_id,
            sensor_format=config.sensor_format,
            force=True,
            motion=config.motion,
        )
        _add_visibility(config, Path(out_dir), item_id, truth, pose, occluder)
        if config.pipeline is not None:
            _apply_pipeline(config, Path(out_dir), item_id, truth, timeout_s)
    except ValueError as error:  # e.g. a listed pose with the target outside the view, a pipeline's fault
        return index, str(error)
    except Exception as error:  # a renderer or library failure on this item: recorded, the rest is made
        return index, f"{type(error).__name__} while rendering item {item_id}: {error}"
    return index, ""


def _add_visibility(
    config: DatasetConfig, out_dir: Path, item_id: str, truth: dict, pose: Pose, occluder: Occluder | None
) -> None:
    """Record in item ``item_id``'s truth (and in ``truth``) its ``occluder`` (null without one), ``visible`` (per
    corner: :func:`checkerpose.visibility.visible_corners` of its corners) and ``visible_margin_px``, and rewrite
    the truth JSON: with an occluder the item is complete only then (:func:`_complete`)."""
    corners = np.asarray(truth["corners"], dtype=np.float64)
    visible = visible_corners(config.camera, config.target, pose, occluder, VISIBLE_MARGIN_PX, corners=corners)
    truth.update(
        occluder=None if occluder is None else occluder.to_dict(),
        visible=[bool(v) for v in visible],
        visible_margin_px=VISIBLE_MARGIN_PX,
    )
    paths = item_paths(out_dir, item_id, config.sensor_format, config.sensor)
    write_json(paths["truth"], truth, force=True)


def _make_item_task(
    config: DatasetConfig, index: int, out_dir: str, timeout_s: float | None, threads: int
) -> tuple[int, str]:
    """:func:`make_item` as a :func:`~checkerpose.eval.parallel.parallel_map` task (the thread budget last)."""
    return make_item(config, index, out_dir, threads, timeout_s)


def _on_item_death(task: tuple, plugin: str | None, why: str) -> tuple:
    """A supervised worker died or hung making ``task``'s item: that item fails with the reason, the rest goes
    on (:func:`checkerpose.eval.parallel.supervised_map`'s ``on_death``)."""
    index = task[1]
    if plugin is None:
        return "result", (index, f"its worker process failed outside the pipeline call: it {why}")
    return "result", (index, f"{plugin} {why}")


def _pipeline_record(pipeline: str) -> dict:
    """What an item's truth (``pipeline``) and the manifest record of the pipeline its image went through."""
    record = pipeline_provenance(pipeline)
    return {"function": record["pipeline"], "file": record["pipeline_file"], "sha256": record["pipeline_sha256"]}


def _apply_pipeline(
    config: DatasetConfig, out_dir: Path, item_id: str, truth: dict, timeout_s: float | None = None
) -> None:
    """Replace item ``item_id``'s sensor image by ``config.pipeline``'s output, then record it in its truth.

    The pipeline gets the image as ``run`` reads it (:func:`checkerpose.eval.items.read_image`, colour kept)
    and :func:`checkerpose.eval.pipeline.pipeline_metadata`. Its output is written losslessly in the item's
    format: a PNG as uint8 or uint16 as returned (a float image, in [0, 1] as every command requires of it, at
    full scale 1.0 as 16 bits), an EXR as float (integers at full scale 1.0; a colour result as its grey,
    :func:`checkerpose.eval.pipeline.to_grey`). The
    truth JSON is rewritten last with ``pipeline`` (function, file, sha256): until then the item is not
    complete (:func:`_complete`) and is made again. ``timeout_s``: the seconds the pipeline call may take
    (None: no limit).

    Raises
    ------
    checkerpose.eval.pipeline.PipelineError
        The pipeline raised, returned something other than an image of the item's size, or overran
        ``timeout_s`` (a ValueError).
    """
    import cv2
    import numpy as np

    from checkerpose.eval.items import read_image
    from checkerpose.eval.pipeline import to_grey

    paths = item_paths(out_dir, item_id, config.sensor_format, config.sensor)
    image = read_image(paths["image"], grey=False)
    raw_image = paths.get("raw_image")  # the Bayer mosaic, for a pipeline that demosaics it itself
    metadata = pipeline_metadata(item_id, paths["image"].name, config.camera, truth.get("sensor"), image, raw_image)
    output = apply_pipeline(config.pipeline, image, metadata, timeout_s=timeout_s)
    if paths["image"].suffix == ".png":
        if output.dtype.kind == "f":
            output = np.rint(output * 65535).astype(np.uint16)  # in [0, 1]: apply_pipeline refuses others
        with atomic_path(paths["image"], force=True) as temporary:
            if not cv2.imwrite(str(temporary), np.ascontiguousarray(output)):
                raise OSError(f"OpenCV could not write {paths['image']}")
    else:  # <id>_sensor.exr: float, full scale 1.0
        grey = to_grey(output)
        scale = float(np.iinfo(grey.dtype).max) if grey.dtype.kind in "ui" else 1.0
        write_exr(paths["image"], grey.astype(np.float64) / scale, {}, force=True)
    truth["pipeline"] = _pipeline_record(config.pipeline) | {"dtype": str(output.dtype)}
    write_json(paths["truth"], truth, force=True)  # last: the item is complete once its truth names the pipeline


def _complete(out_dir: Path, index: int, config: DatasetConfig) -> bool:
    """Whether item ``index`` has every file and its truth records what generate writes last — its visibility
    (:func:`_add_visibility`, after the render: an item killed between the two is not complete); with a
    pipeline, whether its truth says the pipeline ran; with an occluder, whether its truth records it."""
    paths = item_paths(out_dir, f"{index:06d}", config.sensor_format, config.sensor)
    if not all(p.exists() for p in paths.values()):
        return False
    try:
        truth = read_json(paths["truth"], "the item's truth")
    except (OSError, JSONFileError):
        return False
    if not isinstance(truth, dict) or "visible" not in truth:
        return False
    if config.occluder is not None and not isinstance(truth.get("occluder"), dict):
        return False
    if config.pipeline is None:
        return True
    record = truth.get("pipeline")
    return isinstance(record, dict) and record.get("function") == config.pipeline


# --- the folder: what checkerpose owns there -------------------------------------------------------
#: The temporary name :func:`checkerpose.io.atomic_path` gives ``<stem><suffix>`` (mkstemp's 8 characters).
_TEMPORARY = re.compile(r"\.(?P<stem>.+)\.[a-z0-9_]{8}\.tmp(?P<suffix>\.[A-Za-z0-9]+)")


def _item_files(ids: list[str], sensor_format: str, sensor: SensorModel | None = None) -> list[str]:
    """The names of the items' files, relative to the dataset folder (``sensor``: JPEG and Bayer items have
    their own, :func:`checkerpose.render.output.item_paths`)."""
    return [path.name for item_id in ids for path in item_paths(Path(), item_id, sensor_format, sensor).values()]


def _manifest_sensor(manifest: Manifest) -> SensorModel | None:
    """The sensor of the config a manifest records (it decides the items' file names); None when that config
    no longer parses (then the files of a sensor at its defaults)."""
    try:
        return parse_dataset(manifest.config).sensor
    except ConfigError:
        return None


def manifest_document(config: DatasetConfig, files: list[str] = ()) -> dict:
    """The manifest of ``config``'s dataset.

    ``items`` and ``sensor_format`` name the items' files (:func:`checkerpose.render.output.item_paths`);
    ``files`` lists every other path checkerpose has written (or is writing) in the folder, relative to
    it: ``failures.json``, the BOP export. These, the items' files and the manifest are all that
    :func:`generate` with ``force`` ever removes.
    """
    document = {
        "schema": MANIFEST_SCHEMA,
        "name": config.name,
        "config": config.raw,
        "config_sha256": config.digest,
        "seed": config.seed,
        "count": config.count,
        "items": [f"{i:06d}" for i in range(config.count)],
        "sensor_format": config.sensor_format,
        "files": sorted(set(files)),
        "versions": provenance(RENDER_VERSIONS),
    }
    if config.pipeline is not None:  # the function, its file and the file's SHA-256 (ValueError: not loadable)
        document["pipeline"] = _pipeline_record(config.pipeline)
    return document


def read_own_manifest(out_dir: Path | str) -> Manifest | None:
    """The checkerpose manifest of ``out_dir`` (:func:`checkerpose.eval.manifest.read_manifest`); None when
    there is no ``manifest.json``.

    Raises
    ------
    checkerpose.io.ExistingFileError
        If ``manifest.json`` is not checkerpose's (not JSON, a schema other than ``checkerpose.dataset/…``)
        or is damaged (its list of items or files cannot be trusted to say what checkerpose wrote):
        checkerpose touches nothing in such a folder, even with ``force``.
    """
    try:
        return read_manifest(out_dir)
    except ManifestError as error:
        if error.foreign:
            raise ExistingFileError(
                f"{error}; checkerpose touches nothing in {out_dir}, even with ",
                FORCE,
                ": choose another ",
                _OUT_DIR,
                paths=(error.path,),
            ) from None
        raise ExistingFileError(
            f"{error}; checkerpose cannot tell its files from yours and touches nothing in "
            f"{out_dir}: remove them yourself",
            paths=(error.path,),
        ) from None


def _owned(manifest: Manifest) -> set[str]:
    """Every path, relative to the folder, that ``manifest`` says checkerpose wrote."""
    items, sensor_format = list(manifest.items), manifest.sensor_format
    owned = {MANIFEST_FILE, *_item_files(items, sensor_format, _manifest_sensor(manifest)), *manifest.files}
    if not manifest.files_recorded:  # written before manifests recorded their other files
        owned.update([FAILURES_FILE, *bop.layout_files(items, sensor_format)])
    return owned


def _inside(out_dir: Path, relative: str) -> bool:
    """Whether ``out_dir/relative`` lies in ``out_dir`` once its folders' links are followed (a link at
    ``relative`` itself is checkerpose's to remove, never followed)."""
    try:
        path_inside(out_dir, relative, follow_last_link=False)
    except ValueError:
        return False
    return True


def _existing(out_dir: Path, names) -> list[str]:
    return sorted(n for n in names if (out_dir / n).exists() or (out_dir / n).is_symlink())


def _remove_owned(out_dir: Path, owned: set[str]) -> None:
    """Delete the files checkerpose wrote (never a folder's other contents), then its folders if empty."""
    for name in sorted(owned - {MANIFEST_FILE}):
        path = out_dir / name
        if _inside(out_dir, name) and (path.is_symlink() or path.is_file()):
            path.unlink()
    for folder in bop.BOP_FOLDERS:
        if (
            (out_dir / folder).is_dir()
            and not (out_dir / folder).is_symlink()
            and not any((out_dir / folder).iterdir())
        ):
            (out_dir / folder).rmdir()


def _remove_temporaries(out_dir: Path, owned: set[str]) -> None:
    """Delete the temporary files a killed run left — only those of files checkerpose owns."""
    for folder in {name.rpartition("/")[0] or "." for name in owned}:
        if not (out_dir / folder).is_dir() or not _inside(out_dir, f"{folder}/x"):
            continue
        for leftover in (out_dir / folder).glob(".*.tmp*"):
            match = _TEMPORARY.fullmatch(leftover.name)
            target = str(PurePosixPath(folder) / f"{match['stem']}{match['suffix']}") if match else None
            if target in owned and leftover.is_file():
                leftover.unlink(missing_ok=True)


def _differences(old: dict, new: dict) -> list[str]:
    """What differs between two raw configs, one line per key (sections compared key by key)."""
    lines = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            lines += [
                f"[{key}].{k}: {a.get(k)!r} → {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)
            ]
        elif json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
            lines.append(f"{key}: {a!r} → {b!r}")
    return lines


def _why_not_resumable(manifest: Manifest, config: DatasetConfig) -> str | None:
    """Why the dataset ``manifest`` describes cannot be resumed into ``config``'s; None when it can.

    Resumable: the same config (the count aside) and versions, and a count no smaller.
    """
    old = {k: v for k, v in manifest.config.items() if k != "count"}
    new = {k: v for k, v in config.raw.items() if k != "count"}
    if json.dumps(old, sort_keys=True) != json.dumps(new, sort_keys=True):
        return "another config: " + "; ".join(_differences(old, new))
    count = len(manifest.items)
    if config.count < count:
        return f"another config: {count} items, this one asks for {config.count} (a larger count resumes)"
    versions, current = manifest.versions, provenance(RENDER_VERSIONS)
    if versions != current:
        return f"another config: rendered with {versions}, this is {current}"
    if config.pipeline is not None:
        old_pipeline, new_pipeline = manifest.document.get("pipeline"), _pipeline_record(config.pipeline)
        if not isinstance(old_pipeline, dict) or old_pipeline.get("sha256") != new_pipeline["sha256"]:
            old_sha = old_pipeline.get("sha256") if isinstance(old_pipeline, dict) else None
            return (
                f"another pipeline: {config.pipeline}'s file {new_pipeline['file']} has SHA-256 "
                f"{str(new_pipeline['sha256'])[:16]}…, the items were made with {str(old_sha)[:16]}…"
            )
    return None


def _prepare_folder(config: DatasetConfig, out_dir: Path, force: bool, export_bop: bool) -> set[str]:
    """Check that ``out_dir`` can take ``config``'s dataset, clear what ``force`` allows, write the manifest.

    Returns
    -------
    set of str
        The paths checkerpose owns in the folder now, relative to it.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise ExistingFileError("expected ", _OUT_DIR, f" to be a folder, found a file: {out_dir}", paths=(out_dir,))
    manifest = read_own_manifest(out_dir)
    replace = False
    if manifest is None:
        owned: set[str] = set()
        if out_dir.exists() and any(out_dir.iterdir()) and not force:
            raise ExistingFileError(
                f"{out_dir} is not empty and has no checkerpose manifest; pass ",
                FORCE,
                " to write the dataset "
                "beside its files (checkerpose never deletes or overwrites a file it did not write)",
                paths=(out_dir,),
            )
    else:
        owned = _owned(manifest)
        reason = _why_not_resumable(manifest, config)
        if reason is not None and not force:
            raise ExistingFileError(
                f"{out_dir} holds a dataset made from {reason}; pass ",
                FORCE,
                " to replace it (only the files its manifest lists are removed)",
                paths=(manifest.path,),
            )
        replace = reason is not None
    ids = [f"{i:06d}" for i in range(config.count)]
    planned = {MANIFEST_FILE, FAILURES_FILE, *_item_files(ids, config.sensor_format, config.sensor)}
    if export_bop:
        _check_bop_occluder(config)
        bop.check_exportable(config)  # before anything is written or rendered
        planned.update(bop.layout_files(ids, config.sensor_format, config.sensor))
    foreign = [n for n in _existing(out_dir, planned) if n not in owned or not _inside(out_dir, n)]
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
        raise ExistingFileError(
            f"{out_dir} holds files checkerpose did not write where it would write its own: "
            f"{shown}; move them away (even ",
            FORCE,
            " never overwrites them)",
            paths=tuple(out_dir / n for n in foreign),
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_temporaries(out_dir, owned)
    if replace:
        _remove_owned(out_dir, owned)
    kept = (
        []
        if manifest is None or replace
        else sorted(
            _existing(
                out_dir,
                owned - {MANIFEST_FILE} - set(_item_files(list(manifest.items), config.sensor_format, config.sensor)),
            )
        )
    )
    write_json(out_dir / MANIFEST_FILE, manifest_document(config, kept), force=True)
    return {MANIFEST_FILE, *_item_files(ids, config.sensor_format, config.sensor), *kept}


def _check_bop_occluder(config: DatasetConfig) -> None:
    """Refuse the BOP layout for a dataset with an occluder: its depth image, ``mask_visib`` and
    ``visib_fract`` are of the target alone (:mod:`checkerpose.eval.bop`), and would say the card's part is
    seen."""
    if config.occluder is not None:
        raise ValueError(
            "expected no [occluder] for the BOP layout (its depth, mask_visib and visib_fract show the target "
            f"alone, nothing in front of it), found [occluder] size_fraction = {list(config.occluder.size_fraction)}"
        )


def _record(out_dir: Path, names: list[str], removed: list[str] = ()) -> None:
    """Add ``names`` to the manifest's ``files`` before they are written (a killed write stays checkerpose's);
    drop ``removed`` after they are deleted."""
    manifest = read_own_manifest(out_dir)
    files = sorted((set(manifest.files) | set(names)) - set(removed))
    if not manifest.files_recorded or files != list(manifest.files):
        write_json(out_dir / MANIFEST_FILE, dict(manifest.document, files=files), force=True)


def generate(
    config: DatasetConfig,
    out_dir: Path | str,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    force: bool = False,
    progress: bool = False,
    export_bop: bool = False,
    call_timeout_s: float | None = None,
) -> dict[int, str]:
    """Render every missing item of ``config`` into ``out_dir``.

    A folder with this config's manifest is resumed (a larger count adds items); one with another
    config's (a smaller count, another seed or setting, other versions) is refused unless ``force``,
    which removes only the files that manifest lists. A ``manifest.json`` that is not checkerpose's is
    refused even with ``force``. A non-empty folder without a manifest takes the dataset beside its
    files only with ``force``. Files checkerpose did not write are never deleted or overwritten: one at
    a name it would write is refused.

    Parameters
    ----------
    config : DatasetConfig
    out_dir : path
    workers : int
        Local worker processes when no executor is given (1: in this process).
    executor : Executor, optional
        e.g. ``dask.distributed.Client(address).get_executor()``.
    force : bool
        Replace checkerpose's dataset of another config; write into a non-empty folder without a manifest.
    progress : bool
    export_bop : bool
        Also write the BOP layout under ``out_dir/bop``.
    call_timeout_s : float, optional
        Seconds the config's pipeline may take on one item (None: no limit); past it the item fails.

    With a config's ``pipeline`` and no executor, every item is made in a supervised child process
    (``workers`` of them, :func:`checkerpose.eval.parallel.supervised_map`): a pipeline that ends its process
    (``os._exit``, a segfault) or overruns ``call_timeout_s`` plus
    :data:`~checkerpose.eval.parallel.KILL_GRACE_S` (its process is killed) fails that item with the reason
    (``"pipeline NAME ended its worker process (exit status 0)"``); the rest are
    made.

    Returns
    -------
    dict of int to str
        Items that could not be made, with the reason.

    Raises
    ------
    FileExistsError
        The folder holds another config's dataset (without ``force``), a manifest that is not
        checkerpose's, or a file checkerpose did not write at a name it would write.
    """
    out_dir = Path(out_dir)
    if int(workers) != workers or workers < 1:
        raise ValueError(f"expected workers to be a positive integer, found {workers!r}")
    if call_timeout_s is not None and (not is_finite_number(call_timeout_s) or call_timeout_s <= 0):
        raise ValueError(
            f"expected call_timeout_s to be a positive number of seconds or None, found {call_timeout_s!r}"
        )
    if config.pipeline is not None:
        load_pipeline(config.pipeline)  # a ValueError naming it before the folder is touched
    owned = _prepare_folder(config, out_dir, force, export_bop)
    todo = [(config, i, str(out_dir), call_timeout_s) for i in range(config.count) if not _complete(out_dir, i, config)]
    failures: dict[int, str] = {}
    results = (  # a user's pipeline may end or hang its process: it runs in supervised workers
        supervised_map(_make_item_task, todo, workers, _on_item_death)
        if config.pipeline is not None and executor is None
        else parallel_map(_make_item_task, todo, workers, executor)
    )
    with tqdm(total=len(todo), desc=f"generate {config.name}", unit="image", disable=not progress) as bar:
        try:
            for index, reason in results:
                if reason:
                    failures[index] = reason
                bar.update(1)
        finally:  # the workers imported this pipeline's module as its file is now: none is reused later
            discard_idle(_make_item_task)
    if failures:
        _record(out_dir, [FAILURES_FILE])
        write_json(out_dir / FAILURES_FILE, {f"{i:06d}": r for i, r in sorted(failures.items())}, force=True)
    elif FAILURES_FILE in owned:  # every item is made now: an earlier run's failures no longer hold
        (out_dir / FAILURES_FILE).unlink(missing_ok=True)
        _record(out_dir, [], removed=[FAILURES_FILE])
    if export_bop:
        write_bop(config, out_dir)
    return failures


def write_bop(config: DatasetConfig, out_dir: Path | str) -> Path:
    """The BOP layout of a generated dataset (:mod:`checkerpose.eval.bop`) under ``out_dir/bop``, for every
    item made so far. The files are recorded in the manifest before they are written.

    Raises
    ------
    ValueError
        If ``out_dir`` has no checkerpose manifest, or the dataset cannot be written in the BOP layout
        (:func:`checkerpose.eval.bop.check_exportable`: lens distortion, a target too far for 16-bit depth).
    FileExistsError
        If a file checkerpose did not write is where the export goes.
    """
    out_dir = Path(out_dir)
    manifest = read_own_manifest(out_dir)
    if manifest is None:
        raise ValueError(f"expected a generated dataset in {out_dir}, found no {MANIFEST_FILE}")
    made = [f"{i:06d}" for i in range(config.count) if (out_dir / f"{i:06d}.json").exists()]
    names = bop.layout_files(made, config.sensor_format, config.sensor)
    owned = _owned(manifest)  # once: it lists every item's files
    foreign = [n for n in _existing(out_dir, names) if n not in owned or not _inside(out_dir, n)]
    if foreign:
        raise ExistingFileError(
            f"{out_dir} holds files checkerpose did not write where the BOP export goes: "
            f"{', '.join(foreign[:5])}; move them away",
            paths=tuple(out_dir / n for n in foreign),
        )
    _record(out_dir, names)
    return bop.write_layout(out_dir, made, config, _scene_for(config))
