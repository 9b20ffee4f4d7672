"""The report in a real browser (Playwright driving the system's Chromium, every request but the page refused):
the verdict on a constructed dataset (its numbers and its judgement sentence), the pivot's sorting and
filtering, no console message or page error, and every in-page link leading to an element.

The results are synthetic (seeded, :func:`_helpers.synthetic_results`) with the projective method's errors on
the four outer corners made :data:`PROJECTIVE_FACTOR` times larger and one perspective estimate failed, so the
verdict's ratio and its interval (the expanded percentile bootstrap) are computed here with numpy and scipy
from the rows written, independently of the report's code.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from _helpers import (
    DETECTORS,
    RESULT_FIELDS,
    offline_chromium,
    open_offline,
    synthetic_results,
    write_table,
)

from checkerpose.eval.report import write_report

ITEMS = 30
PROJECTIVE_FACTOR = 7.0
#: The failed estimate: (item, detector, estimator, subset).
FAILED = ("000003", "classic", "perspective", "outer4")


@pytest.fixture(scope="module")
def constructed(tmp_path_factory):
    """The report of the constructed run, and its rows as written (numbers as floats, ok as bool)."""
    root = tmp_path_factory.mktemp("browser")
    results, rows, _ = synthetic_results(root, items=ITEMS, seed=12, run_id="0123456789abcdef")
    for row in rows:
        if row["estimator"] == "projective" and row["subset"] == "outer4":
            row["rot_err_deg"] *= PROJECTIVE_FACTOR
        if (row["item"], row["detector"], row["estimator"], row["subset"]) == FAILED:
            row.update(ok="false", rot_err_deg="", trans_err_mm="", reason="constructed failure")
    write_table(results, RESULT_FIELDS, rows)
    report = write_report(results, root / "report.html")
    return report, rows


@pytest.fixture(scope="module")
def compared(tmp_path_factory, constructed):
    """The constructed run's report against a baseline of another seed (its comparison section)."""
    root = tmp_path_factory.mktemp("baseline")
    baseline, _, _ = synthetic_results(root, items=ITEMS, seed=13, run_id="fedcba9876543210")
    return write_report(constructed[0].parent / "results.csv", root / "compared.html", baseline=baseline)


@pytest.fixture(scope="module")
def browser():
    with offline_chromium() as chromium:
        yield chromium


@pytest.fixture
def opened(browser, constructed):
    page = open_offline(browser, constructed[0])
    yield page
    page.page.close()


def _clean(opened) -> None:
    assert opened.messages == [], opened.messages
    assert opened.errors == [], opened.errors
    assert opened.refused == [], opened.refused


def _ok(row: dict) -> bool:
    return row["ok"] == "true"


def _paired(rows: list[dict], detector: str) -> tuple[np.ndarray, np.ndarray]:
    """Perspective and projective δθ on outer4 of ``detector``, over the items where both succeeded."""
    by = {
        (r["item"], r["estimator"]): r["rot_err_deg"]
        for r in rows
        if r["detector"] == detector and r["subset"] == "outer4" and _ok(r)
    }
    items = sorted({item for item, estimator in by if estimator == "perspective"})
    items = [item for item in items if (item, "projective") in by]
    return np.array([by[(i, "perspective")] for i in items]), np.array([by[(i, "projective")] for i in items])


def _bootstrap_interval(perspective: np.ndarray, projective: np.ndarray) -> tuple[float, float]:
    """The 95 % expanded percentile interval (Hesterberg 2015, §5.1: the bootstrap distribution read at the
    normal tail of √(n/(n−1)) · t_{n−1, 0.975}) of mean(projective)/mean(perspective), items resampled in pairs."""
    from scipy import stats

    n = len(perspective)
    tail = 100 * stats.norm.sf(math.sqrt(n / (n - 1)) * stats.t.ppf(0.975, n - 1))
    rng = np.random.default_rng(2024)
    picks = rng.integers(0, n, size=(20_000, n))
    ratios = projective[picks].mean(axis=1) / perspective[picks].mean(axis=1)
    low, high = np.percentile(ratios, [tail, 100 - tail])
    return float(low), float(high)


