"""Bad input to the realism features (lens, sensor chain, motion) found by fuzzing: each is refused with a
message naming the key, what was expected and what was found, before anything is rendered or scored."""

from __future__ import annotations

import dataclasses

import pytest
from test_config import DATASET  # the hand-written dataset config of tests/test_config.py

from checkerpose import Camera
from checkerpose.eval import bop
from checkerpose.eval.config import parse_dataset
from checkerpose.render.motion import MAX_EXPOSURE_MS, MotionBlur
from checkerpose.truth import TruthError, check_lens_over_image, lens_fold_reason, parse_lens

WHERE = "000000.json"


def test_the_bop_refusal_names_the_configs_distortion_key():
    import tomllib

    dataset = parse_dataset(tomllib.loads(DATASET))
    distorted = dataclasses.replace(
        dataset, camera=dataclasses.replace(dataset.camera, distortion=(-0.1, 0.0, 0.0, 0.0))
    )
    with pytest.raises(ValueError) as error:
        bop.check_exportable(distorted)
    message = str(error.value)
    assert "[camera].distortion absent or all zero" in message, message
    assert message.endswith("found distortion [-0.1, 0.0, 0.0, 0.0] (opencv) in [camera].distortion"), message


@pytest.mark.parametrize(
    "dist, found",
    [
        (["0.1", 0, 0, 0], "found '0.1' in ['0.1', 0, 0, 0]"),
        ([0.1, "0", 0, 0], "found '0' in [0.1, '0', 0, 0]"),
        ([[0.1, False, 0, 0]], "found False in [[0.1, False, 0, 0]]"),
        ([None, 0, 0, 0], "found None"),
        ([{"k1": 0.1}, 0, 0, 0], "found {'k1': 0.1}"),
    ],
)
def test_a_dist_element_that_is_not_a_number_is_refused(dist, found):
    with pytest.raises(TruthError) as error:
        parse_lens({"dist": dist}, WHERE)
    message = str(error.value)
    assert message.startswith(f"{WHERE}: expected dist to be a list of numbers (finite; not strings, booleans"), message
    assert found in message, message


def test_numbers_in_a_flat_or_opencv_shaped_dist_are_taken():
    assert parse_lens({"dist": [-0.1, 0, 0.001, 0]}, WHERE) == ((-0.1, 0.0, 0.001, 0.0), "opencv")
    assert parse_lens({"dist": [[-0.1, 0, 0.001, 0]]}, WHERE) == ((-0.1, 0.0, 0.001, 0.0), "opencv")  # 1 × n
    assert parse_lens({"dist": [[-0.1], [0], [0.001], [0]]}, WHERE)[0] == (-0.1, 0.0, 0.001, 0.0)  # n × 1


def test_a_lens_folding_inside_the_image_is_refused_and_one_folding_outside_is_not():
    """k1 < 0 alone: r_d(r) = r (1 + k1 r²) peaks at r = 1/√(-3 k1), r_d = (2/3) r (an analytic fold). The
    160 × 120 image at f = 100 px reaches r_d = hypot(80, 60) / 100 = 1 at its corners."""
    for k1, folds in ((-0.1, False), (-0.2, True), (-3.0, True)):  # folds at r_d = 1.217, 0.861, 0.222
        camera = Camera(100.0, 100.0, 79.5, 59.5, 160, 120, (k1, 0.0, 0.0, 0.0))
        assert bool(lens_fold_reason(camera)) == folds, k1
    camera = Camera(100.0, 100.0, 79.5, 59.5, 160, 120, (-0.2, 0.0, 0.0, 0.0))
    with pytest.raises(TruthError) as error:
        check_lens_over_image(camera, WHERE)
    expected = f"{WHERE}: dist = [-0.2, 0.0, 0.0, 0.0] (camera_model 'opencv') cannot be used over the 160×120 image"
    assert str(error.value).startswith(expected), error.value
    assert lens_fold_reason(dataclasses.replace(camera, distortion=())) == ""


def test_an_exposure_is_bounded_and_printed_short():
    with pytest.raises(ValueError) as error:
        MotionBlur(velocity_mm_s=(1.0, 0.0, 0.0), exposure_ms=1e300)
    assert (
        str(error.value)
        == f"expected exposure_ms to be a positive finite number ≤ {MAX_EXPOSURE_MS:g} (ms), found 1e+300"
    )
    assert MotionBlur(velocity_mm_s=(1.0, 0.0, 0.0), exposure_ms=MAX_EXPOSURE_MS).exposure_ms == 1e6
