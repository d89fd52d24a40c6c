"""report.html: the commissioning report a technician reads, one self-contained file (the PNGs embedded).

One page layout for both flows: `heading`, `reasons` and `finish` are the jig's report's too
(calibration/jig/report_html.py adds its formers where this adds the camera session's plots).

Headline first (verdict, error before and after, samples, model id, patch id), then what to do on a FAIL,
the plots (calibration/report_plots.py), the typical samples with their comments, the coverage table and
each gauge's spread. Everything shown is read from report.json; nothing is computed here.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from shapesense.calibration.coverage import ASKED, cell_name

PLOTS = (
    ("errors.png", "Held-out error before and after adapting"),
    ("shapes.png", "Typical held-out shapes"),
    ("point_errors.png", "Error per feature point"),
    ("gauges.png", "Each gauge's readings over the session"),
)
STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 60em; color: #222; }
.verdict { font-size: 1.6em; font-weight: bold; padding: .3em .6em; border-radius: .3em; display: inline-block; }
.PASS { background: #d8f0d0; color: #1b5e20; } .FAIL { background: #fbd5d5; color: #8b1111; }
table { border-collapse: collapse; margin: .5em 0; } td, th { border: 1px solid #ccc; padding: .2em .6em; }
td.n { text-align: right; } .low { background: #fde2c8; } .beyond { background: #e4e4e4; } img { max-width: 100%; }
"""


def _reported(figure: dict | None) -> str:
    """The commissioning's figure: every sample's error when it was not fitted on (commission.reported_figure)."""
    if not figure:
        return "–"
    spread = f" ± {figure['standard_error_mm']:.3f}" if figure.get("standard_error_mm") is not None else ""
    return f"<b>{figure['mean_distance_mm']:.3f}{spread} mm</b> ({html.escape(figure['from'])})"


def _scratch_over_range(report: dict) -> str:
    """What the verdict compared: the from-scratch fits' held-out errors with every level weighted alike."""
    weighted = report.get("from_scratch_over_range_mm")
    if not weighted:
        return ""
    listed = ", ".join(f"{html.escape(k)} {v:.3f} mm" for k, v in weighted.items())
    return f" held out; over the range, as compared: {listed}"


def _range_figure(figure: dict | None) -> str:
    """The held-out error with every level weighted alike, as the card claims the range (range_figure.py)."""
    if not figure:
        return "–"
    spread = f" ± {figure['standard_error_mm']:.3f}" if figure.get("standard_error_mm") is not None else ""
    levels = ", ".join(f"{k} {v:.3f}" for k, v in figure["per_level"].items())
    missing = f"; no held-out sample at {', '.join(figure['missing'])}" if figure.get("missing") else ""
    return (
        f"<b>{figure['mean_distance_mm']:.3f}{spread} mm</b>, every level L1–L5 weighted alike (a session holds"
        f" mostly mild shapes): {html.escape(levels)}{html.escape(missing)}"
    )


def write(report: dict, report_dir: Path) -> Path:
    """Writes report_dir/report.html from the report and the PNGs beside it; returns its path."""
    e = html.escape
    before, tared, after = report["before"], report["before_tared"], report["after"]
    blocks = after.get("by_block") or {}
    spread = f" ± {blocks['standard_error_mm']:.3f}" if blocks.get("blocks", 0) > 1 else ""
    held = (
        f"; held out as {blocks['blocks']} whole stretches of {blocks['block_s']:.1f} s the adaptation never saw"
        " (± one standard error over them)"
        if blocks
        else ""
    )
    served_by = f": {e(str(report['before_model']))}" if report.get("before_model") else ""
    parts = [
        *heading("Commissioning", report),
        "<table>",
        _row(
            "held-out mean error",
            f"{before['mean_distance_mm']:.3f} mm before (what the daemon served{served_by})"
            f" → <b>{after['mean_distance_mm']:.3f}{spread} mm after</b>; {tared['mean_distance_mm']:.3f} mm"
            f" before, tared with this session's rest reading{held}",
        ),
        _row("error when not fitted on", _reported(report.get("reported"))),
        _row(
            "over the range",
            _range_figure(report.get("after_over_range")),
        ),
        _row(
            "PASS limit",
            f"{report['threshold_mm']:g} mm, and better than every from-scratch fit: "
            + ", ".join(f"{e(k)} {v:.3f} mm" for k, v in (report.get("from_scratch_mm") or {}).items())
            + _scratch_over_range(report),
        ),
        _row("samples", f"{report['samples_adapted']} adapted on, {report['samples_held_out']} held out"),
        _row(
            "method",
            f"{e(str(report['method']))}" + (f" ({e(report['selection']['why'])})" if report.get("selection") else ""),
        ),
        _row("model id", e(str(report["model_id"]))),
        _row(
            "samples under 5 mm",
            f"{report['fraction_under_5mm']['before']:.0%} before, {report['fraction_under_5mm']['after']:.0%} after",
        ),
        "</table>",
    ]
    parts += reasons(report)
    for name, title in PLOTS:
        path = report_dir / name
        if path.exists():
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            parts.append(f"<h2>{e(title)}</h2><img alt='{e(title)}' src='data:image/png;base64,{data}'>")
            if name == "shapes.png":
                parts += _typical(report.get("typical", []))
    if report.get("coverage"):
        parts += _coverage(
            report["coverage"],
            report.get("coverage_missing", ""),
            report.get("min_cell_samples"),
            report.get("beyond_range"),
        )
    if report.get("beyond_range"):
        parts.append(f"<p>{e(beyond_range_sentence(report['beyond_range']))}</p>")
    if report.get("gauges"):
        parts.append("<h2>Gauges</h2><table><tr><th>gauge</th><th>1 %</th><th>99 %</th><th>range (counts)</th></tr>")
        parts += [
            f"<tr><td>{g['gauge']}</td><td class=n>{g['p1_counts']}</td><td class=n>{g['p99_counts']}</td>"
            f"<td class=n>{g['range_counts']}</td></tr>"
            for g in report["gauges"]
        ]
        parts.append("</table>")
    return finish(parts, report_dir)


