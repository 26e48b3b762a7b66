"""The leaderboard as data: a JSON-ready record, a Markdown table, a CSV file.

Formatting only: every number comes from :mod:`hoeval.report.table` and
:mod:`hoeval.report.significance`. Values keep the unit of their metric's name.
"""

from __future__ import annotations

import csv
import html
import io
import unicodedata
from typing import Any, Sequence

from hoeval.report.columns import Column, format_value
from hoeval.report.table import Row

__all__ = ["row_record", "columns_record", "to_markdown", "to_csv", "cell_text", "data_caveats",
           "NOT_COMPARABLE"]


def columns_record(columns: Sequence[Column]) -> list[dict[str, Any]]:
    """The columns as JSON: metric, label, unit, statistic, direction, header."""
    return [{"metric": c.metric, "label": c.label, "unit": c.unit, "stat": c.stat,
             "higher_is_better": c.higher_is_better, "header": c.header} for c in columns]


def row_record(row: Row) -> dict[str, Any]:
    """One row as JSON (``values``: metric -> value, count, stat, best)."""
    return {"name": row.name, "kind": row.kind, "source": row.source,
            "published": row.kind == "published", "n_samples": row.n_samples,
            "values": {m: {"value": c.value, "count": c.count, "stat": c.stat,
                           "best": m in row.best} for m, c in row.cells.items()},
            "conventions": row.conventions, "warnings": list(row.warnings), "note": row.note,
            "source_note": row.source_note, "comparable": not row.not_comparable,
            "not_comparable": list(row.not_comparable), "gt_caveats": list(row.caveats)}


def cell_text(row: Row, col: Column) -> str:
    """A cell as text: the value, and ``(n=...)`` when fewer samples than the row's count."""
    cell = row.cells[col.metric]
    text = format_value(cell.value, col.digits)
    if (cell.value is not None and cell.count is not None and row.n_samples is not None
            and cell.count != row.n_samples):
        text += f" (n={cell.count})"
    return text


NOT_COMPARABLE = "NOT COMPARABLE to the published rows"


def _kind_label(row: Row) -> str:
    protocol = row.conventions.get("protocol")
    label = f"published, {row.source}" if row.kind == "published" else "run"
    if protocol is not None:
        label += f", protocol {protocol}"
    return f"{label}, {NOT_COMPARABLE}" if row.not_comparable else label


def data_caveats(rows: Sequence[Row]) -> list[str]:
    """The ground-truth caveats of the run rows, each once, in row order."""
    return list(dict.fromkeys(c for r in rows if r.kind == "run" for c in r.caveats))


def to_markdown(rows: Sequence[Row], columns: Sequence[Column], title: str = "Leaderboard") -> str:
    """A GitHub-flavoured Markdown table; best values in bold, warnings as numbered notes."""
    header = ["Method", "Kind", "n"] + [c.html_header for c in columns] + ["Warnings"]
    lines = [f"# {_md(title)}", "",
             "Arrows give the better direction; CD is the median over samples, all else the mean. "
             "**Bold**: best of the column. Published rows are copied from the paper, not re-computed.",
             ""]
    caveats = data_caveats(rows)
    if caveats:
        lines += [f"**Scored on {'; '.join(caveats)}: these numbers measure the pipeline, "
                  "not a method on the real benchmark.**", ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    # One number per distinct warning: published rows share most of theirs.
    numbers = {w: k + 1 for k, w in enumerate(dict.fromkeys(w for r in rows for w in r.warnings))}
    for row in rows:
        cells = []
        for col in columns:
            text = cell_text(row, col)
            cells.append(f"**{text}**" if col.metric in row.best else text)
        marks = " ".join(f"⚠{numbers[w]}" for w in row.warnings)
        n = "-" if row.n_samples is None else str(row.n_samples)
        lines.append("| " + " | ".join([_md(row.name), _md(_kind_label(row)), n] + cells
                                       + [marks]) + " |")
    if numbers:
        lines += ["", "Warnings (conventions that differ from the reference, other caveats):", ""]
        lines += [f"{k}. {_md(w)}" for w, k in numbers.items()]
    apart = [r for r in rows if r.not_comparable]
    if apart:
        lines += ["", "Not comparable to the published rows:", ""]
        lines += [f"- {_md(r.name)}: {_md('; '.join(r.not_comparable))}" for r in apart]
    notes = [f"- {_md(r.name)}: {_md(r.note)}" for r in rows if r.note]
    notes += [f"- {_md(src)}: {_md(note)}" for src, note in
              dict.fromkeys((r.source, r.source_note) for r in rows if r.source_note)]
    if notes:
        lines += ["", "Notes:", ""] + notes
    return "\n".join(lines) + "\n"


def _one_line(text: str) -> str:
    """``text`` with line breaks and other control characters as spaces."""
    return "".join(" " if unicodedata.category(c) == "Cc" else c for c in str(text))


def _md(text: str) -> str:
    """Text for a Markdown table cell or note: one line, HTML escaped (as the page does), and
    no ``|`` that would end the cell."""
    return html.escape(_one_line(text), quote=False).replace("|", "\\|")


def _csv_text(text: Any) -> str:
    """A text field of the CSV: one line, and no leading ``= + - @`` that a spreadsheet would
    run as a formula (such a field gets a leading ``'``)."""
    text = _one_line("" if text is None else text)
    return "'" + text if text[:1] in ("=", "+", "-", "@") else text


def to_csv(rows: Sequence[Row], columns: Sequence[Column]) -> str:
    """CSV text: one line per row, value and sample count per column, headers with units."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["method", "kind", "source", "n_samples"] + [c.header for c in columns]
                    + [f"{c.label} count" for c in columns]
                    + ["best", "warnings", "note", "protocol", "comparable", "not_comparable"])
    for row in rows:
        values = ["" if row.cells[c.metric].value is None else repr(row.cells[c.metric].value)
                  for c in columns]
        counts = ["" if row.cells[c.metric].count is None else str(row.cells[c.metric].count)
                  for c in columns]
        best = ";".join(c.label for c in columns if c.metric in row.best)
        writer.writerow([_csv_text(row.name), row.kind, _csv_text(row.source),
                         "" if row.n_samples is None else row.n_samples]
                        + values + counts + [best, _csv_text("; ".join(row.warnings)),
                                             _csv_text(row.note),
                                             row.conventions.get("protocol") or "",
                                             "no" if row.not_comparable else "yes",
                                             _csv_text("; ".join(row.not_comparable))])
    return buf.getvalue()
