"""The ``checkerpose`` command: one entry point, one subcommand per job.

Thin by design: each command parses its options, calls the library and prints what it returns. The
library validates (names through the registries, configs through :mod:`checkerpose.eval.config`, paths
through the functions that write them) and its messages name its arguments, never an option: a
:class:`checkerpose.io.WordedError` is printed with its arguments as this command spells them
(:data:`OPTIONS`), every other error as it is.
"""

from __future__ import annotations

import math
import os
import re
import sys
from pathlib import Path

import click

from checkerpose import __version__
from checkerpose.distortion import MODELS as LENS_MODELS
from checkerpose.eval.config import IMAGE_NOISE_LEVELS, MAX_SPP, presets
from checkerpose.eval.crlb import MAX_SIGMA_PX, MIN_SIGMA_PX
from checkerpose.eval.montecarlo import SWEEPS
from checkerpose.io import WordedError
from checkerpose.render import VARIANTS, RenderSettings
from checkerpose.render.motion import MAX_EXPOSURE_MS, MAX_SUBFRAMES
from checkerpose.render.sensor import BAYER_PATTERNS, DEMOSAIC_METHODS, NOISE_LEVELS, TONE_CURVES, VIGNETTING_MODELS
from checkerpose.subsets import SUBSETS

__all__ = ["OPTIONS", "main"]

#: The option that stands for each library argument a message names (:class:`checkerpose.io.Argument`).
OPTIONS = {
    "force": "--force",
    "out_dir": "--out",
    "out_path": "--out",
    "dataset": "--dataset",
    "workers": "--workers",
    "camera_file": "--camera",
    "target": "--target",
    "junit": "--junit",
    "html": "--html",
    "summary": "--summary",
    "update_baseline": "--update-baseline",
    "blur": "--blur",
}


def _message(error: Exception | str) -> str:
    """An error's message as the user reads it: a :class:`~checkerpose.io.WordedError` names options."""
    return error.worded(OPTIONS) if isinstance(error, WordedError) else str(error)


def _failure(error: Exception) -> click.ClickException:
    """A library error as the command's exit 1 with its message."""
    return click.ClickException(_message(error))


def _show_progress(progress: bool | None) -> bool:
    return sys.stderr.isatty() if progress is None else progress


# --- options several commands share ----------------------------------------------------------------------


def _preset_option(kind: str, help: str, default: str | None = "horn1999"):
    """``--preset``: one of the shipped presets of ``kind`` (:func:`checkerpose.eval.config.presets`)."""
    return click.option(
        "--preset", type=click.Choice(presets(kind)), default=default, show_default=default is not None, help=help
    )


def _file_option(option: str, dest: str, help: str, exists: bool = False):
    """An optional file option (not a folder); ``exists``: it must exist."""
    return click.option(
        option, dest, type=click.Path(exists=exists, dir_okay=False, path_type=Path), default=None, help=help
    )


class _FiniteFloat(click.FloatRange):
    """A finite number within optional bounds (click's FloatRange lets NaN through and takes ±inf)."""

    def convert(self, value, parameter, context):
        number = super().convert(value, parameter, context)
        if not math.isfinite(number):
            self.fail(f"expected a finite number, found {value!r}", parameter, context)
        return number


def _vector_option(option: str, metavar: str, help: str):
    """An optional option of three finite numbers."""
    return click.option(option, type=_FiniteFloat(), nargs=3, default=None, metavar=metavar, help=help)


def _is_number(text: object) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


class _Numbers(click.ParamType):
    """Numbers given one after another (``--dist -0.2 0.05 0 0``) or in one word with commas (``-0.2,0.05,0,0``)."""

    name = "numbers"

    def convert(self, value, parameter, context) -> tuple[float, ...]:
        if isinstance(value, tuple) and all(isinstance(v, float) for v in value):
            return value
        words = [w for text in (value if isinstance(value, (tuple, list)) else [value]) for w in str(text).split(",")]
        numbers = []
        for word in words:
            if not _is_number(word) or not math.isfinite(float(word)):
                self.fail(f"expected finite numbers, found {word!r}", parameter, context)
            numbers.append(float(word))
        return tuple(numbers)


class _GreedyOption(click.Option):
    """An option that takes its first value and then every following word that is a number (negative ones too).

    Click options take a fixed number of values; this one wraps the parser's handling of the option (the
    parser's ``_long_opt`` table, present in click 8). Where that is missing, the option takes one word and
    the comma form still works.
    """

    def add_to_parser(self, parser, context) -> None:
        super().add_to_parser(parser, context)
        for name in self.opts:
            handler = getattr(parser, "_long_opt", {}).get(name)
            if handler is None:
                continue
            process = handler.process

            def greedy(value, state, process=process):
                values = [value]
                while state.rargs and _is_number(state.rargs[0]):
                    values.append(state.rargs.pop(0))
                process(tuple(values), state)

            handler.process = greedy


def _check_pipeline(context, parameter, pipeline: str | None) -> str | None:
    """``--pipeline``: a ``module:function`` that imports (:func:`checkerpose.eval.pipeline.load_pipeline`)."""
    if pipeline is None:
        return None
    from checkerpose.eval.pipeline import load_pipeline

    try:
        load_pipeline(pipeline)
    except ValueError as error:
        raise click.BadParameter(str(error)) from None
    return pipeline


def _choice_option(option: str, choices, default: str, help: str):
    """An option taking one of ``choices``, ``default`` shown."""
    return click.option(option, type=click.Choice(list(choices)), default=default, show_default=True, help=help)


def _call_timeout_option(help: str):
    """``--call-timeout`` of run and generate: seconds, 300 by default, 0 for no limit."""
    return click.option(
        "--call-timeout",
        "call_timeout",
        type=_FiniteFloat(min=0, min_open=False),
        default=300.0,
        show_default=True,
        help=help,
    )


def _pipeline_option(help: str):
    return click.option("--pipeline", default=None, metavar="MODULE:FUNCTION", callback=_check_pipeline, help=help)


def _check_outlier_fraction(context, parameter, fraction: float | None) -> float | None:
    """``--outliers``: a share of the points in [0, 1) (:func:`checkerpose.eval.outliers.check_fraction`)."""
    if fraction is None:
        return None
    from checkerpose.eval.outliers import check_fraction

    try:
        return check_fraction(fraction)
    except ValueError as error:
        raise click.BadParameter(str(error).replace("fraction (the share of points moved)", "a share")) from None


def _check_outlier_px(context, parameter, px_range: tuple[float, float] | None) -> tuple[float, float] | None:
    """``--outlier-px MIN MAX``: 0 < MIN ≤ MAX pixels, finite (:func:`checkerpose.eval.outliers.check_px_range`)."""
    if px_range is None:
        return None
    from checkerpose.eval.outliers import check_px_range

    try:
        return check_px_range(px_range)
    except ValueError as error:
        raise click.BadParameter(str(error).replace("px_range's ", "").replace("px_range ", "")) from None


def _outlier_options(command):
    """``--outliers FRACTION`` and ``--outlier-px MIN MAX`` (outlier injection, off by default)."""
    from checkerpose.eval.outliers import DEFAULT_PX_RANGE

    low, high = DEFAULT_PX_RANGE
    command = click.option(
        "--outlier-px",
        "outlier_px",
        type=float,
        nargs=2,
        default=None,
        metavar="MIN MAX",
        callback=_check_outlier_px,
        help=f"Distance of a moved point, pixels, 0 < MIN ≤ MAX (default: {low:g} {high:g}); needs --outliers.",
    )(command)
    return click.option(
        "--outliers",
        "outlier_fraction",
        type=float,
        default=None,
        metavar="FRACTION",
        callback=_check_outlier_fraction,
        help="Move round(FRACTION·N) of the N points, in [0, 1), each in a random direction by a distance drawn "
        "from --outlier-px (seeded by --seed); default: no outliers.",
    )(command)


def _outlier_settings(fraction: float | None, px_range: tuple[float, float] | None, seed: int):
    """The :class:`~checkerpose.eval.outliers.OutlierSettings` of the options, or None without ``--outliers``;
    ``--outlier-px`` alone is a usage error (exit 2)."""
    from checkerpose.eval.outliers import DEFAULT_PX_RANGE, OutlierSettings

    if fraction is None:
        if px_range is not None:
            raise click.UsageError("--outlier-px needs --outliers FRACTION (the share of the points to move)")
        return None
    return OutlierSettings(fraction, px_range or DEFAULT_PX_RANGE, seed)


_workers_option = click.option(
    "--workers", type=click.IntRange(min=1), default=1, show_default=True, help="Local worker processes."
)
_scheduler_option = click.option(
    "--scheduler", default=None, metavar="tcp://HOST:PORT", help="A dask.distributed scheduler."
)
_progress_option = click.option(
    "--progress/--no-progress", default=None, help="Progress bar (default: when stderr is a terminal)."
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="checkerpose")
def main() -> None:
    """checkerpose: pose estimation from planar targets, scored against the truth and the Cramér–Rao bound."""