def test_the_verdict_states_the_constructed_ratio_and_its_interval(opened, constructed):
    _, rows = constructed
    page = opened.page
    claims = page.eval_on_selector_all(
        "#verdict .verdict-claim",
        "items => items.map(li => ({detector: li.dataset.detector, ratio: li.dataset.ratio,"
        " low: li.dataset.ratioLow, high: li.dataset.ratioHigh, items: li.dataset.items,"
        " text: li.querySelector('.verdict-ratio').textContent}))",
    )
    assert sorted(c["detector"] for c in claims) == sorted(DETECTORS)
    for claim in claims:
        perspective, projective = _paired(rows, claim["detector"])
        assert int(claim["items"]) == len(perspective) == ITEMS - (claim["detector"] == FAILED[1])
        ratio = projective.mean() / perspective.mean()
        assert float(claim["ratio"]) == pytest.approx(ratio, rel=1e-9)
        assert claim["text"] == f"{ratio:.3g}"
        low, high = _bootstrap_interval(perspective, projective)
        width = high - low
        assert float(claim["low"]) == pytest.approx(low, abs=0.1 * width)  # bootstrap noise: ~2 % of the width
        assert float(claim["high"]) == pytest.approx(high, abs=0.1 * width)
        assert float(claim["low"]) < ratio < float(claim["high"])
    failures = page.eval_on_selector("#verdict-failures", "p => [p.dataset.failed, p.dataset.results]")
    assert [int(n) for n in failures] == [1, len(rows)]  # every row is an estimate here: results = estimates
    assert page.text_content("#verdict-failures").startswith(f"1 of {len(rows):,} results failed")  # in <details>
    _clean(opened)


def _reads_as(text: str, value: float, digits: int = 2) -> bool:
    """Whether ``text`` is ``value`` rounded to ``digits`` significant digits (half a unit of the last)."""
    return abs(float(text) - value) <= 0.5 * 10 ** (math.floor(math.log10(abs(value))) - digits + 1) + 1e-12


def test_the_verdicts_sentence_says_what_the_constructed_data_shows(opened, constructed):
    """The paragraph itself: the projective error as the range of the detectors' ratios (numpy, 2 significant
    digits), an interval above 1 and the words for it ("as the paper says", never "cannot tell" or "contrary"),
    the item counts, and the one constructed failure with its item and reason."""
    _, rows = constructed
    text = " ".join(opened.page.inner_text("#verdict-text").split())
    ratios = []
    for detector in DETECTORS:
        perspective, projective = _paired(rows, detector)
        ratios.append(projective.mean() / perspective.mean())
    claim = re.search(
        r"On the 4 corners the projective error is ([\d.]+)(?:–([\d.]+))?× the perspective "
        r"\(95 % CIs? (?:within )?([\d.]+)–([\d.]+); all 2 detectors, (\d+)–(\d+) items\), ([^;.]+)[;.]",
        text,
    )
    assert claim, text
    low, high, ci_low, ci_high, fewest, most, judgement = claim.groups()
    assert _reads_as(low, min(ratios)) and _reads_as(high or low, max(ratios)), (claim.group(0), ratios)
    assert 1 < float(ci_low) < min(ratios) and float(ci_high) > max(ratios)  # the interval lies above 1
    assert judgement == "as the paper says"
    assert "cannot tell" not in text and "contrary" not in text
    assert (int(fewest), int(most)) == (ITEMS - 1, ITEMS)  # the failed perspective estimate's item is unpaired
    item, _, _, _ = FAILED
    assert f"1 of {len(rows):,} results failed" in text and f"item {item}: constructed failure" in text
    assert "None" not in text and "nan" not in text.lower()
    _clean(opened)


def test_the_first_screen_holds_the_verdict(opened):
    """A reader who sees only the first 1280 × 800 screen sees the whole paragraph, the figure and the summary
    line of the details (each detector's claim, every finding), which open on a click."""
    page = opened.page
    for selector in ("#verdict-text", "#verdict-details > summary"):
        box = page.locator(selector).bounding_box()
        assert box is not None and box["height"] > 0 and box["y"] + box["height"] <= 800, (selector, box)
    box = page.locator("#verdict-figure").bounding_box()
    assert box is not None and box["y"] + box["height"] <= 800, box  # the whole figure too
    findings = page.locator("#verdict-findings li")
    assert findings.count() > len(DETECTORS) and not findings.first.is_visible()  # collapsed: the paragraph is short
    page.click("#verdict-details > summary")
    assert findings.first.is_visible() and page.locator("#verdict-claims .verdict-claim").first.is_visible()
    _clean(opened)


