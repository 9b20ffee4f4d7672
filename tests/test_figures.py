"""The reports' shared figure helpers: inline SVG whose ids never collide across figures of one page."""

from __future__ import annotations

import re

from checkerpose.eval.figures import new_figure, svg, svg_context

_IDS = re.compile(r'\bid="([^"]+)"')
_REFERENCES = re.compile(r'(?:url\(#|href="#)([^")]+)')


def _figure(y):
    figure = new_figure(figsize=(3, 2))
    axis = figure.subplots()
    axis.plot([0, 1, 2], y, marker="o")  # markers are <defs> referenced by <use href="#…">
    axis.set_title("a title")
    return figure


def test_two_figures_share_no_id_and_each_reference_resolves_in_its_own_svg():
    with svg_context():
        first, second = svg(_figure([1, 2, 3])), svg(_figure([1, 3, 2]))
    first_ids, second_ids = _IDS.findall(first), _IDS.findall(second)
    assert first_ids and second_ids
    assert len(set(first_ids)) == len(first_ids)  # unique inside a figure, as matplotlib made them
    assert not set(first_ids) & set(second_ids)
    for markup, ids in ((first, set(first_ids)), (second, set(second_ids))):
        references = _REFERENCES.findall(markup)
        assert references  # the markers and clip paths are used by reference
        assert set(references) <= ids


def test_the_same_figure_gives_the_same_markup():
    with svg_context():
        assert svg(_figure([1, 2, 3])) == svg(_figure([1, 2, 3]))


def test_a_long_name_is_shortened_and_a_title_of_words_is_not():
    from checkerpose.eval.figures import LONGEST_WORD, literal

    first, second = "p" * 80 + ".module:detect_v1", "p" * 80 + ".module:detect_v2"
    assert len(literal(first)) == LONGEST_WORD and literal(first).startswith("ppp") and "…" in literal(first)
    assert literal(first) != literal(second)  # names differing at the end stay apart
    assert literal(first).endswith("module:detect_v1")
    title = "projective is 3.3× the perspective error on 4 corners (3 detectors, 95 % CIs below)"
    assert literal(title) == title
    assert literal("cost $x^2$") == r"cost \$x^2\$"