@main.command()
@_preset_option("montecarlo", "Shipped configuration (the paper's Monte Carlo setting).")
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="A TOML configuration instead of the preset (same keys as the preset file).",
)
@click.option(
    "--trials",
    type=click.IntRange(min=1),
    default=None,
    help="Noisy images per configuration (per sweep value with --sweep) [default: 10000; 200 with --images, "
    "each ~1 s on one core].",
)
@click.option(
    "--sigma",
    type=click.FloatRange(min=MIN_SIGMA_PX, max=MAX_SIGMA_PX),
    default=None,
    help="Image noise per coordinate, pixels, in [1e-9, 1000] as in a config (default: the preset's).",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Root seed of the noise.")
@click.option(
    "--estimator",
    "estimators",
    multiple=True,
    help=f"Estimator to run, NAME or NAME@SUBSET (subset {'|'.join(SUBSETS)}), or module:function; "
    "repeatable. Default: the paper's methods and the OpenCV baselines.",
)
@click.option(
    "--sweep",
    type=click.Choice(sorted(SWEEPS)),
    default=None,
    help="Vary one parameter over its default values and write curves with the CRLB.",
)
@_file_option("--json", "json_path", "Write the figures (or the sweep curves) as JSON (schema in README).")
@click.option("--force", is_flag=True, help="Overwrite an existing --json file.")
@_outlier_options
@click.option(
    "--images",
    is_flag=True,
    help="The Monte Carlo on pixels: the config's [render] board rendered once, then many noisy sensor images of "
    "it, every detector × estimator scored against the photometric bound (and the idealised maximum-likelihood "
    "fit to the pixels, photometric_ml).",
)
@click.option(
    "--noise",
    "image_noise",
    type=click.Choice(list(IMAGE_NOISE_LEVELS)),
    default=None,
    help="With --images: the sensor noise (default: the config's [images], else low).",
)
@click.option(
    "--blur",
    "image_blur",
    type=_FiniteFloat(min=0.0),
    default=None,
    help="With --images: σ of the Gaussian PSF, pixels, 0 for none (default: the config's [images], else 1).",
)
@click.option(
    "--bits",
    "image_bits",
    type=click.Choice(["8", "12", "16"]),
    default=None,
    help="With --images: the raw image's bits (default: the config's [images], else 12).",
)
@click.option(
    "--spp",
    "image_spp",
    type=int,
    default=None,
    help="With --images --radiance mitsuba: samples per pixel of the one render (default: the config's [images], "
    "else 121).",
)
@click.option(
    "--radiance",
    "radiance_source",
    type=click.Choice(["oracle", "mitsuba"]),
    default=None,
    help="With --images: the noise-free image developed in every trial: the exact box-filtered oracle, the "
    "expected image the bound describes [default], or Mitsuba's render at --spp (its fixed sampling error is in "
    "every trial: at 121 spp it moves the pose by ~1.2 × the bound on horn1999).",
)
@click.option(
    "--detector",
    "image_detectors",
    multiple=True,
    help="With --images: a detector to score, repeatable (default: every built-in one that takes the board).",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="With --images: local worker processes (the figures are the same at any count) [default: 1].",
)
@_progress_option
def montecarlo(
    preset,
    config_path,
    trials,
    sigma,
    seed,
    estimators,
    sweep,
    json_path,
    force,
    outlier_fraction,
    outlier_px,
    images,
    image_noise,
    image_blur,
    image_bits,
    image_spp,
    radiance_source,
    image_detectors,
    workers,
    progress,
) -> None:
    """Monte Carlo over image noise: every estimator beside the Cramér–Rao bound and the paper's figures.

    With --outliers, every trial's image also has round(FRACTION·N) points moved (the same for every method);
    a robust estimator's kept points are scored (precision, recall, true inliers kept, outliers rejected).

    With --images, the noise is the sensor's, on pixels: the config's [render] board at its pose is rendered
    once, and every trial photographs it anew (shot, read and quantisation noise through --noise, --blur,
    --bits); every detector × estimator is scored against the photometric bound, the least mean δθ any
    unbiased pipeline can reach on average over the noise on those pixels. The image is the exact expected
    one (--radiance oracle, the default) or Mitsuba's render at --spp (--radiance mitsuba). Per row: the
    pipeline efficiency (mean δθ / bound) with its 95 % interval (none under 20 trials), split into the
    detector efficiency (the corner-based CRLB at the detector's random corner σ / bound; one below 1 is
    marked, not an efficiency) and the estimator efficiency (mean δθ / that CRLB, which includes the effect
    of the detector's fixed corner error, shown on its own as "fixed δθ/bound": the perspective pose from
    the mean corners). The row photometric_ml is the idealised maximum-likelihood fit of the expected image
    to the raw pixels: its efficiency near 1 shows the bound is reached.
    """
    context = click.get_current_context()
    if images:
        _refuse_with_images(context)
        _montecarlo_images(
            preset,
            config_path,
            trials,
            seed,
            estimators,
            json_path,
            force,
            dict(noise=image_noise, blur=image_blur, bits=image_bits, spp=image_spp),
            radiance_source,
            image_detectors,
            workers or 1,
            progress,
        )
        return
    _refuse_without_images(context)
    trials = 10_000 if trials is None else trials
    from checkerpose.eval.config import load
    from checkerpose.eval.montecarlo import (
        DEFAULT_METHODS,
        check_methods,
        check_outliers_leave_inliers,
        parse_method,
        run_monte_carlo,
        run_sweep,
    )
    from checkerpose.eval.tables import format_monte_carlo, format_sweep
    from checkerpose.io import refuse_existing, write_json
    from checkerpose.provenance import provenance

    if sigma is not None and not math.isfinite(sigma):  # FloatRange lets NaN through
        raise click.BadParameter(f"{sigma} is not in the range 1e-09<=x<=1000.0.", param_hint="'--sigma'")
    outliers = _outlier_settings(outlier_fraction, outlier_px, seed)
    try:
        if json_path is not None:
            refuse_existing([json_path], force)  # before the first trial
        scenario = load("montecarlo", config_path if config_path is not None else preset)
        if sigma is not None:
            scenario = scenario.replace(sigma_px=sigma)
        try:  # usage errors (exit 2), before the first trial
            methods = [parse_method(text) for text in estimators] if estimators else DEFAULT_METHODS
            check_methods(scenario, methods)
        except ValueError as error:
            raise click.BadParameter(_message(error), param_hint="'--estimator'") from None
        try:
            check_outliers_leave_inliers(scenario, outliers, sweep)
        except ValueError as error:
            raise click.BadParameter(_message(error), param_hint="'--outliers'") from None
        settings = dict(trials=trials, seed=seed, methods=methods, progress=_show_progress(progress), outliers=outliers)
        if sweep is not None:
            document = run_sweep(scenario, sweep, **settings)
            click.echo(format_sweep(document))
        else:
            result = run_monte_carlo(scenario, **settings)
            click.echo(f"{scenario.name}: {trials} trials, σ = {scenario.sigma_px:g} px, seed {seed}")
            click.echo(format_monte_carlo(result))
            document = result.to_dict()
        if json_path is not None:
            write_json(json_path, document | {"versions": provenance()}, force)
    except (ValueError, FileExistsError) as error:
        raise _failure(error) from error
    if json_path is not None:
        click.echo(f"wrote {json_path}")


#: ``montecarlo``'s options that make no sense with ``--images`` (the noise is the sensor's, on pixels), and those
#: that make sense only with it.
_NOT_WITH_IMAGES = {
    "sigma": "--sigma",
    "sweep": "--sweep",
    "outlier_fraction": "--outliers",
    "outlier_px": "--outlier-px",
}
_ONLY_WITH_IMAGES = {
    "image_noise": "--noise",
    "image_blur": "--blur",
    "image_bits": "--bits",
    "image_spp": "--spp",
    "radiance_source": "--radiance",
    "image_detectors": "--detector",
    "workers": "--workers",
}


def _given(context: click.Context, options: dict[str, str]) -> list[str]:
    """The options of ``options`` (parameter → option) given on the command line."""
    from click.core import ParameterSource

    return [
        option
        for name, option in options.items()
        if context.get_parameter_source(name) not in (ParameterSource.DEFAULT, None)
    ]


def _refuse_with_images(context: click.Context) -> None:
    given = _given(context, _NOT_WITH_IMAGES)
    if given:
        raise click.UsageError(
            f"expected none of {', '.join(_NOT_WITH_IMAGES.values())} with --images (its noise is the sensor's, on "
            f"the pixels of one rendered scene: no corner σ, sweep or corner outliers), found {' and '.join(given)}"
        )


def _refuse_without_images(context: click.Context) -> None:
    given = _given(context, _ONLY_WITH_IMAGES)
    if given:
        raise click.UsageError(
            f"expected --images with {' and '.join(given)} (options of the Monte Carlo on pixels), found none"
        )


def _montecarlo_images(
    preset,
    config_path,
    trials,
    seed,
    estimators,
    json_path,
    force,
    sensor_options,
    radiance_source,
    detectors,
    workers,
    progress,
) -> None:
    """``montecarlo --images``: :func:`checkerpose.eval.montecarlo_images.run_image_monte_carlo` of the options."""
    import dataclasses
    import time

    from checkerpose.eval.config import check_render_size, load
    from checkerpose.eval.montecarlo import DEFAULT_METHODS, parse_method
    from checkerpose.eval.montecarlo_images import (
        DEFAULT_IMAGE_TRIALS,
        check_image_detectors,
        check_image_methods,
        run_image_monte_carlo,
    )
    from checkerpose.eval.tables import format_image_monte_carlo
    from checkerpose.io import refuse_existing, write_json
    from checkerpose.provenance import provenance

    trials = DEFAULT_IMAGE_TRIALS if trials is None else trials
    radiance_source = radiance_source or "oracle"
    if radiance_source == "oracle" and sensor_options.get("spp") is not None:
        raise click.UsageError(
            "expected --spp only with --radiance mitsuba (the exact oracle image has no samples per pixel), "
            "found --spp with --radiance oracle"
        )
    try:
        if json_path is not None:
            refuse_existing([json_path], force)  # before the render
            _refuse_unwritable_parent(json_path)
        scenario = load("montecarlo", config_path if config_path is not None else preset)
        if scenario.board is None:
            source = config_path if config_path is not None else f"preset {preset}"
            raise ValueError(f"{source} has no [render] section: it names no board to photograph")
    except (ValueError, FileExistsError) as error:
        raise _failure(error) from error
    given = {key: value for key, value in sensor_options.items() if value is not None}
    fields = {"noise": "noise", "blur": "blur_sigma_px", "bits": "bits", "spp": "spp"}
    try:
        settings = dataclasses.replace(
            scenario.images_settings,
            **{fields[key]: int(value) if key == "bits" else value for key, value in given.items()},
        )
        settings.sensor().check_image_size(scenario.camera.width, scenario.camera.height)
        check_render_size(scenario.camera.width, scenario.camera.height, settings.spp, ("width", "height", "--spp"))
    except ValueError as error:
        message = _named(error, {"blur_sigma_px": "--blur", "blur": "--blur", "spp": "--spp"})
        raise click.UsageError(message) from None
    scenario = scenario.replace(images=settings)
    try:  # usage errors (exit 2), before the render
        methods = check_image_methods(
            scenario, [parse_method(text) for text in estimators] if estimators else DEFAULT_METHODS
        )
    except ValueError as error:
        raise click.BadParameter(_message(error), param_hint="'--estimator'") from None
    try:
        detectors = check_image_detectors(scenario, list(detectors) or None)
    except ValueError as error:
        raise click.BadParameter(_message(error), param_hint="'--detector'") from None
    started = time.perf_counter()
    try:
        result = run_image_monte_carlo(
            scenario,
            trials,
            seed,
            methods=methods,
            detectors=detectors,
            workers=workers,
            progress=_show_progress(progress),
            radiance=_oracle_radiance(scenario) if radiance_source == "oracle" else None,
            radiance_source="oracle",
        )
    except ValueError as error:
        raise _failure(error) from error
    wall = time.perf_counter() - started
    document = result.to_dict()
    if json_path is not None:  # before the table: a table that cannot be printed loses no results
        try:
            write_json(json_path, document | {"versions": provenance()}, force)
        except (ValueError, OSError) as error:
            raise _failure(error) from error
    sensor = result.sensor
    click.echo(
        f"{scenario.name}: {trials} trials on pixels, seed {seed}, {workers} worker(s), {wall:.0f} s; sensor noise "
        f"{settings.noise}, PSF σ {sensor.blur_sigma_px:g} px, {sensor.bits} bits; image: "
        + (f"Mitsuba at {settings.spp} spp" if radiance_source == "mitsuba" else "the exact oracle")
    )
    click.echo(format_image_monte_carlo(document))
    bias = document["render_bias"].get("attitude_error_deg")
    bound_deg = document["photometric_bound"]["mean_attitude_error_deg"]
    if radiance_source == "mitsuba" and bias is not None and bias > RENDER_ERROR_WARNING * bound_deg:
        click.echo(
            f"warning: the render's own error is {bias / bound_deg:.2f} × the bound (over "
            f"{RENDER_ERROR_WARNING:g}): every row carries it; raise --spp or use --radiance oracle"
        )
    if json_path is not None:
        click.echo(f"wrote {json_path}")


#: The render's own error (δθ, in units of the bound) over which ``montecarlo --images --radiance mitsuba`` warns.
RENDER_ERROR_WARNING = 0.1


def _refuse_unwritable_parent(path: Path) -> None:
    """FileExistsError when an existing ancestor of ``path`` (the nearest) is not a folder: the file could not be
    written after the run."""
    for parent in Path(path).absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise FileExistsError(f"{parent} is not a folder: cannot write {path} in it")
            return


def _oracle_radiance(scenario):
    """The exact box-filtered image of the scenario's board at its pose, the whole frame
    (:meth:`checkerpose.render.image_jacobian.ImageModel.image`)."""
    from checkerpose.render import RenderSettings
    from checkerpose.render.image_jacobian import ImageModel

    camera = scenario.camera
    model = ImageModel.from_settings(camera, scenario.board, scenario.pose, RenderSettings())
    return model.image((0, 0, camera.width, camera.height))


def _check_spp(context, parameter, spp: int) -> int:
    """``render --spp``: a positive integer ≤ :data:`~checkerpose.eval.config.MAX_SPP` (a config's [render].spp)."""
    if not 1 <= spp <= MAX_SPP:
        raise click.BadParameter(f"expected spp to be a positive integer ≤ {MAX_SPP}, found {spp}")
    return spp


def _check_blur(context, parameter, blur: str) -> str:
    """``render --blur``: ``none`` or a finite σ ≥ 0 in pixels, as the sensor model takes it (its refusal, as
    the option's)."""
    from checkerpose.render.sensor import SensorModel

    try:
        SensorModel.from_names(blur=blur)
    except ValueError as error:
        raise click.BadParameter(_message(error)) from None
    return blur


def _refuse_idle_motion_options(moving: bool) -> None:
    """A usage error for ``--shutter-ms`` or ``--subframes`` given without ``--velocity`` or ``--angular``: a still
    target's exposure moves nothing, and they would be recorded as if applied."""
    from click.core import ParameterSource

    context = click.get_current_context()
    given = [
        option
        for option, name in (("--shutter-ms", "shutter_ms"), ("--subframes", "subframes"))
        if context.get_parameter_source(name) not in (ParameterSource.DEFAULT, None)
    ]
    if given and not moving:
        raise click.UsageError(
            f"expected --velocity or --angular with {' and '.join(given)} (the motion blur's exposure; a still "
            "target's does nothing), found neither"
        )


#: ``render``'s exit status, in its help.
RENDER_EPILOG = (
    "Exit status: 0 when the item is written; 2 for a usage error: a bad option value (NaN and inf included) or "
    "a combination of options the lens, the sensor model or the motion blur refuses (--jpeg-quality with 16 "
    "bits, --sensor-format exr with --jpeg-quality, --shutter-ms without --velocity, a render too large for "
    "--spp × --subframes, …); 1 when the --config cannot be read, the target cannot be photographed at the "
    "pose (behind the camera, out of the view, past a fold of the lens, at any sub-frame), or the item's files "
    "exist without --force."
)


#: The sensor model's fields and motion blur's, as ``render`` spells them (its messages name the fields).
SENSOR_OPTIONS = {
    "vignetting_falloff": "--vignetting-falloff",
    "vignetting": "--vignetting",
    "bayer_gains": "--bayer-gains",
    "bayer": "--bayer",
    "demosaic": "--demosaic",
    "tone": "--tone",
    "jpeg_quality": "--jpeg-quality",
    "bits": "--bits",
    "exposure": "--exposure",
    "velocity_mm_s": "--velocity",
    "angular_deg_s": "--angular",
    "exposure_ms": "--shutter-ms",
    "subframes": "--subframes",
}


#: The renderer's arguments (the scene's settings, the photograph's) as ``render`` spells them.
RENDER_OPTIONS = {
    "aperture_radius_mm": "--aperture",
    "sensor_format": "--sensor-format",
    "jpeg_quality": "--jpeg-quality",
    "velocity_mm_s": "--velocity",
    "angular_deg_s": "--angular",
    "exposure_ms": "--shutter-ms",
}


def _named(error: Exception | str, options: dict[str, str]) -> str:
    """A library message with the fields of ``options`` named as the options that set them."""
    pattern = r"\b(" + "|".join(options) + r")\b"
    return re.sub(pattern, lambda match: options[match[1]], _message(error))


def _sensor_message(error: Exception) -> str:
    """A sensor model's or motion blur's message with its fields named as ``render``'s options."""
    return _named(error, SENSOR_OPTIONS)


def _render_message(error: Exception) -> str:
    """The renderer's message (the scene, the photograph) with its arguments named as ``render``'s options."""
    return _named(error, RENDER_OPTIONS)


def _render_lens(camera, distortion: tuple[float, ...] | None, model: str | None):
    """``render``'s camera: the config's (or preset's), its lens replaced by ``--dist`` / ``--model``.

    ``--dist`` without ``--model`` keeps the config's lens model (opencv when it has no lens): a fisheye
    config's model is never silently read as OpenCV's. ``--model`` without ``--dist`` keeps the config's
    coefficients of that model; naming another model than the config's lens would reinterpret them: refused.
    """
    from checkerpose.eval.config import lens_camera

    if distortion is None and model is None:
        return camera
    if distortion is None and camera.is_distorted and model != camera.model:
        raise click.UsageError(
            f"expected --dist with --model {model!r}: the [camera] of --config has the {camera.model} lens "
            f"{list(camera.distortion)}, whose coefficients --model {model!r} would reinterpret"
        )
    model = camera.model if model is None else model
    values = camera.distortion if distortion is None else distortion
    try:
        return lens_camera(camera, values, model, names=("--dist", "--model"))
    except ValueError as error:
        raise click.UsageError(str(error)) from None


def _refuse_idle_bayer_options(bayer: str, bayer_gains: tuple[float, ...] | None) -> None:
    """A usage error for ``--demosaic`` or ``--bayer-gains`` given without a colour filter (``--bayer none``):
    they act on the Bayer mosaic only, and would be recorded as if applied."""
    from click.core import ParameterSource

    context = click.get_current_context()
    given = [
        option
        for option, name in (("--demosaic", "demosaic"), ("--bayer-gains", "bayer_gains"))
        if context.get_parameter_source(name) not in (ParameterSource.DEFAULT, None)
    ]
    if bayer == "none" and given:
        patterns = [p for p in BAYER_PATTERNS if p != "none"]
        raise click.UsageError(
            f"expected --bayer to be one of {patterns} with {' and '.join(given)} (they act on the Bayer mosaic "
            "only; without a colour filter they do nothing), found --bayer 'none'"
        )


@main.command(epilog=RENDER_EPILOG)
@_preset_option(
    "montecarlo", "Camera, board and default pose (horn1999: f = 18 mm, 8.4 µm pixels, 1280×1024, 60° tilt, 1600 mm)."
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="A Monte Carlo TOML config with a [render] board instead of the preset (its [camera] may have a lens).",
)
@_vector_option(
    "--rvec", "RX RY RZ", "Target rotation, OpenCV rotation vector in radians (default: the preset's tilt)."
)
@_vector_option(
    "--tvec", "TX TY TZ", "Target position in the camera frame, mm (default: the preset's distance on the axis)."
)
@click.option(
    "--spp",
    type=int,
    default=RenderSettings.spp,
    show_default=True,
    callback=_check_spp,
    help="Samples per pixel (at most 65 536, and width × height × spp ≤ 2**34, as in a dataset config).",
)
@click.option(
    "--noise",
    type=click.Choice(list(NOISE_LEVELS)),
    default="none",
    show_default=True,
    help="Sensor noise: none, low (20 000 e⁻ full well, 5 e⁻ read), high (5 000 e⁻, 20 e⁻).",
)
@click.option(
    "--blur", default="none", show_default=True, callback=_check_blur, help="Gaussian PSF: none, or its σ in pixels."
)
@click.option("--bits", type=click.Choice(["8", "12", "16"]), default="16", show_default=True, help="Quantisation.")
@click.option(
    "--exposure",
    type=_FiniteFloat(min=0.0, min_open=True),
    default=1.0,
    show_default=True,
    help="Full-well fraction per unit radiance, > 0.",
)
@click.option(
    "--lighting",
    type=click.Choice(["emissive", "environment"]),
    default="emissive",
    show_default=True,
    help="emissive: exact radiometry; environment: a diffuse board under a uniform sky.",
)
@click.option(
    "--aperture",
    "aperture_mm",
    type=_FiniteFloat(min=0.0),
    default=0.0,
    show_default=True,
    help="Thin-lens aperture radius, mm (0: pinhole); focused on the target.",
)
@click.option(
    "--dist",
    "distortion",
    cls=_GreedyOption,
    type=_Numbers(),
    default=None,
    metavar="K1 K2 P1 P2 [K3 ...]",
    help="Lens distortion, OpenCV's order: 4, 5, 8, 12 or 14 coefficients (opencv), 4 (fisheye: k1 k2 k3 k4); "
    "the image is the exact distorted photograph and the truth's corners are cv2.projectPoints'.",
)
@click.option(
    "--model",
    type=click.Choice(list(LENS_MODELS)),
    default=None,
    help="Lens model of --dist: OpenCV's (cv2.projectPoints) or its fisheye (cv2.fisheye.projectPoints) "
    "[default: the --config's [camera] model, else opencv].",
)
@_choice_option("--vignetting", VIGNETTING_MODELS, "none", "Natural cos⁴ falloff of the off-axis angle.")
@click.option(
    "--vignetting-falloff",
    type=_FiniteFloat(0.0, 1.0, max_open=True),
    default=0.0,
    show_default=True,
    help="An extra radial gain 1 − a·(ρ/ρ_corner)², a in [0, 1).",
)
@_choice_option(
    "--bayer",
    BAYER_PATTERNS,
    "none",
    "Colour filter array: the raw image is its mosaic, the sensor image demosaiced (OpenCV) to grey.",
)
@click.option(
    "--bayer-gains",
    type=_FiniteFloat(min=0.0, min_open=True),
    nargs=3,
    default=None,
    metavar="R G B",
    help="Sensitivities of the colour filter's channels, > 0 (default: the sensor model's).",
)
@_choice_option("--demosaic", DEMOSAIC_METHODS, "bilinear", "OpenCV's demosaicing of the --bayer mosaic.")
@_choice_option(
    "--tone", TONE_CURVES, "linear", "Tone curve: linear keeps --bits; srgb (IEC 61966-2-1) quantises to 8 bits."
)
@click.option(
    "--jpeg-quality",
    type=click.IntRange(0, 100),
    default=0,
    show_default=True,
    help="JPEG quality of the sensor image, 1-100 (0: no JPEG); needs 8 bits (--bits 8 or --tone srgb).",
)
@_vector_option("--velocity", "VX VY VZ", "Target velocity during the exposure, mm/s, camera frame (motion blur).")
@_vector_option("--angular", "WX WY WZ", "Target angular velocity during the exposure, deg/s, camera frame.")
@click.option(
    "--shutter-ms",
    type=_FiniteFloat(min=0.0, min_open=True, max=MAX_EXPOSURE_MS),
    default=None,
    help=f"Exposure time of the motion blur, ms, at most {MAX_EXPOSURE_MS:g} (needed with --velocity or "
    "--angular, refused without them).",
)
@click.option(
    "--subframes",
    type=click.IntRange(1, MAX_SUBFRAMES),
    default=16,
    show_default=True,
    help="Sub-frame renders the motion blur's exposure is integrated over (each costs a render; only with "
    "--velocity or --angular).",
)
@click.option("--no-crop", is_flag=True, help="Render the whole frame, not just the window around the target.")
@click.option(
    "--variant",
    type=click.Choice(list(VARIANTS)),
    default=None,
    help="Mitsuba variant (default llvm_ad_mono, scalar_rgb when Dr.Jit's LLVM backend is missing).",
)
@click.option("--sensor-format", type=click.Choice(["png", "exr"]), default="png", show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--id", "item_id", default="000000", show_default=True, help="File stem of the item.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True)
@click.option(
    "--force",
    is_flag=True,
    help="Overwrite an existing item of the same id, and remove the files its truth JSON names that this render "
    "does not write (an earlier JPEG or Bayer mosaic of the id; nothing else).",
)
def render(
    preset,
    config_path,
    rvec,
    tvec,
    spp,
    noise,
    blur,
    bits,
    exposure,
    lighting,
    aperture_mm,
    distortion,
    model,
    vignetting,
    vignetting_falloff,
    bayer,
    bayer_gains,
    demosaic,
    tone,
    jpeg_quality,
    velocity,
    angular,
    shutter_ms,
    subframes,
    no_crop,
    variant,
    sensor_format,
    seed,
    item_id,
    out_dir,
    force,
) -> None:
    """Photograph the checker target at a known pose: radiance EXR, sensor image and ground-truth JSON."""
    from checkerpose import Pose
    from checkerpose.eval.config import check_render_size, load
    from checkerpose.render import CheckerScene
    from checkerpose.render.motion import MotionBlur
    from checkerpose.render.output import photograph
    from checkerpose.render.sensor import SensorModel

    moving = velocity is not None or angular is not None
    if moving and shutter_ms is None:
        raise click.UsageError("--velocity and --angular need --shutter-ms, the exposure time of the motion blur")
    _refuse_idle_motion_options(moving)
    if jpeg_quality > 0 and sensor_format != "png":
        raise click.UsageError(
            f"expected --sensor-format 'png' with --jpeg-quality {jpeg_quality} (the sensor image is then the JPEG "
            f"file), found {sensor_format!r}"
        )
    try:
        scenario = load("montecarlo", config_path if config_path is not None else preset)
    except ValueError as error:
        raise _failure(error) from error
    camera = _render_lens(scenario.camera, distortion, model)
    if camera.is_distorted and aperture_mm > 0:
        raise click.UsageError(
            f"expected --aperture 0 (a pinhole) with lens distortion (--dist, or the [camera] distortion of "
            f"--config), found --aperture {aperture_mm:g} and the {camera.model} distortion "
            f"{list(camera.distortion)}: a thin lens with distortion is not rendered"
        )
    _refuse_idle_bayer_options(bayer, bayer_gains)
    chain = {
        "vignetting": vignetting,
        "vignetting_falloff": vignetting_falloff,
        "bayer": bayer,
        "demosaic": demosaic,
        "tone": tone,
        "jpeg_quality": jpeg_quality,
    } | ({"bayer_gains": bayer_gains} if bayer_gains else {})
    try:
        sensor = SensorModel.from_names(noise, blur, bits=int(bits), exposure=exposure, **chain)
        motion = (
            MotionBlur(velocity or (0.0, 0.0, 0.0), angular or (0.0, 0.0, 0.0), shutter_ms, subframes)
            if moving
            else None
        )
        renders = 1 if motion is None or motion.is_static else motion.subframes
        check_render_size(camera.width, camera.height, spp, ("width", "height", "--spp"), renders, "--subframes")
        sensor.check_image_size(camera.width, camera.height)  # before rendering
    except ValueError as error:  # a combination of options: a usage error, as a bad value is
        raise click.UsageError(_sensor_message(error)) from None
    try:
        if scenario.board is None:
            source = config_path if config_path is not None else f"preset {preset}"
            raise ValueError(f"{source} has no [render] section: it names no board to photograph")
        pose = Pose.from_rvec(scenario.pose.rvec if rvec is None else rvec, scenario.pose.t if tvec is None else tvec)
        settings = RenderSettings(spp=spp, lighting=lighting, crop=not no_crop, aperture_radius_mm=aperture_mm)
        scene = CheckerScene(camera, scenario.board, settings, variant=variant)
        truth = photograph(
            scene,
            pose,
            sensor,
            seed,
            out_dir,
            item_id,
            sensor_format=sensor_format,
            force=force,
            motion=motion,
        )
    except (ValueError, FileExistsError) as error:
        raise click.ClickException(_render_message(error)) from error
    click.echo(
        f"wrote {out_dir / truth['image']}, {out_dir / truth['radiance']}, {out_dir / (item_id + '.json')} "
        f"({len(truth['corners'])} corners, variant {truth['versions']['variant']})"
    )


@main.command()
@click.argument("config", required=False)
@_preset_option("dataset", "A shipped dataset config instead of CONFIG.toml.", default=None)
@click.option("--count", type=click.IntRange(min=1), default=None, help="Items (default: the config's).")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Root seed (default: the config's).")
@_workers_option
@_scheduler_option
@click.option(
    "--format",
    "layout",
    type=click.Choice(["native", "bop"]),
    default="native",
    show_default=True,
    help="bop also writes the BOP layout under OUT/bop.",
)
@_pipeline_option(
    "An image pipeline fn(image, metadata) -> image run on each item's sensor image; its output is written as "
    "the item's image (the config's [pipeline] otherwise)."
)
@_call_timeout_option("Seconds the pipeline may take on one item before that item fails (0: no limit).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True)
@click.option(
    "--force",
    is_flag=True,
    help="Replace checkerpose's dataset of another config (removes only the files its manifest lists), "
    "or write into a non-empty folder beside its files. Never touches a folder whose manifest.json "
    "is not checkerpose's, nor a file checkerpose did not write.",
)
@_progress_option
def generate(
    config, preset, count, seed, workers, scheduler, layout, pipeline, call_timeout, out_dir, force, progress
) -> None:
    """Render a dataset: CONFIG.toml (or --preset) → OUT with a manifest; resumable (a larger --count adds
    items), deterministic.

    With a pipeline (--pipeline or the config's [pipeline]) each item is made in a supervised worker process:
    a pipeline that raises, returns no image, overruns --call-timeout or ends its process fails that item
    (in failures.json), the rest are made. Exit 0 when at least one item is made, 1 when none is or on an
    error, 2 on a malformed command line (a --pipeline that cannot be imported included).
    """
    from checkerpose.eval.config import ConfigError, load, parse_dataset
    from checkerpose.eval.dataset import generate as generate_dataset
    from checkerpose.eval.parallel import executor_for
    from checkerpose.eval.tables import format_failed_items

    if (config is None) == (preset is None):
        raise click.UsageError("give exactly one of CONFIG.toml or --preset")
    try:
        dataset = load("dataset", config or preset)
        overrides = {key: value for key, value in (("count", count), ("seed", seed)) if value is not None}
        if pipeline is not None:
            overrides["pipeline"] = {"function": pipeline}
        if overrides:
            try:
                dataset = parse_dataset(dataset.raw | overrides)
            except ConfigError as error:  # e.g. --pipeline with a config's JPEG sensor images
                if pipeline is None or "[pipeline].function" not in str(error):
                    raise
                raise click.UsageError(str(error).replace("[pipeline].function", "--pipeline")) from None
        executor, close = executor_for(scheduler)
        try:
            failures = generate_dataset(
                dataset,
                out_dir,
                workers=workers,
                executor=executor,
                force=force,
                progress=_show_progress(progress),
                export_bop=layout == "bop",
                call_timeout_s=call_timeout or None,
            )
        finally:
            close()
    except (ValueError, FileExistsError, OSError) as error:
        raise _failure(error) from error
    if dataset.count - len(failures) == 0:  # not one item: exit 1 (some items failing is exit 0, in failures.json)
        raise click.ClickException(
            f"{out_dir}: no item could be made, all {dataset.count} failed (see "
            f"failures.json): {format_failed_items(failures)}"
        )
    click.echo(
        f"{out_dir}: {dataset.count - len(failures)} of {dataset.count} items"
        + (f"; {len(failures)} failed (see failures.json)" if failures else "")
    )


def _toml_values(context, parameter, text: str) -> list:
    """``--values``: a TOML array (``[0, 95, 75]``, ``["none", "RGGB"]``, ``[[-0.1, 0, 0, 0], …]``)."""
    import tomllib

    try:
        values = tomllib.loads(f"values = {text}")["values"]
    except tomllib.TOMLDecodeError as error:
        raise click.BadParameter(f"expected a TOML array such as [0, 95, 75], found {text!r} ({error})") from None
    if not isinstance(values, list) or not values:
        raise click.BadParameter(f"expected a non-empty TOML array such as [0, 95, 75], found {text!r}")
    return values


@main.command()
@click.argument("config", required=False)
@_preset_option("dataset", "A shipped dataset config instead of CONFIG.toml.", default=None)
@click.option("--key", required=True, help="The config key to sweep, section.name (e.g. sensor.jpeg_quality).")
@click.option("--values", required=True, callback=_toml_values, help='Its values, a TOML array: "[0, 95, 75, 50]".')
@click.option("--count", type=click.IntRange(min=1), default=None, help="Items per value (default: the config's).")
@click.option("--detector", "detectors", multiple=True, help="Detector name; repeatable (default: all).")
@click.option("--estimator", "estimators", multiple=True, help="Estimator name; repeatable (default: all).")
@click.option("--subset", default="all", show_default=True, help="Point subset of the figure.")
@_workers_option
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True)
@click.option(
    "--csv",
    "csv_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The table (default: OUT/sweep.csv).",
)
@click.option(
    "--svg",
    "svg_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The figure (default: OUT/sweep.svg).",
)
@click.option("--force", is_flag=True, help="Replace the datasets of another config and the CSV/SVG.")
def sweep(
    config, preset, key, values, count, detectors, estimators, subset, workers, out_dir, csv_path, svg_path, force
) -> None:
    """Pose error against one impairment: the dataset rendered once per value of --key (same poses and seeds),
    each scored; a table and a figure of mean δθ with 95 % intervals beside the CRLB."""
    from checkerpose.eval.config import ConfigError, load
    from checkerpose.eval.sweep import sweep as run_sweep
    from checkerpose.eval.sweep import sweep_figure, write_sweep_csv
    from checkerpose.io import atomic_path, refuse_existing

    if (config is None) == (preset is None):
        raise click.UsageError("give exactly one of CONFIG.toml or --preset")
    csv_path = csv_path or out_dir / "sweep.csv"
    svg_path = svg_path or out_dir / "sweep.svg"
    try:
        dataset = load("dataset", config or preset)
        if count is not None:
            dataset = dataset.replace_count(count)
        refuse_existing([csv_path, svg_path], force)
        try:
            points = run_sweep(
                dataset,
                key,
                values,
                out_dir,
                detectors=list(detectors) or None,
                estimators=list(estimators) or None,
                workers=workers,
                force=force,
            )
        except ConfigError as error:
            raise click.UsageError(str(error)) from None
        write_sweep_csv(points, csv_path, force=True)
        with atomic_path(svg_path, force=True) as temporary:
            Path(temporary).write_text(sweep_figure(points, subset))
    except (ValueError, FileExistsError, OSError) as error:
        raise _failure(error) from error
    for point in points:
        if point.subset == subset:
            mean = "—" if point.mean_rot_err_deg is None else f"{point.mean_rot_err_deg:.4f}°"
            bound = "—" if point.mean_crlb_rot_deg is None else f"{point.mean_crlb_rot_deg:.4f}°"
            click.echo(
                f"{key} = {point.value}: {point.detector} + {point.estimator}: mean δθ {mean} "
                f"(CRLB {bound}), {point.n - point.ok}/{point.n} failed"
            )
    click.echo(f"wrote {csv_path} and {svg_path}")


@main.command(name="run")
@click.argument("folder", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_path",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="RESULTS.csv, or RESULTS.parquet (needs pyarrow); RESULTS_corners.csv is written beside it.",
)
@click.option(
    "--detector", "detectors", multiple=True, help="Detector name or module:function; repeatable (default: all)."
)
@click.option(
    "--estimator", "estimators", multiple=True, help="Estimator name or module:function; repeatable (default: all)."
)
@_file_option(
    "--camera",
    "camera_file",
    "For photographs: JSON with K, width, height, dist (OpenCV coefficients) and optionally target.",
    exists=True,
)
@click.option(
    "--target",
    "target_spec",
    type=(int, int, float),
    default=None,
    metavar="SQUARES_X SQUARES_Y SQUARE_MM",
    help="The board in photographs, if the camera file does not name it.",
)
@_workers_option
@_scheduler_option
@_call_timeout_option(
    "Seconds a detector or estimator call may take before it is recorded as a plugin error (0: no limit)."
)
@_pipeline_option(
    "An image pipeline fn(image, metadata) -> image (your ISP, denoiser, compressor) run on each sensor image "
    "before detection; its failure on an item fails that item's rows."
)
@click.option(
    "--force",
    is_flag=True,
    help="Overwrite RESULTS, RESULTS_corners.csv and RESULTS_outliers.json (removed by a run without --outliers); "
    "nothing else.",
)
@_outlier_options
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Root seed of --outliers' injection; needs --outliers.",
)
@click.option(
    "--photometric/--no-photometric",
    default=True,
    show_default=True,
    help="The photometric bound of each generated item (photometric_crlb_rot_deg: the least mean δθ any "
    "pipeline can reach on its pixels; ~0.4 s of one core an item of 640×480, ~3 s through a lens). "
    "--no-photometric skips it.",
)
@_progress_option
def run_command(
    folder,
    out_path,
    detectors,
    estimators,
    camera_file,
    target_spec,
    workers,
    scheduler,
    call_timeout,
    pipeline,
    force,
    outlier_fraction,
    outlier_px,
    seed,
    photometric,
    progress,
) -> None:
    """Score every item × detector × estimator × point subset (all, outer4, three; visible: the
    corners a partial detection found) against the truth.

    A bad item (unreadable or inconsistent truth, unreadable image, image size differing from its truth)
    and a detector or estimator that raises, returns the wrong type or overruns --call-timeout are
    failed rows with their reason; the run goes on. Exit 0 when RESULTS is written (failures counted in
    the summary), 1 on a usage error (nothing written), 2 on a malformed command line, 130 on Ctrl-C.

    With --outliers (FRACTION below 0.875, so that a detection of 4 corners keeps one unmoved), each item ×
    detector's found corners have round(FRACTION·found) moved after detection (seeded by --seed, the item and
    the detector: the same at any --workers); RESULTS_corners.csv flags them
    (outlier), the rows carry n_outliers and a robust estimator's n_inliers, inlier_precision and
    inlier_recall, and RESULTS_outliers.json records the settings.

    Every row carries its item's photometric bound (photometric_crlb_rot_deg: the mean δθ of an efficient
    pipeline on the item's raw pixels, from the truth alone) or, in photometric_reason, why it has none (a
    photograph, a sensor without noise, motion blur, defocus, --no-photometric).
    """
    import warnings

    from click.core import ParameterSource

    from checkerpose.eval.config import board
    from checkerpose.eval.items import find_items
    from checkerpose.eval.outliers import check_run_fraction
    from checkerpose.eval.parallel import executor_for
    from checkerpose.eval.results import check_out_path, corners_path, outliers_path, summarise, write_results
    from checkerpose.eval.run import methods, run
    from checkerpose.eval.tables import format_failures, format_inliers, format_outcome, format_summary
    from checkerpose.io import refuse_existing, write_json
    from checkerpose.provenance import provenance

    if outlier_fraction is None and click.get_current_context().get_parameter_source("seed") not in (
        ParameterSource.DEFAULT,
        None,
    ):
        raise click.UsageError("--seed needs --outliers FRACTION (it seeds only the outlier injection)")
    if outlier_fraction is not None:
        try:
            check_run_fraction(outlier_fraction)
        except ValueError as error:
            raise click.BadParameter(
                str(error).replace("fraction (the share of points moved)", "a share"), param_hint="'--outliers'"
            ) from None
    outliers = _outlier_settings(outlier_fraction, outlier_px, seed)
    try:
        check_out_path(out_path, force=True)  # its other checks; the files it replaces, with the settings' below
        replaced = [out_path, corners_path(out_path), outliers_path(out_path)]  # no stale settings left behind
        names = f"{', '.join(p.name for p in replaced[:-1])} and {replaced[-1].name}"
        refuse_existing(replaced, force, f"overwrite (it replaces {names}, nothing else)")
        methods(detectors or None, estimators or None)  # every name checked before any file is read
        detectors, estimators = detectors or None, estimators or None  # None: run's defaults for the items' target
        target = board(*target_spec) if target_spec else None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            items = find_items(folder, camera_file, target)
        for warning in caught:
            click.echo(f"warning: {warning.message}", err=True)
        executor, close = executor_for(scheduler)
        corners: list[dict] = []
        try:
            rows = run(
                items,
                detectors,
                estimators,
                workers=workers,
                executor=executor,
                progress=_show_progress(progress),
                corners=corners,
                call_timeout_s=call_timeout or None,
                pipeline=pipeline,
                outliers=outliers,
                photometric=photometric,
            )
        finally:
            close()
        identity = write_results(rows, out_path, force=force, corner_rows=corners)
        if outliers is not None:
            document = {"schema": "checkerpose.run.outliers/1", "run_id": identity, "results": out_path.name}
            write_json(outliers_path(out_path), document | outliers.to_dict() | {"versions": provenance()}, True)
        else:  # --force over a run with outliers: its settings are not this run's
            outliers_path(out_path).unlink(missing_ok=True)
    except (ValueError, FileExistsError, OSError) as error:
        raise _failure(error) from error
    except KeyboardInterrupt:
        click.echo("interrupted (Ctrl-C): nothing written", err=True)
        sys.exit(130)
    click.echo(format_summary(summarise(rows)))
    for line in format_inliers(rows):
        click.echo(line)
    for line in format_failures(rows):
        click.echo(line)
    if photometric:
        click.echo(_photometric_line(rows))
    written = corners_path(out_path).name + ("" if outliers is None else f" and {outliers_path(out_path).name}")
    click.echo(f"wrote {out_path} and {written}: {format_outcome(rows)}, from {len(items)} items")


def _photometric_line(rows: list[dict]) -> str:
    """``photometric bound: K of N items`` and, for the others, the most common reason with its count."""
    from checkerpose.eval.results import photometric_coverage

    coverage = photometric_coverage(rows)
    line = f"photometric bound: {coverage.with_bound} of {coverage.items} items"
    if coverage.reasons:
        reason, count = coverage.reasons[0]
        more = len(coverage.reasons) - 1
        line += f"; without ×{count}: {reason}" + (f" (and {more} other reasons)" if more else "")
    return line


@main.command()
@click.argument("results", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@_file_option(
    "--montecarlo", "montecarlo_path", "JSON from `checkerpose montecarlo --json`: the paper's table.", exists=True
)
@click.option(
    "--dataset",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="The generated folder: thumbnails of the worst items and the dataset's provenance.",
)
@click.option(
    "--sweep",
    "sweeps",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    multiple=True,
    help="A CSV from `checkerpose sweep` (pose error against one impairment); repeatable.",
)
@_file_option(
    "--baseline",
    "baseline",
    "RESULTS.csv|parquet of an earlier run: shown beside these results with the deltas and their confidence "
    "intervals, significant changes highlighted.",
    exists=True,
)
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option("--force", is_flag=True, help="Overwrite an existing report.")
def report(results, montecarlo_path, dataset, sweeps, baseline, out_path, force) -> None:
    """Write one self-contained HTML error report (opens offline) from RESULTS.csv|parquet.

    Exit 1 with a message naming the file and the column or key for an input that is not what it should
    be (as generate and run do), 2 for a usage error; what the report leaves out is a warning on stderr.
    """
    import warnings

    from checkerpose.eval.report import ReportWarning, write_report

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ReportWarning)
            # a name with a character the font lacks is drawn with a box: nothing the reader must act on
            warnings.filterwarnings("ignore", message=MISSING_GLYPH, category=UserWarning)
            write_report(results, out_path, montecarlo_path, dataset, force=force, sweeps=sweeps, baseline=baseline)
    except (ValueError, FileExistsError, OSError) as error:
        raise _failure(error) from error
    for warning in caught:  # one line each: the message, never Python's source line
        text = str(warning.message)
        click.echo(
            f"warning: {text if issubclass(warning.category, ReportWarning) else ' '.join(text.split())}", err=True
        )
    click.echo(f"wrote {out_path.resolve()}")


#: matplotlib's warning for a character its fonts lack ("Glyph 127919 (...) missing from font(s) DejaVu Sans."),
#: silenced by ``report``.
MISSING_GLYPH = r"Glyph \d+.* missing from "


def _shared_paths(outputs: dict[str, Path | None], inputs: dict[str, Path | None]) -> dict[str, str]:
    """Each of regress's outputs that is one file with another output or an input, and why (a summary appended
    to the baseline, or an HTML report over the JUnit file, would destroy it); the others are safe to write."""
    given = [(name, Path(path)) for name, path in [*inputs.items(), *outputs.items()] if path is not None]
    shared = {}
    for name, path in outputs.items():
        others = [other for other, at in given if other != name and path is not None and _same_file(path, at)]
        if others:
            shared[name] = f"{name} {path} is {' and '.join(others)} too: expected a file of its own"
    return shared


def _inputs_before_loading(suite: str, baseline: Path | str | None) -> dict[str, Path | None]:
    """regress's input files known before its suite is loaded: ``--baseline`` where given, and ``--suite`` where
    it names an existing file rather than a preset (:func:`checkerpose.eval.config.read_toml`'s order)."""
    suite_file = None if str(suite) in presets("suite") or not Path(suite).exists() else Path(suite)
    return {"the baseline": Path(baseline) if baseline is not None else None, "the suite file": suite_file}


def _same_file(one: Path | str, other: Path | str) -> bool:
    """Whether two paths are one file: the same device and inode where both exist (a hard link too,
    :func:`os.path.samefile`), else the same path once links are resolved."""
    one, other = Path(one), Path(other)
    if one.exists() and other.exists():
        try:
            return os.path.samefile(one, other)
        except OSError:
            pass
    return one.resolve() == other.resolve()


def _error_checks(cases: list[tuple[str, str]], baseline: dict | None, suite=None) -> list:
    """The checks of a gate that could not measure: each case with the baseline's value, its seed-to-seed
    spread and the suite's tolerance where known."""
    from checkerpose.eval.regress import Check, baseline_spread

    def known(scenario: str, metric: str) -> float:
        value = ((baseline or {}).get("metrics") or {}).get(scenario, {}).get(metric)
        return float(value) if isinstance(value, (int, float)) else math.nan

    def spread(scenario: str, metric: str) -> tuple[float | None, int]:
        try:
            return baseline_spread(baseline, scenario, metric) if baseline else (None, 0)
        except (KeyError, TypeError, ValueError):  # a baseline read before it was checked
            return None, 0

    checks = []
    for scenario, metric in cases:
        if scenario == "regress":
            continue
        tolerance = suite.tolerances_of(scenario).get(metric) if suite is not None else None
        extra = {"tolerance": tolerance} if tolerance is not None else {}
        sigma, seeds = spread(scenario, metric)
        checks.append(
            Check(
                scenario,
                metric,
                math.nan,
                known(scenario, metric),
                math.nan,
                "error",
                **extra,
                spread=sigma,
                seeds=seeds,
            )
        )
    return checks


def _write_failure(error: Exception) -> str:
    """Why a write failed, in words: an OSError's reason (not the temporary file's name it carries), else the
    error's kind and message."""
    if isinstance(error, OSError) and error.strerror:
        return error.strerror
    return f"{type(error).__name__}: {error}"


class UsageFailure(click.ClickException):
    """A usage error of ``regress``: exit status 2."""

    exit_code = 2


@main.command()
@click.option("--suite", default="ci", show_default=True, help="A built-in suite (ci) or a suite FILE.toml.")
@_file_option("--baseline", "baseline_path", "Baseline JSON (default: the suite's committed baseline).")
@click.option("--detector", default="classic", show_default=True, help="Detector name or module:function.")
@click.option("--estimator", default="perspective", show_default=True, help="Estimator name or module:function.")
@_file_option(
    "--junit",
    "junit_path",
    "Write JUnit XML: one testcase per scenario × metric (with <error> when the gate cannot measure).",
)
@_file_option(
    "--html",
    "html_path",
    "Write a self-contained HTML comparison report: the verdict, every check with its tolerance and the "
    "baseline's seed-to-seed spread, the worst items' thumbnails (also on an error).",
)
@_file_option(
    "--summary",
    "summary_path",
    "Append a Markdown summary (verdict and table) to FILE, e.g. $GITHUB_STEP_SUMMARY; created if missing.",
)
@click.option(
    "--update-baseline",
    is_flag=True,
    help="Rewrite the baseline with this run's figures and their seed-to-seed spread (the suite rendered at its "
    "spread_seeds seeds, default 3).",
)
@_workers_option
@click.option(
    "--call-timeout",
    "call_timeout",
    type=_FiniteFloat(min=0, min_open=True),
    default=None,
    help="Seconds one detector or estimator call may take before the gate stops with a plugin error "
    "(exit 2); default: the suite's call_timeout_s, else 60.",
)
@click.option(
    "--pipeline",
    default=None,
    metavar="MODULE:FUNCTION",
    help="An image pipeline fn(image, metadata) -> image run on each sensor image before the detector "
    "(default: the suite's [pipeline]); one that raises or returns no image is an error (exit 2).",
)
def regress(
    suite,
    baseline_path,
    detector,
    estimator,
    junit_path,
    html_path,
    summary_path,
    update_baseline,
    workers,
    call_timeout,
    pipeline,
) -> None:
    """CI gate: render a fixed suite, run the pipeline, fail (exit 1) on any metric worse than the baseline.

    A metric fails only when it is worse than baseline · (1 + rtol) + atol + k · spread (the baseline's
    seed-to-seed spread: how much another draw of the suite's items moves the metric, measured over the
    suite's seeds; an entry naming none of them: 3 spreads); an improvement is reported. A tolerance with a
    multiple of the spread whose margin is still 0 (a spread of 0, no atol, and no rtol or a baseline of 0) is
    an exact check (warned).
    Exit 0: no regression; 1: a regression; 2: an error — a usage error (unknown suite, malformed or
    foreign baseline, malformed suite, a plugin that cannot be imported) or a broken plugin (it raised,
    returned the wrong type or overran the per-call timeout, or ended its worker process), never counted as a
    regression; 130: interrupted (Ctrl-C). With --junit, every exit but 0 and 1 writes a JUnit file whose
    testcases carry <error>; a file at --junit that checkerpose did not write is never replaced (exit 2).
    --html and --summary are each written on every exit where their path is safe, an error saying what
    failed (a refused one does not stop the other); a file at --html that checkerpose did not write is never
    replaced (exit 2), an earlier report there reads "in progress" while the gate measures, and --summary
    appends. Every output (and, with --update-baseline, the baseline) is checked before anything is measured:
    a folder that is missing or not writable, or a --summary or baseline file that is read-only, is exit 2
    naming it; an output that still cannot be written at the end is exit 2 naming it (never 1), the others
    written and saying so. With --update-baseline, --junit, --html and --summary show each metric's old →
    new baseline value, the verdict "baseline rewritten" (JUnit: passing testcases reading "rewritten").
    """
    import warnings

    from checkerpose.eval import gate_report
    from checkerpose.eval import regress as gate
    from checkerpose.eval.config import ConfigError, ConfigNotFound, load
    from checkerpose.eval.pipeline import load_pipeline
    from checkerpose.eval.regress import (
        PluginFault,
        RegressError,
        check_baseline_path,
        check_junit_path,
        compare,
        load_baseline,
        read_baseline_document,
        rewritten_checks,
        write_baseline,
        write_junit,
        write_junit_error,
    )
    from checkerpose.eval.tables import format_baseline_changes, format_checks

    loaded = baseline = None
    baseline_file = baseline_path
    # the output paths checked, each on its own: nothing but checkerpose's own reports there, no file shared
    junit_ok = html_ok = summary_ok = False
    evidence: dict = {}
    methods = {"detector": str(detector), "estimator": str(estimator), "pipeline": pipeline or ""}
    outputs = {"--junit": junit_path, "--html": html_path, "--summary": summary_path}

    def write_html(outcome) -> str:
        """--html ("" when written, else why not); where it cannot be written, the gate's page there (an
        earlier run's verdict, or this run's "in progress") is removed or, failing that, said not to be this
        run's."""
        if html_path is None:
            return ""
        lost = ""
        if html_ok:
            try:
                gate_report.write_html(html_path, outcome)
                return ""
            except Exception as report_error:  # the verdict stands; the lost report is said
                lost = f"cannot write --html {html_path}: {_write_failure(report_error)}"
                click.echo(lost, err=True)
                if gate_report.is_gate_html(html_path):
                    try:
                        Path(html_path).unlink()
                        click.echo(f"removed {html_path}: it did not hold this run's verdict", err=True)
                        return lost
                    except OSError:
                        pass
        if gate_report.is_gate_html(html_path):
            click.echo(f"warning: {html_path} holds an earlier run's report, not this run's", err=True)
        return lost

    def write_reports(outcome, lost_before: list[str] | None = None) -> list[str]:
        """--html and --summary, each where it is safe; one that cannot be written is said (on stderr, and in
        the other report) and returned. An output lost (``lost_before``: --junit's) makes a passing verdict
        an error in the reports (:func:`~checkerpose.eval.gate_report.with_outputs_lost`): the HTML report,
        written before the summary, is written again where the summary is lost."""
        outcome.methods, outcome.baseline_file = methods, str(baseline_file or "")
        if baseline:
            outcome.baseline_methods = {
                k: str(baseline[k]) for k in ("detector", "estimator", "pipeline") if k in baseline
            }
        lost_before = list(lost_before or [])
        html_lost = write_html(gate_report.with_outputs_lost(outcome, lost_before))
        lost = [html_lost] if html_lost else []
        if summary_path is not None and summary_ok:
            try:
                gate_report.write_summary(summary_path, gate_report.with_outputs_lost(outcome, lost_before + lost))
            except Exception as report_error:  # the verdict stands; the lost report is said
                lost.append(f"cannot write --summary {summary_path}: {_write_failure(report_error)}")
                click.echo(lost[-1], err=True)
                if html_ok and not html_lost:  # the HTML report written must not read as a pass either
                    lost += [m for m in [write_html(gate_report.with_outputs_lost(outcome, lost_before + lost))] if m]
        return lost

    def fail(error: Exception | str, cases=None, kind: str = "usage error", details=None, exit_code: int = 2):
        message = _message(error)
        if junit_path is not None and junit_ok:
            try:
                write_junit_error(junit_path, loaded.name if loaded else "checkerpose", message, details, cases, kind)
            except Exception as junit_error:  # the error stands; the lost report is said
                click.echo(f"cannot write --junit {junit_path}: {_write_failure(junit_error)}", err=True)
        write_reports(
            gate_report.GateOutcome(
                loaded.name if loaded else "checkerpose",
                "error",
                _error_checks(cases or [], baseline, loaded),
                message=message if message.startswith(kind) or kind == "error" else f"{kind}: {message}",
                details=list(details or [message]),
                measured=has_measured,
            )
        )
        failure = UsageFailure(message)
        failure.exit_code = exit_code
        raise failure from None

    def every_case():
        return [(s, m) for s, _ in loaded.scenarios for m in loaded.tolerances] if loaded else None

    def refuse_outputs(inputs: dict[str, Path | None], refuse: bool = True) -> None:
        """Check each output on its own (and that none shares a file with another or an input); mark the safe
        ones, and raise ValueError — the gate's error, written to those — where one is not (``refuse``) or
        where one shares a file with another or an input (always: writing it would destroy that file)."""
        nonlocal junit_ok, html_ok, summary_ok
        refused = {}
        for name, check in (
            ("--junit", check_junit_path),
            ("--html", gate_report.check_html_path),
            ("--summary", gate_report.check_summary_path),
        ):
            if outputs[name] is not None:
                try:
                    check(outputs[name])
                except RegressError as error:
                    refused[name] = _message(error)
        shared = _shared_paths(outputs, inputs)
        refused = shared | refused
        junit_ok, html_ok, summary_ok = (outputs[n] is not None and n not in refused for n in outputs)
        if refused and (refuse or shared):
            raise ValueError("; ".join(refused.values()))

    def write_outputs(outcome, checks) -> None:
        """The last writes, once the gate has its verdict: --junit, then --html and --summary (each told of
        an earlier one lost, a passing verdict then an error: never a pass with exit 2). One that cannot be
        written is exit 2 naming it, never 1 or a traceback; the others are still written."""
        lost = []
        if junit_path is not None:
            try:
                write_junit(checks, junit_path, loaded)
            except Exception as junit_error:
                lost.append(f"cannot write --junit {junit_path}: {_write_failure(junit_error)}")
                click.echo(lost[-1], err=True)
        lost += write_reports(outcome, lost)
        if lost:
            found = f"found {outcome.headline}" if outcome.verdict == "regressed" else outcome.headline
            raise UsageFailure(f"{'; '.join(lost)} (the gate {found}, but an output is missing)")

    has_measured = False  # whether the gate measured before it failed (a file it then could not write)
    try:
        # the safe ones known, should the suite not load: against the inputs known before loading it (a
        # summary appended to the baseline or the suite file is refused even where the suite is malformed)
        refuse_outputs(_inputs_before_loading(suite, baseline_path), refuse=False)
        loaded = load("suite", suite)
        if pipeline is not None:
            try:
                load_pipeline(pipeline)
            except ValueError as error:
                raise ValueError(f"--pipeline: {error}") from None
        chosen_pipeline = pipeline if pipeline is not None else loaded.pipeline
        methods["pipeline"] = chosen_pipeline or ""
        baseline_file = baseline_path or loaded.default_baseline
        refuse_outputs({"the baseline": baseline_file, "the suite file": loaded.path})
        if update_baseline:
            check_baseline_path(baseline_file)  # a new baseline can be written there: before measuring
        # an earlier run's report must not outlive this one: "in progress" until this run's verdict replaces it
        write_html(gate_report.GateOutcome(loaded.name, "running", methods=methods, baseline_file=str(baseline_file)))
        unusable_baseline = ""  # why the old baseline cannot be compared with (said once it is replaced)
        if not update_baseline:
            baseline = load_baseline(baseline_file, loaded)
            exact = gate.exact_by_zero_spread_warning(gate.exact_by_zero_spread(baseline, loaded))
            if exact:
                click.echo(f"warning: {exact}", err=True)
            for line in gate.method_mismatch_warnings(baseline, detector, estimator):
                click.echo(f"warning: {line}", err=True)
        elif Path(baseline_file).exists():
            read_baseline_document(baseline_file)  # never overwrite a file that is not a baseline
            try:
                baseline = load_baseline(baseline_file, loaded)
            except RegressError as error:
                unusable_baseline = _message(error)
        options = {"workers": workers, "call_timeout_s": call_timeout, "pipeline": chosen_pipeline}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if html_path is not None:  # the thumbnails' renders and rows
                options["evidence"] = evidence
            notes: dict[str, str] = {}
            measured = gate.measure(loaded, detector, estimator, notes=notes, **options)
            has_measured = True
            if update_baseline:
                gate.check_baseline_values(baseline_file, measured, notes=notes)  # before the other seeds
                options.pop("evidence", None)
                spread, seeds = gate.measure_spread(
                    loaded, detector, estimator, measured, loaded.spread_seeds, **options
                )
        for warning in caught:
            click.echo(f"warning: {warning.message}", err=True)
        if update_baseline:
            try:
                write_baseline(baseline_file, loaded, measured, detector, estimator, chosen_pipeline, spread, seeds)
            except OSError as error:  # its temporary file's name is not the user's
                raise RegressError(
                    f"cannot write the baseline {baseline_file}: {_write_failure(error)}; it is unchanged"
                ) from None
            written = read_baseline_document(baseline_file)
    except PluginFault as error:
        fail(error, every_case(), "plugin error", error.messages)
    except ConfigNotFound as error:
        fail(error)
    except ConfigError as error:
        fail(f"malformed suite: {error}")
    except (RegressError, ValueError, OSError) as error:  # after measuring: a baseline that cannot be written
        fail(error, every_case() if has_measured else None, "error" if has_measured else "usage error")
    except KeyboardInterrupt:  # exit 130 (128 + SIGINT), the shell's code: neither a pass nor a regression
        what = "the baseline was not rewritten" if has_measured else "nothing was measured"
        fail(f"interrupted (Ctrl-C): {what}", every_case(), "interrupted", exit_code=130)
    except Exception as error:  # a checkerpose bug: an error (exit 2), never a pass or a regression
        fail(f"internal error: {type(error).__name__}: {error}", every_case(), "internal error")
    described = gate_report.describe_methods(methods)
    if update_baseline:
        if unusable_baseline:
            click.echo(f"the old baseline was replaced without comparison: {unusable_baseline}")
        click.echo(f"baseline {baseline_file} rewritten for {described}:")
        for line in format_baseline_changes(measured, baseline["metrics"] if baseline else None):
            click.echo(line)
        click.echo(f"seed-to-seed spread (sample standard deviation over {loaded.spread_seeds} seeds):")
        for scenario, values in spread.items():
            click.echo(f"  {scenario:<16} " + ", ".join(f"{m} {v:.3g}" for m, v in values.items()))
        exact = gate.exact_by_zero_spread_warning(gate.exact_by_zero_spread(written, loaded))
        if exact:
            click.echo(f"warning: {exact}", err=True)
        rewritten = rewritten_checks(measured, baseline, written, loaded)  # old → new, never new against new
        baseline = written  # the provenance: what the file holds now
        write_outputs(gate_report.GateOutcome(loaded.name, "rewritten", rewritten, evidence=evidence), rewritten)
        return
    checks = compare(measured, baseline, loaded)
    click.echo(f"suite {loaded.name}: {described} against {baseline_file}")
    click.echo(format_checks(checks))
    regressed = [c for c in checks if c.status == "regressed"]
    improved = [c for c in checks if c.status == "improved"]
    if improved:
        click.echo("improved: " + "; ".join(c.text for c in improved))
    if regressed:
        click.echo("REGRESSION: " + "; ".join(c.text for c in regressed), err=True)
    verdict = "regressed" if regressed else "passed"
    write_outputs(gate_report.GateOutcome(loaded.name, verdict, checks, evidence=evidence), checks)
    if regressed:
        sys.exit(1)
    click.echo(f"no regression ({len(checks)} checks)")


if __name__ == "__main__":  # pragma: no cover
    main()
