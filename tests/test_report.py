"""The HTML report: self-contained, escaped, and clean in a real browser."""

from __future__ import annotations

import csv
import json
import re
import shutil

import pytest
from _helpers import html_tables, offline_chromium, open_offline, paper_figures

from checkerpose.eval.config import load
from checkerpose.eval.dataset import generate
from checkerpose.eval.items import find_items
from checkerpose.eval.montecarlo import run_monte_carlo
from checkerpose.eval.report import write_report
from checkerpose.eval.results import write_results
from checkerpose.eval.run import run
from checkerpose.io import write_json

HOSTILE = '<script>alert("pwned")</script>'


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    dataset = root / "data"
    generate(load("dataset", "small").replace_count(3), dataset)
    corners: list[dict] = []
    rows = run(
        find_items(dataset), ["classic", "sb"], ["perspective", "projective", "church", "church4"], corners=corners
    )
    write_results(rows, root / "results.csv", corner_rows=corners)  # both files, one run_id, as `run` writes them
    result = run_monte_carlo(load("montecarlo", "horn1999"), trials=200, seed=1)
    write_json(root / "mc.json", result.to_dict())
    return root, dataset


def test_report_holds_every_section_inline(inputs):
    root, dataset = inputs
    out = write_report(root / "results.csv", root / "report.html", root / "mc.json", dataset)
    html = out.read_text()
    sections = ("verdict", "pivot", "summary", "distributions", "conditions", "bias", "ambiguity", "worst", "items")
    for section in (*sections, "paper", "provenance"):
        assert f'id="{section}"' in html
    assert html.count("<svg") >= 3 and "data:image/png;base64," in html
    assert 'id="bias-caption"' in html  # the corner file written with the results is theirs: shown
    assert "http://" not in html.replace("http://www.w3.org", "") and "https://" not in html  # no external resource
    assert "config sha256" in html


def test_the_papers_table_holds_each_estimators_figures_beside_the_papers(inputs):
    """The table under id="paper": one row per Monte Carlo estimator, its mean δθ the JSON's, its paper° the
    preset file's figure (blank where the paper has none) — cell by cell, not a substring anywhere."""
    root, dataset = inputs
    html = write_report(root / "results.csv", root / "paper.html", root / "mc.json", dataset).read_text()
    document = json.loads((root / "mc.json").read_text())
    tables = [table for table in html_tables(html) if table.section == "paper"]
    assert len(tables) == 1
    table = tables[0]
    assert [row[0] for row in table.rows] == [r["estimator"] for r in document["results"]]
    paper = paper_figures("horn1999")
    assert paper.keys() <= {r["estimator"] for r in document["results"]}
    for result in document["results"]:
        cells = table.row(result["estimator"])
        assert float(cells["mean δθ°"]) == pytest.approx(result["mean_attitude_error_deg"], abs=5e-5)
        assert int(cells["points"]) == result["n_points"]
        if result["estimator"] in paper:
            assert float(cells["paper°"]) == paper[result["estimator"]]
        else:
            assert cells["paper°"] == ""