#: The wide run's extra estimators beside synthetic_results' and their error over the perspective one's.
WIDE_ESTIMATORS = {"cv_epnp": 4.3, "cv_ap3p": 3.7, "cv_ippe": 1.8, "cv_iterative": 1.1, "cv_sqpnp": 1.0}


def test_the_first_screen_holds_the_verdict_of_a_3_detector_10_estimator_run(browser, tmp_path):
    """On a run as wide as make demo's (3 detectors, 10 estimators, failures, groups above the bound), the
    whole paragraph, the whole figure and the pivot's heading are on the first 1280 × 800 screen."""
    results, rows, _ = synthetic_results(tmp_path, items=12, seed=14, run_id="00112233445566ff")
    wide = []
    for row in rows:
        for detector in (row["detector"], "skimage") if row["detector"] == "sb" else (row["detector"],):
            wide.append({**row, "detector": detector})
            if row["estimator"] == "perspective":
                wide += [{**row, "detector": detector, "estimator": "projective_svd"}]
                wide += [
                    {**row, "detector": detector, "estimator": name, "rot_err_deg": factor * row["rot_err_deg"]}
                    for name, factor in WIDE_ESTIMATORS.items()
                ]
    for row in wide[5:400:40]:  # failures on several items
        row.update(ok="false", rot_err_deg="", trans_err_mm="", reason="reprojection RMS 43.45 px exceeds 10 px")
    assert len({r["detector"] for r in wide}) == 3 and len({r["estimator"] for r in wide}) == 10
    write_table(results, RESULT_FIELDS, wide)
    opened = open_offline(browser, write_report(results, tmp_path / "wide.html"))
    page = opened.page
    text = page.inner_text("#verdict-text")
    assert "failed" in text and "Above 1.5× the CRLB" in text  # the run has what the paragraph must say
    for selector in ("#verdict-text", "#verdict-figure", "#pivot"):
        box = page.locator(selector).bounding_box()
        assert box is not None and box["y"] + box["height"] <= 800, (selector, box)
    _clean(opened)
    page.close()


def _pivot_names(page) -> list[tuple[str, str]]:
    cells = page.eval_on_selector_all(
        "#pivot-table tbody tr", "rows => rows.map(r => [r.cells[0].textContent, r.cells[1].textContent])"
    )
    return [tuple(c) for c in cells]


def _means(rows: list[dict], subset: str) -> dict[tuple[str, str], float | None]:
    """Mean δθ of the ok rows of ``subset`` per (detector, estimator); None for a pair that has no row there."""
    pairs = sorted({(r["detector"], r["estimator"]) for r in rows if r["estimator"]})
    means = {}
    for pair in pairs:
        values = [r["rot_err_deg"] for r in rows if (r["detector"], r["estimator"]) == pair and r["subset"] == subset]
        values = [v for v in values if v != ""]
        means[pair] = float(np.mean(values)) if values else None
    return means


@pytest.mark.parametrize("subset", ["outer4", "all"])
def test_clicking_a_pivot_header_sorts_its_rows_and_again_reverses_them(opened, constructed, subset):
    _, rows = constructed
    page = opened.page
    means = _means(rows, subset)
    assert _pivot_names(page) == sorted(means)  # as built: by detector, then estimator
    header = page.locator("#pivot-table thead th", has_text=subset).first
    header.click()
    ascending = sorted(means, key=lambda pair: (means[pair] is None, means[pair] or 0.0))
    assert ascending != sorted(means)  # the click has something to change
    assert _pivot_names(page) == ascending
    assert header.get_attribute("aria-sort") == "ascending"
    header.click()
    present = [pair for pair in means if means[pair] is not None]
    descending = sorted(present, key=lambda pair: -means[pair]) + [p for p in ascending if means[p] is None]
    assert _pivot_names(page) == descending  # a pair without the subset stays last
    assert header.get_attribute("aria-sort") == "descending"
    others = page.eval_on_selector_all("#pivot-table thead th", "hs => hs.map(h => h.getAttribute('aria-sort'))")
    assert sorted(others) == ["descending"] + ["none"] * (len(others) - 1)
    page.locator("#pivot-table thead th", has_text="estimator").first.click()  # a name column: text order
    assert [e for _, e in _pivot_names(page)] == sorted(e for _, e in means)
    _clean(opened)