def heading(title: str, report: dict) -> list[str]:
    """The page's head and its verdict headline (every flow's report starts so)."""
    e, patch, verdict = html.escape, str(report["patch_id"]), report["verdict"]
    return [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)} {e(patch)}</title>"
        f"<style>{STYLE}</style></head><body>",
        f"<h1>Patch {e(patch)}: <span class='verdict {e(verdict)}'>verdict {e(verdict)}</span></h1>",
    ]


def reasons(report: dict) -> list[str]:
    """What to do, on a FAIL: the verdict's reasons, each with its next action."""
    if not report["verdict_reasons"]:
        return []
    return [
        "<h2>Why it failed, and what to do</h2><ul>",
        *(f"<li>{html.escape(r)}</li>" for r in report["verdict_reasons"]),
        "</ul>",
    ]


def finish(parts: list[str], report_dir: Path) -> Path:
    """Ends the page and writes report_dir/report.html atomically; returns its path."""
    out = Path(report_dir) / "report.html"
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text("\n".join([*parts, "</body></html>\n"]), encoding="utf-8")
    tmp.replace(out)
    return out


def beyond_range_sentence(cells: list[str]) -> str:
    """What the verdict says of the cells beyond the patch's range (one wording for the report and the line)."""
    return (
        f"Verified for every family and level but {', '.join(cells)}: this patch's gauges read at the ADC's limit"
        " there, so no sample of it could be labelled; the daemon serves such shapes flagged `saturated`."
    )


def _row(name: str, value: str) -> str:
    return f"<tr><th>{html.escape(name)}</th><td>{value}</td></tr>"


def _typical(typical: list[dict]) -> list[str]:
    """One line per typical sample drawn, with its comment."""
    lines = ["<ul>"]
    for t in typical:
        note = f": {html.escape(t['comment'])}" if t.get("comment") else ""
        lines.append(f"<li>sample {t['index']}: {t['before_mm']:.2f} → {t['after_mm']:.2f} mm{note}</li>")
    return lines + ["</ul>"]


def _coverage(
    table: dict[str, list[int]], missing: str, minimum: int | None, beyond: list[str] | None = None
) -> list[str]:
    """The coverage table: samples per family and level; asked-for cells under the minimum marked, and the
    cells beyond the patch's range (its gauges saturated) marked `beyond`."""
    lines = ["<h2>Coverage</h2><table><tr><th>family</th>"]
    lines += [f"<th>L{level}</th>" for level in range(1, 6)] + ["<th>total</th></tr>"]
    for family, counts in table.items():
        if family == "flat":
            continue
        asked = family in ASKED
        outside = [cell_name(family, lv) in (beyond or ()) for lv in range(1, len(counts) + 1)]
        short = [asked and bool(minimum) and n < minimum and not o for n, o in zip(counts, outside, strict=True)]
        low = " class='low'" if any(short) else ""
        cells = "".join(
            f"<td class='n beyond' title='beyond the patch&#39;s range: its gauges saturate'>{n}</td>"
            if o
            else f"<td class='n low'>{n}</td>"
            if s
            else f"<td class=n>{n}</td>"
            for n, s, o in zip(counts, short, outside, strict=True)
        )
        lines.append(
            f"<tr{low}><td>{html.escape(family.replace('_', ' '))}</td>{cells}<td class=n>{sum(counts)}</td></tr>"
        )
    lines.append(f"<tr><td>flat</td><td class=n colspan=6>{sum(table.get('flat', [0]))}</td></tr></table>")
    if missing:
        lines.append(f"<p>{html.escape(missing)}</p>")
    return lines
