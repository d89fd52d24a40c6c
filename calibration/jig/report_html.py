"""report.html of a jig session: the verdict, what to do on a FAIL, each former's error and the rejected presses.

Everything shown is read from the jig flow's report.json (calibration/jig/commission.py `verify`).
"""

from __future__ import annotations

import html
from pathlib import Path

from shapesense.calibration import report_html
from shapesense.calibration.jig.formers import Jig


def write(report: dict, report_dir: Path, jig: Jig) -> Path:
    """Writes report_dir/report.html; returns its path."""
    e = html.escape
    after, before = report["after"], report["before"]
    left_out = report["selection"]["left_out_mm"]
    kinds = report["after_by_kind"]
    parts = [
        *report_html.heading("Jig commissioning", report),
        "<p>Camera-free commissioning on the printed jig (calibration/JIG.md). Errors are mean point distances"
        " to each former's shape; the adapted model's are measured with that former left out of the fit.</p>",
        "<table>",
        f"<tr><th>left-out error</th><td><b>{after['mean_distance_mm']:.3f} mm</b> on the formers' shapes,"
        f" cylinders of {jig.radii_mm()}: shapes beyond them (tighter bends, twists, corners) are not measured by"
        f" the jig ({e(report['method'])}, {e(report['selection']['why'])})</td></tr>",
        "<tr><th>by kind</th><td>"
        + "; ".join(
            f"{kinds[k]:.3f} mm on {label}"
            for k, label in (
                ("bends", e(report["bends_range"])),
                ("edges", "the edge bends (a band from beside the centre)"),
            )
            if k in kinds
        )
        + "</td></tr>",
        f"<tr><th>PASS limit</th><td>{report['threshold_mm']:g} mm, and better than a from-scratch ridge on the"
        f" presses ({report['from_scratch_mm']['ridge']:.3f} mm)</td></tr>",
        f"<tr><th>presses</th><td>{report['presses']} accepted, {len(report['rejected'])} rejected</td></tr>",
        f"<tr><th>model id</th><td>{e(str(report['model_id']))}</td></tr>",
        "</table>",
    ]
    parts += report_html.reasons(report)
    parts.append("<h2>Each former</h2><table><tr><th>former</th><th>base, tared (mm)</th>")
    parts.append("".join(f"<th>{e(c)}, left out (mm)</th>" for c in left_out) + "</tr>")
    for former_id in sorted(after["per_former"], key=int):
        name = jig.former(int(former_id)).name
        cells = "".join(
            f"<td class='n'>{v['per_former'].get(former_id, float('nan')):.3f}</td>" for v in left_out.values()
        )
        base = before["per_former"][former_id]
        parts.append(f"<tr><td>{int(former_id)}: {e(name)}</td><td class='n'>{base:.3f}</td>{cells}</tr>")
    parts.append("</table>")
    if report["rejected"]:
        parts.append("<h2>Rejected presses</h2><table><tr><th>former</th><th>why</th></tr>")
        parts += [f"<tr><td>{r['former_id']}</td><td>{e(r['reason'])}</td></tr>" for r in report["rejected"]]
        parts.append("</table>")
    return report_html.finish(parts, report_dir)
