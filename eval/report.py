"""The HTML error report: one self-contained file that opens offline.

Figures are inline SVG (matplotlib), thumbnails base64 PNG, tables plain
HTML; a Content-Security-Policy forbids every external request, and the only
script sorts the summary table. Every string taken from data goes through
Jinja2's autoescaping (matplotlib escapes the text it writes into SVG).
"""

from __future__ import annotations

import base64
import io
import json
import platform
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
from jinja2 import Environment, PackageLoader, select_autoescape

from checkerpose import __version__
from checkerpose.io import atomic_path
from checkerpose.eval.run import corners_path, read_csv

__all__ = ["build_report", "write_report", "load_results"]

BIAS_SCALE = 200
WORST = 4


def load_results(path: Path | str) -> list[dict]:
    """Rows of a RESULTS.csv or RESULTS.parquet."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"expected a results file (RESULTS.csv or .parquet), found {str(path)!r}")
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pylist()
    return read_csv(path)


def _svg(figure) -> str:
    import matplotlib.pyplot as plt

    buffer = io.StringIO()
    figure.savefig(buffer, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(figure)
    text = buffer.getvalue()
    text = text[text.index("<svg"):]
    if "<metadata>" in text:  # RDF boilerplate (namespace URLs, creator): not needed inline
        text = text[:text.index("<metadata>")] + text[text.index("</metadata>") + len("</metadata>"):]
    return text


def _fmt(value, digits: int = 4) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _summary(rows: list[dict]) -> tuple[list[str], list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        if row.get("estimator"):
            groups[(row["detector"], row["estimator"], row["subset"])].append(row)
    header = ["detector", "estimator", "subset", "n", "failures", "mean δθ°", "median δθ°", "p95 δθ°",
              "mean Δt mm", "median Δt mm", "p95 Δt mm", "CRLB°", "efficiency"]
    table = []
    for (detector, estimator, subset), group in sorted(groups.items()):
        good = [r for r in group if r["ok"]]
        rot = np.array([r["rot_err_deg"] for r in good if r.get("rot_err_deg") is not None])
        trans = np.array([r["trans_err_mm"] for r in good if r.get("trans_err_mm") is not None])
        crlb = np.array([r["crlb_rot_deg"] for r in good if r.get("crlb_rot_deg") is not None])

        def stat(values, fn):
            return fn(values) if len(values) else None

        efficiency = stat(rot, np.mean) / np.mean(crlb) if len(rot) and len(crlb) else None
        table.append({
            "cells": [detector, estimator, subset, len(group), f"{1 - len(good) / len(group):.1%}",
                      _fmt(stat(rot, np.mean)), _fmt(stat(rot, np.median)), _fmt(stat(rot, lambda v: np.percentile(v, 95))),
                      _fmt(stat(trans, np.mean), 3), _fmt(stat(trans, np.median), 3),
                      _fmt(stat(trans, lambda v: np.percentile(v, 95)), 3), _fmt(stat(crlb, np.mean)),
                      _fmt(efficiency, 2)],
            "worse": efficiency is not None and efficiency > 2.0,
        })
    return header, table


def _distributions(rows: list[dict]) -> str:
    import matplotlib.pyplot as plt

    detectors = sorted({r["detector"] for r in rows if r.get("estimator")})
    subsets = ["all", "outer4", "three"]
    figure, axes = plt.subplots(len(subsets), max(1, len(detectors)), figsize=(4.2 * max(1, len(detectors)), 9),
                                squeeze=False)
    for j, detector in enumerate(detectors):
        for i, subset in enumerate(subsets):
            ax = axes[i][j]
            data, labels = [], []
            for estimator in sorted({r["estimator"] for r in rows if r.get("estimator")}):
                values = [r["rot_err_deg"] for r in rows if r["detector"] == detector and r["subset"] == subset
                          and r["estimator"] == estimator and r["ok"] and r.get("rot_err_deg")]
                if values:
                    data.append(values)
                    labels.append(estimator)
            if data:
                ax.boxplot(data, orientation="horizontal", tick_labels=labels, showfliers=True, flierprops={"markersize": 2})
                ax.set_xscale("log")
            ax.set_title(f"{detector}, {subset}", fontsize=9)
            ax.tick_params(labelsize=7)
            if i == len(subsets) - 1:
                ax.set_xlabel("attitude error δθ (deg)")
    figure.tight_layout()
    return _svg(figure)


def _conditions(rows: list[dict]) -> str:
    import matplotlib.pyplot as plt

    chosen = [r for r in rows if r.get("estimator") == "perspective" and r["subset"] == "all" and r["ok"]
              and r.get("rot_err_deg") is not None]
    figure, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for ax, column, label in zip(axes[:3], ("corner_sigma_px", "tilt_deg", "distance_mm"),
                                 ("corner noise σ (px)", "tilt (deg)", "distance (mm)")):
        for detector in sorted({r["detector"] for r in chosen}):
            points = sorted((r[column], r["rot_err_deg"], r["crlb_rot_deg"]) for r in chosen
                            if r["detector"] == detector and r.get(column) is not None and r.get("crlb_rot_deg"))
            if not points:
                continue
            x, err, crlb = np.array(points).T
            line = ax.plot(x, crlb, "-", linewidth=1, label=f"{detector} CRLB")[0]
            ax.plot(x, err, "o", markersize=3, color=line.get_color(), alpha=0.7, label=f"{detector} perspective")
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.set_ylabel("δθ (deg)")
    ax = axes[3]
    subsets = ("three", "outer4", "all")

    def by_subset(estimator=None, column="rot_err_deg"):
        xs, ys = [], []
        for subset in subsets:
            group = [r for r in rows if r.get("estimator") and r["subset"] == subset and r["ok"]
                     and r.get(column) is not None and (estimator is None or r["estimator"] == estimator)]
            if group:
                xs.append(np.mean([r["n_points"] for r in group]))
                ys.append(np.mean([r[column] for r in group]))
        return xs, ys

    for estimator in ("perspective", "projective", "church", "church4"):
        xs, ys = by_subset(estimator)
        if xs:
            ax.plot(xs, ys, "o-", label=estimator)
    xs, ys = by_subset(column="crlb_rot_deg")
    if xs:
        ax.plot(xs, ys, "k--", label="CRLB")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("points used")
    ax.set_ylabel("mean δθ (deg)")
    ax.legend(fontsize=7)
    axes[0].legend(fontsize=6)
    figure.tight_layout()
    return _svg(figure)


def _bias(corner_rows: list[dict], width: int, height: int) -> tuple[str, list[dict]]:
    import matplotlib.pyplot as plt

    detectors = sorted({c["detector"] for c in corner_rows})
    figure, axes = plt.subplots(1, len(detectors), figsize=(5 * len(detectors), 4), squeeze=False)
    table = []
    for ax, detector in zip(axes[0], detectors):
        mine = [c for c in corner_rows if c["detector"] == detector]
        u, v, du, dv = (np.array([c[k] for c in mine]) for k in ("u_true", "v_true", "du", "dv"))
        ax.quiver(u, v, du * BIAS_SCALE, dv * BIAS_SCALE, angles="xy", scale_units="xy", scale=1, width=0.003)
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{detector} (×{BIAS_SCALE})", fontsize=9)
        table.append({"detector": detector, "n": len(mine), "du": f"{np.mean(du):+.4f}", "dv": f"{np.mean(dv):+.4f}",
                      "rms": f"{np.sqrt(np.mean(du**2 + dv**2)):.4f}"})
    figure.tight_layout()
    return _svg(figure), table


def _ambiguity(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        if row.get("estimator") and row["ok"] and row.get("rot_err_deg") is not None and row.get("crlb_rot_deg"):
            groups[(row["detector"], row["estimator"], row["subset"])].append(row)
    table = []
    for (detector, estimator, subset), group in sorted(groups.items()):
        flips = sum(1 for r in group if r["rot_err_deg"] > max(1.0, 20 * r["crlb_rot_deg"]))
        table.append({"detector": detector, "estimator": estimator, "subset": subset, "n": len(group),
                      "flips": flips, "rate": f"{flips / len(group):.1%}"})
    return table


def _thumbnails(rows: list[dict], corner_rows: list[dict], dataset: Path | None) -> tuple[list[dict], str]:
    if dataset is None:
        return [], "Give --dataset DIR (the generated folder) to see thumbnails of the worst items."
    scored = [r for r in rows if r.get("estimator") == "perspective" and r["subset"] == "all" and r["ok"]
              and r.get("rot_err_deg") is not None]
    worst = sorted(scored, key=lambda r: -r["rot_err_deg"])[:WORST]
    thumbs = []
    for row in worst:
        image = cv2.imread(str(dataset / row["image"]), cv2.IMREAD_UNCHANGED) if row.get("image") else None
        truth_path = dataset / f"{row['item']}.json"
        if image is None or not truth_path.exists():
            continue
        truth = np.array(json.loads(truth_path.read_text())["corners"])
        grey = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
        canvas = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        for x, y in truth:
            cv2.circle(canvas, (int(round(x * 4)), int(round(y * 4))), 12, (0, 200, 0), 1, cv2.LINE_AA, shift=2)
        for c in corner_rows:
            if c["item"] == row["item"] and c["detector"] == row["detector"]:
                x, y = c["u_true"] + c["du"], c["v_true"] + c["dv"]
                cv2.circle(canvas, (int(round(x * 4)), int(round(y * 4))), 6, (0, 0, 230), -1, cv2.LINE_AA, shift=2)
        box = np.vstack([truth.min(axis=0) - 20, truth.max(axis=0) + 20]).astype(int)
        x0, y0 = np.maximum(box[0], 0)
        x1, y1 = np.minimum(box[1], [canvas.shape[1], canvas.shape[0]])
        crop = canvas[y0:y1, x0:x1]
        scale = min(1.0, 380 / max(crop.shape[:2]))
        crop = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else crop
        ok, png = cv2.imencode(".png", crop)
        thumbs.append({"item": row["item"], "png": base64.b64encode(png.tobytes()).decode("ascii"),
                       "caption": f"{row['item']} — {row['detector']}: δθ {row['rot_err_deg']:.4f}°"})
    return thumbs, "No readable images for the worst items."


def _paper_table(montecarlo: dict | None) -> dict | None:
    if montecarlo is None:
        return None
    header = ["estimator", "points", "failures", "mean δθ°", "median δθ°", "p95 δθ°", "mean Δt mm", "CRLB°",
              "efficiency", "paper°"]
    rows = [[r["estimator"], r["n_points"], r["failures"], _fmt(r["mean_attitude_error_deg"]),
             _fmt(r["median_attitude_error_deg"]), _fmt(r["p95_attitude_error_deg"]),
             _fmt(r["mean_translation_error_mm"], 3), _fmt(r["crlb_mean_attitude_error_deg"]), _fmt(r["efficiency"], 3),
             "" if r.get("paper_mean_attitude_error_deg") is None else f"{r['paper_mean_attitude_error_deg']:.2f}"]
            for r in montecarlo.get("results", [])]
    scenario = montecarlo.get("scenario", {})
    caption = (f"Monte Carlo, {scenario.get('name', '?')}: {montecarlo.get('trials')} trials, "
               f"σ = {scenario.get('sigma_px')} px, seed {montecarlo.get('seed')}.")
    return {"header": header, "rows": rows, "caption": caption}


def build_report(results_path: Path | str, montecarlo_path: Path | str | None = None,
                 dataset: Path | str | None = None) -> str:
    """The report's HTML text.

    Parameters
    ----------
    results_path : RESULTS.csv or .parquet from ``checkerpose run``
    montecarlo_path : JSON from ``checkerpose montecarlo --json``, optional
    dataset : the generated folder, optional (thumbnails, provenance)
    """
    import matplotlib

    matplotlib.use("Agg")
    matplotlib.rcParams["svg.fonttype"] = "none"  # text stays text (and is escaped by matplotlib)
    matplotlib.rcParams["svg.hashsalt"] = "checkerpose"  # deterministic ids
    results_path = Path(results_path)
    rows = load_results(results_path)
    if not rows:
        raise ValueError(f"expected result rows in {results_path}, found none")
    montecarlo = None
    if montecarlo_path is not None:
        try:
            montecarlo = json.loads(Path(montecarlo_path).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"cannot read the Monte Carlo file {montecarlo_path}: {error}") from error
    dataset = Path(dataset) if dataset is not None else None
    corner_file = corners_path(results_path)
    corner_rows = read_csv(corner_file) if corner_file.exists() else []
    manifest = None
    if dataset is not None and (dataset / "manifest.json").exists():
        manifest = json.loads((dataset / "manifest.json").read_text())
    width = height = None
    if manifest is not None:
        width, height = manifest["config"]["camera"]["width"], manifest["config"]["camera"]["height"]
    elif corner_rows:
        width = max(c["u_true"] for c in corner_rows) * 1.1
        height = max(c["v_true"] for c in corner_rows) * 1.1
    summary_header, summary = _summary(rows)
    bias_svg, bias = _bias(corner_rows, width, height) if corner_rows else ("", [])
    thumbnails, thumbnails_note = _thumbnails(rows, corner_rows, dataset)
    provenance = [("results", results_path.name), ("checkerpose", __version__),
                  ("machine", f"{platform.machine()} {platform.system()}, Python {platform.python_version()}")]
    if manifest is not None:
        provenance += [("dataset", manifest.get("name")), ("config sha256", manifest.get("config_sha256")),
                       ("root seed", manifest.get("seed")), ("items", manifest.get("count"))]
        provenance += [(f"{k} (dataset)", v) for k, v in manifest.get("versions", {}).items()]
    if montecarlo is not None:
        provenance += [("Monte Carlo seed", montecarlo.get("seed")), ("Monte Carlo trials", montecarlo.get("trials"))]
        provenance += [(f"{k} (Monte Carlo)", v) for k, v in montecarlo.get("versions", {}).items()]
    environment = Environment(loader=PackageLoader("checkerpose.eval", "templates"),
                              autoescape=select_autoescape(["html", "j2"], default=True))
    return environment.get_template("report.html.j2").render(
        title=results_path.name,
        n_rows=len(rows),
        n_items=len({r["item"] for r in rows}),
        detectors=sorted({r["detector"] for r in rows}),
        estimators=sorted({r["estimator"] for r in rows if r.get("estimator")}),
        summary_header=summary_header,
        summary=summary,
        figures={"distributions": _distributions(rows), "conditions": _conditions(rows), "bias": bias_svg},
        bias=bias,
        bias_scale=BIAS_SCALE,
        corners_name=corner_file.name,
        ambiguity=_ambiguity(rows),
        thumbnails=thumbnails,
        thumbnails_note=thumbnails_note,
        worst_by="perspective, all corners, largest δθ",
        paper=_paper_table(montecarlo),
        provenance=provenance,
        config=json.dumps(manifest["config"], indent=2) if manifest is not None else "",
    )


def write_report(results_path, out_path, montecarlo_path=None, dataset=None, force: bool = False) -> Path:
    """Build the report and write it atomically to ``out_path``."""
    html = build_report(results_path, montecarlo_path, dataset)
    out_path = Path(out_path)
    with atomic_path(out_path, force) as temporary:
        temporary.write_text(html, encoding="utf-8")
    return out_path