def test_the_filter_hides_the_rows_that_do_not_match(opened, constructed):
    _, rows = constructed
    page = opened.page
    pairs = sorted({(r["detector"], r["estimator"]) for r in rows if r["estimator"]})

    def shown() -> list[tuple[str, str]]:
        cells = page.eval_on_selector_all(
            "#pivot-table tbody tr",
            "rows => rows.filter(r => r.offsetParent !== null)"
            ".map(r => [r.cells[0].textContent, r.cells[1].textContent])",
        )
        return [tuple(c) for c in cells]

    for query in ("Proj", "sb", "church", "classic persp", "nothing like it"):
        page.fill("#pivot-filter", query)
        needle = query.lower()
        expected = [p for p in pairs if needle in p[0] or needle in p[1] or needle in f"{p[0]} {p[1]}"]
        assert shown() == expected, query
        assert page.inner_text("#pivot-count") == f"{len(expected)} of {len(pairs)} rows"
    page.fill("#pivot-filter", "")
    assert shown() == pairs
    _clean(opened)


@pytest.mark.parametrize("which", ["plain", "with a baseline"])
def test_no_console_message_no_page_error_no_request_and_every_link_resolves(browser, constructed, compared, which):
    """Opened, its collapsed tables opened and sorted: nothing logged, nothing thrown, nothing fetched; every
    in-page link (href="#…") names an element's id, and every pivot, summary and bias row links to an item."""
    opened = open_offline(browser, constructed[0] if which == "plain" else compared)
    page = opened.page
    page.locator("#summary > summary").click()
    page.locator("#summary-table thead th", has_text="efficiency").first.click()
    if which != "plain":
        assert page.locator("#comparison").count() == 1
    links = page.eval_on_selector_all('a[href^="#"]', "links => links.map(a => a.getAttribute('href'))")
    assert links
    missing = page.evaluate(
        "links => links.filter(h => !document.getElementById(decodeURIComponent(h.slice(1))))", links
    )
    assert missing == []
    pivot_links = page.eval_on_selector_all("#pivot-table tbody tr", "rows => rows.map(r => !!r.querySelector('a'))")
    assert pivot_links and all(pivot_links)
    summary_links = page.eval_on_selector_all(
        "#summary-table tbody tr", "rows => rows.map(r => !!r.querySelector('a'))"
    )
    assert summary_links and all(summary_links)  # this run's few items all have a section
    bias_links = page.eval_on_selector_all("#bias-table tbody tr", "rows => rows.map(r => !!r.querySelector('a'))")
    assert len(bias_links) == len(DETECTORS) and all(bias_links)
    if which != "plain":  # the comparison's rows link to the candidate's worst item of their combination
        compared_links = page.eval_on_selector_all(
            "#comparison-table tbody tr", "rows => rows.map(r => !!r.querySelector('a'))"
        )
        assert compared_links and any(compared_links)
    _clean(opened)
    page.close()


def test_a_failed_item_has_a_section_saying_why(opened):
    """The constructed failure's item: its section exists and names the reason."""
    page = opened.page
    links = page.eval_on_selector_all(
        "#pivot-table tbody tr",
        "rows => rows.map(r => [r.cells[0].textContent, r.cells[1].textContent,"
        " r.querySelector('a') && r.querySelector('a').getAttribute('href')])",
    )
    href = next(h for d, e, h in links if (d, e) == FAILED[1:3])
    assert href is not None
    section = page.locator(f"[id='{href[1:]}']")
    assert FAILED[0] in section.inner_text() and "constructed failure" in section.inner_text()
    assert math.isfinite(section.bounding_box()["y"])
    _clean(opened)