def test_hostile_strings_from_data_are_escaped(inputs, tmp_path):
    root, _dataset = inputs
    with open(root / "results.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    for row in rows:
        row["detector"] = HOSTILE + row["detector"]
        row["item"] = HOSTILE + row["item"]
    with open(tmp_path / "hostile.csv", "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    html = write_report(tmp_path / "hostile.csv", tmp_path / "r.html").read_text()
    assert HOSTILE not in html
    assert "&lt;script&gt;alert(" in html


def test_report_opens_in_chromium_offline_without_console_errors(inputs, tmp_path):
    """The rendered run's report in Chromium (Playwright, every request but the file refused): no console
    message, no page error, its script ran, every in-page link leads to an element, and a screenshot of the
    first screen and of the whole page."""
    root, dataset = inputs
    report = write_report(root / "results.csv", tmp_path / "report.html", root / "mc.json", dataset)
    with offline_chromium() as browser:
        opened = open_offline(browser, report)
        page = opened.page
        assert opened.messages == [] and opened.errors == [] and opened.refused == []
        assert page.locator("svg").count() >= 3 and page.locator("table").count() >= 3
        links = page.eval_on_selector_all('a[href^="#"]', "links => links.map(a => a.getAttribute('href'))")
        assert links and all(page.locator(f"[id='{href[1:]}']").count() == 1 for href in links)
        assert page.locator("section.item img, section.item svg image").count() >= 1  # an item's picture
        page.screenshot(path=tmp_path / "first.png")
        page.screenshot(path=tmp_path / "report.png", full_page=True)
    assert (tmp_path / "first.png").stat().st_size > 30_000 and (tmp_path / "report.png").stat().st_size > 50_000


def _with_images(results_csv, out_csv, images: dict[str, str]) -> None:
    """A copy of ``results_csv`` in which the rows of each item in ``images`` name that image."""
    with open(results_csv, newline="") as stream:
        rows = list(csv.DictReader(stream))
    for row in rows:
        row["image"] = images.get(row["item"], row["image"])
    with open(out_csv, "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _worst_item(results_csv) -> str:
    with open(results_csv, newline="") as stream:
        scored = [
            r
            for r in csv.DictReader(stream)
            if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"] == "true" and r["rot_err_deg"]
        ]
    return max(scored, key=lambda r: float(r["rot_err_deg"]))["item"]


@pytest.mark.parametrize("where", ["parent", "absolute", "symlink"])
def test_thumbnails_are_read_only_from_inside_the_dataset(inputs, tmp_path, where):
    """The worst item's image is a readable copy outside --dataset: never read, said in the report and on stderr;
    the other items' thumbnails are still shown."""
    import cv2
    from click.testing import CliRunner

    from checkerpose.eval.cli import main

    root, dataset = inputs
    victim = _worst_item(root / "results.csv")
    outside = tmp_path / "outside.png"
    shutil.copyfile(dataset / f"{victim}.png", outside)
    folder = tmp_path / "data"
    shutil.copytree(dataset, folder)
    images = {}
    if where == "parent":
        images[victim] = "../outside.png"
    elif where == "absolute":
        images[victim] = str(outside)
    else:
        (folder / f"{victim}.png").unlink()
        (folder / f"{victim}.png").symlink_to(outside)
    assert cv2.imread(str(folder / images.get(victim, f"{victim}.png"))) is not None  # it would be readable
    _with_images(root / "results.csv", tmp_path / "results.csv", images)
    result = CliRunner().invoke(
        main, ["report", str(tmp_path / "results.csv"), "--dataset", str(folder), "--out", str(tmp_path / "r.html")]
    )
    assert result.exit_code == 0, result.output
    html = (tmp_path / "r.html").read_text()
    assert f'alt="item {victim}"' not in html
    assert html.count('<img alt="item ') >= 1  # the others are shown
    assert "not read" in result.output and victim in result.output
    assert "Not shown (only files inside the dataset folder are read):" in html  # a page: no command-line option
    notes = html[html.index('id="thumbnails-notes"') :]
    assert f"item {victim}" in notes[: notes.index("</ul>")]


def test_the_gallery_shows_a_failed_item_first_then_the_largest_perspective_errors(inputs, tmp_path):
    """One estimate of an item that is not the worst made a failure: the gallery's first thumbnail is that
    item, its caption the reason; the other items follow by their perspective δθ on all corners (the CSV's)."""
    root, dataset = inputs
    with open(root / "results.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    scored = {
        r["item"]: float(r["rot_err_deg"])
        for r in rows
        if (r["detector"], r["estimator"], r["subset"]) == ("classic", "perspective", "all") and r["ok"] == "true"
    }
    failed = min(scored, key=scored.get)  # the smallest error: last in the gallery, were it not failed
    for row in rows:
        if (row["item"], row["detector"], row["estimator"], row["subset"]) == (failed, "sb", "church", "three"):
            row.update(ok="false", rot_err_deg="", trans_err_mm="", reason="constructed failure")
    with open(tmp_path / "results.csv", "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    html = write_report(tmp_path / "results.csv", tmp_path / "r.html", dataset=dataset).read_text()
    gallery = html[html.index('id="worst"') : html.index('id="items"')]
    shown = re.findall(r'<img alt="item ([^"]*)"', gallery)
    captions = re.findall(r"<figcaption>([^<]*)</figcaption>", gallery)
    largest = {}
    for r in rows:
        if r["estimator"] == "perspective" and r["subset"] == "all" and r["ok"] == "true" and r["item"] != failed:
            largest[r["item"]] = max(largest.get(r["item"], 0.0), float(r["rot_err_deg"]))
    assert shown == [failed, *sorted(largest, key=lambda item: -largest[item])]
    assert captions[0] == f"{failed} — sb: failed: constructed failure"
