"""The self-contained HTML page: inline CSS, images as base64 data URIs, no network at all.

The only script is a few inline lines that record, on the ``<html>`` element, how many images
decoded (``data-images-decoded="k/n"``), so that a headless browser test can check them.
"""

from __future__ import annotations

import base64
from html import escape
from typing import Any, Sequence

from hoeval.report.columns import Column
from hoeval.report.table import Row
from hoeval.report.writers import NOT_COMPARABLE, cell_text, data_caveats

__all__ = ["render_page", "data_uri"]

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:24px;color:#1d2430;max-width:1500px}
h1{font-size:22px;margin-bottom:4px}
h2{font-size:17px;margin-top:28px;border-bottom:1px solid #dde}
p.meta,p.note,ul.note{color:#556;font-size:13px} h3{font-size:14px;margin:16px 0 4px}
table{border-collapse:collapse;font-size:13px;margin:8px 0}
th,td{border:1px solid #ccd;padding:4px 7px;text-align:right;white-space:nowrap}
th{background:#eef1f6} td.name,th.name{text-align:left}
tr.published td{background:#f6f6f0;color:#444} tr.published td.name{font-style:italic}
table td.best{font-weight:700;background:#dff3df}
th span.unit{font-weight:400;font-size:11px;color:#445} tr.warn td.name::before{content:'\\26A0  ';color:#c60}
span.badge{font-size:11px;border-radius:3px;padding:1px 4px;margin-left:6px;background:#ddd;font-style:normal}
span.badge.pub{background:#e7dcc0} span.badge.nc{background:#f4c7c3;color:#7a1010;font-weight:600}
p.caveat{background:#fff3cd;border:1px solid #e0c36a;padding:6px 10px;font-size:14px} td.better{color:#17702a;font-weight:600} td.worse{color:#b3261e;font-weight:600}
ul.warnings{font-size:13px;color:#8a4b00} img{max-width:100%;border:1px solid #eee}
figure{margin:10px 0} figcaption{font-size:12px;color:#556}
"""

_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.documentElement.setAttribute('data-images-decoded', ok + '/' + imgs.length);
});
"""


def data_uri(png: bytes) -> str:
    """A ``data:image/png;base64,...`` URI of PNG bytes."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _table(rows: Sequence[Row], columns: Sequence[Column]) -> str:
    arrow = {True: "↑", False: "↓"}
    caveats = data_caveats(rows)
    head = "".join(f'<th title="{escape(c.header)}">{escape(c.label)}<br><span class="unit">'
                   f'[{escape(c.display_unit)}] {arrow[c.higher_is_better]}</span></th>' for c in columns)
    out = ['<table id="leaderboard"><thead><tr><th class="name">Method</th><th>n</th>',
           head, "</tr></thead><tbody>"]
    for row in rows:
        classes = [row.kind] + (["warn"] if row.warnings else [])
        badge = (f'<span class="badge pub" title="{escape(row.source)}">published</span>'
                 if row.kind == "published" else '<span class="badge">run</span>')
        if row.not_comparable:
            badge += (f'<span class="badge nc" title="{escape("; ".join(row.not_comparable))}">'
                      "not comparable</span>")
        elif row.kind == "published" and caveats:
            badge += (f'<span class="badge nc" title="{escape("; ".join(caveats))}">'
                      "other data than the runs</span>")
        tip = escape("; ".join(row.warnings) or row.source)
        out.append(f'<tr class="{" ".join(classes)}" data-name="{escape(row.name)}" data-kind="{row.kind}">'
                   f'<td class="name" title="{tip}">{escape(row.name)}{badge}</td>'
                   f'<td>{"-" if row.n_samples is None else row.n_samples}</td>')
        for col in columns:
            best = col.metric in row.best
            out.append(f'<td class="{"best" if best else ""}" data-metric="{col.metric}">'
                       f"{escape(cell_text(row, col))}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _warnings(rows: Sequence[Row]) -> str:
    """Warnings grouped by text (published rows share most of theirs), then source notes."""
    groups: dict[str, list[str]] = {}
    for row in rows:
        for w in row.warnings:
            groups.setdefault(w, []).append(row.name)
    items = [f"<li>{escape(w)}: <b>{escape(', '.join(names))}</b></li>" for w, names in groups.items()]
    notes = [f"<li><b>{escape(r.name)}</b>: {escape(NOT_COMPARABLE)}: "
             f"{escape('; '.join(r.not_comparable))}</li>" for r in rows if r.not_comparable]
    notes += [f"<li><b>{escape(r.name)}</b>: {escape(r.note)}</li>" for r in rows if r.note]
    sources = dict.fromkeys((r.source, r.source_note) for r in rows if r.kind == "published")
    notes += [f"<li>{escape(src)}: {escape(note)}</li>" for src, note in sources if note]
    html = ""
    if items:
        html += '<h3>Warnings</h3><ul class="warnings" id="warnings">' + "".join(items) + "</ul>"
    if notes:
        html += '<h3>Notes</h3><ul class="note">' + "".join(notes) + "</ul>"
    return html


def _conventions(reference: dict[str, Any]) -> str:
    cells = "".join(f"<tr><td class='name'>{escape(k)}</td><td>{escape(str(v))}</td></tr>"
                    for k, v in reference.items())
    return f'<table id="conventions"><tbody>{cells}</tbody></table>'


def _significance(comparisons: Sequence[dict[str, Any]], columns: Sequence[Column]) -> str:
    if not comparisons:
        return "<p class='note'>No two runs share sample ids: no paired comparison.</p>"
    out = []
    labels = {c.metric: c for c in columns}
    for comp in comparisons:
        out.append(f"<h3>{escape(comp['run'])} vs {escape(comp['baseline'])} "
                   f"({comp['n_common']} common samples)</h3>")
        out.append('<table class="significance"><thead><tr><th class="name">metric</th>'
                   "<th>difference (run - baseline)</th><th>95% CI</th><th>pairs</th>"
                   "<th class='name'>verdict</th></tr></thead><tbody>")
        for metric, res in comp["metrics"].items():
            col = labels[metric]
            diff = "-" if res["diff"] is None else f"{res['diff']:+.4g}"
            ci = "-" if res["ci"] is None else f"[{res['ci'][0]:+.4g}, {res['ci'][1]:+.4g}]"
            verdict = res["verdict"]
            cls = verdict if verdict in ("better", "worse") else ""
            out.append(f"<tr><td class='name'>{escape(col.html_header)} ({res['stat']})</td>"
                       f"<td>{diff}</td><td>{ci}</td><td>{res['n_pairs']}</td>"
                       f"<td class='name {cls}'>{escape(verdict)}</td></tr>")
        out.append("</tbody></table>")
    return "".join(out)


def _figure(png: bytes | None, alt: str, caption: str, missing: str) -> str:
    if png is None:
        return f"<p class='note'>{escape(missing)}</p>"
    return (f'<figure><img alt="{escape(alt)}" src="{data_uri(png)}">'
            f"<figcaption>{escape(caption)}</figcaption></figure>")


def _missing_meshes(name: str, info: dict[str, Any]) -> str:
    """The gallery's samples with a mesh that could not be read, one list item each."""
    items = [f"<li>{escape(str(s.get('rank')))} {escape(str(s.get('id')))}: "
             f"{escape(', '.join(s['missing']))}</li>"
             for s in info.get("samples", []) if s.get("missing")]
    if not items:
        return ""
    return (f"<p class='note'>{escape(name)}: meshes not found or not readable "
            f"(drawn without them):</p><ul class='missing'>{''.join(items)}</ul>")


def render_page(title: str, rows: Sequence[Row], columns: Sequence[Column], reference: dict[str, Any],
                comparisons: Sequence[dict[str, Any]], figures: dict[str, Any], meta: str) -> str:
    """The whole page as one HTML string.

    Parameters
    ----------
    title : str
    rows, columns : the table (see :func:`hoeval.report.table.build_table`)
    reference : dict
        Reference conventions the rows were checked against.
    comparisons : sequence of dict
        Results of :func:`hoeval.report.significance.compare_runs`.
    figures : dict
        ``distributions`` and ``fscore_curve``: PNG bytes or None; ``galleries``: list of
        ``(run name, png or None, info)``.
    meta : str
        One line under the title (tool version, bootstrap settings).
    """
    caveats = data_caveats(rows)
    banner = (f'<p class="caveat" id="data-caveat">Scored on {escape("; ".join(caveats))}: these '
              "numbers measure the pipeline, not a method on the real benchmark, and are not "
              "comparable to published rows.</p>" if caveats else "")
    n_runs = sum(r.kind == "run" for r in rows)
    significance = (["<h2>Paired bootstrap: differences beyond sampling noise</h2>",
                     _significance(comparisons, columns)] if n_runs >= 2 else [])
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{escape(title)}</title>",
             f"<style>{_CSS}</style></head><body><h1>{escape(title)}</h1>{banner}"
             f"<p class='meta'>{escape(meta)}</p>",
             "<h2>Leaderboard</h2><p class='note'>Arrows give the better direction; CD is the median "
             "over samples, every other column the mean; bold green = best of the column; (n=...) = "
             "computed on fewer samples than the row's n. Published rows are copied from their paper, "
             "not re-computed.</p>", _table(rows, columns), _warnings(rows),
             "<h2>Reference conventions</h2>", _conventions(reference), *significance,
             "<h2>Per-sample distributions</h2>",
             _figure(figures.get("distributions"), "distributions", "Box plots per metric and run; "
                     "n = samples with a value.", "No run has per-sample values (per_sample.csv)."),
             "<h2>F-score curves</h2>",
             _figure(figures.get("fscore_curve"), "fscore curve", "Mean F-score over thresholds.",
                     "Skipped: no run's summary.json has 'fscore_curve'."),
             "<h2>Best and worst samples</h2>"]
    for name, png, info in figures.get("galleries", []):
        parts.append(_figure(png, f"gallery {name}", f"{name}: ranked by {info.get('metric')}; "
                             "prediction above, ground truth below (camera view, orthographic).",
                             f"{name}: gallery skipped ({info.get('reason')})."))
        parts.append(_missing_meshes(name, info))
    parts.append(f"<script>{_SCRIPT}</script></body></html>")
    return "".join(parts)
