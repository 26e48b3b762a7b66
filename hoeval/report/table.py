"""The leaderboard table: one row per scored run or published result, best values, warnings.

A comparison is only fair when every row used the same evaluation conventions (docs/metric-definitions.md#conventions-that-change-a-number),
so each row is checked against a reference: the baseline run when one is given, else, key by
key, the value most runs share. A row that differs (alignment, voxel size, joint convention,
sample count, seed, ...) carries a warning naming what differs.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Sequence

from hoeval.published import PublishedRow
from hoeval.report.columns import STANDARD_COLUMNS, Column
from hoeval.report.runs import ScoredRun

__all__ = ["Cell", "Row", "CONVENTION_KEYS", "run_row", "published_row", "build_table",
           "gt_caveats", "not_comparable_reasons", "test_time_gt_warnings"]

# Conventions that change a number (docs/metric-definitions.md#conventions-that-change-a-number); "n_samples" and "dataset" are compared too.
CONVENTION_KEYS = ("protocol", "align", "joints", "center", "voxel_size_m", "n_points", "seed",
                   "inside_test")
COMPARED_KEYS = ("dataset",) + CONVENTION_KEYS + ("n_samples",)


@dataclass
class Cell:
    """One value of the table: ``value`` (None = not reported), over ``count`` samples."""

    value: float | None
    count: int | None = None
    stat: str = "mean"


@dataclass
class Row:
    """One leaderboard row.

    Attributes
    ----------
    name : str
        Run name or published method.
    kind : str
        ``"run"`` (scored by hoeval) or ``"published"`` (copied from a paper, not re-computed).
    source : str
        The run directory, or the paper and table.
    n_samples : int or None
        Test-set size the row was computed on (``n_gt`` of a run).
    cells : dict of str -> Cell
        Metric name -> value.
    conventions : dict
        ``dataset``, the evaluation conventions and ``n_samples``; None = unknown.
    warnings : list of str
        Conventions that differ from the reference, and other caveats.
    best : set of str
        Metrics whose value is the best of its column.
    note : str
        Free text (published rows: what the paper says about the row).
    source_note : str
        What is known about the conventions of the row's source (published tables).
    caveats : list of str
        What the run's ground truth is, when it is not the real dataset (synthetic data, the
        stand-in hand model), from the ``gt_provenance`` of its summary.
    not_comparable : list of str
        Why a run's numbers cannot be set against the published rows of the table (another
        protocol, another dataset, synthetic or stand-in ground truth); empty: comparable,
        or no published row.
    """

    name: str
    kind: str
    source: str
    n_samples: int | None
    cells: dict[str, Cell]
    conventions: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    best: set[str] = field(default_factory=set)
    note: str = ""
    source_note: str = ""
    caveats: list[str] = field(default_factory=list)
    not_comparable: list[str] = field(default_factory=list)


def run_row(run: ScoredRun, columns: Sequence[Column] = STANDARD_COLUMNS) -> Row:
    """Build the row of a scored run from its summary.json (values are not re-computed)."""
    cells = {}
    for col in columns:
        entry = run.metric(col.metric)
        if entry is None:
            cells[col.metric] = Cell(None, None, col.stat)
            continue
        value = entry.get(col.stat)
        value = None if value is None or not math.isfinite(float(value)) else float(value)
        count = entry.get("count")
        cells[col.metric] = Cell(value, None if count is None else int(count), col.stat)
    conv = {"dataset": run.summary.get("dataset")}
    conv.update({k: run.conventions.get(k) for k in CONVENTION_KEYS})
    conv["n_samples"] = run.n_gt
    counts = run.summary.get("status_counts")
    if isinstance(counts, dict):
        note = "status: " + ", ".join(f"{v} {k}" for k, v in counts.items())
    else:
        n_bad = len(run.summary.get("failures", {}) or {})
        note = f"{n_bad} sample(s) with problems (failures in summary.json)" if n_bad else ""
    conv["protocol"] = run.conventions.get("protocol")  # None: not recorded, shown as unknown
    return Row(run.name, "run", str(run.run_dir), run.n_gt, cells, conv, note=note,
               caveats=gt_caveats(run.summary), warnings=test_time_gt_warnings(run.summary))


def test_time_gt_warnings(summary: dict[str, Any]) -> list[str]:
    """The ground truth a run's predictor read at test time (``prediction.ground_truth_at_test``
    of its summary, e.g. ``hogsdf predict --recon-center gt-wrist``), as one warning."""
    record = summary.get("prediction")
    used = record.get("ground_truth_at_test") if isinstance(record, dict) else None
    if not isinstance(used, list) or not used:
        return []
    return ["used ground truth at test time: " + "; ".join(str(u) for u in used)]


def gt_caveats(summary: dict[str, Any]) -> list[str]:
    """What a run's ground truth is when not the real dataset (``gt_provenance``)."""
    prov = summary.get("gt_provenance")
    prov = prov if isinstance(prov, dict) else {}
    out = []
    if prov.get("synthetic"):
        out.append("synthetic ground truth (hoprep synth)")
    if prov.get("hand_model") == "stand-in":
        out.append("ground-truth hands made with the stand-in hand model, not MANO")
    return out


def not_comparable_reasons(row: Row, published: Sequence[Row]) -> list[str]:
    """Why a run row cannot be set against the published rows (empty: it can, or none)."""
    if row.kind != "run" or not published:
        return []
    out = []
    protocols = sorted({str(p.conventions.get("protocol")) for p in published
                        if p.conventions.get("protocol") is not None})
    mine = row.conventions.get("protocol")
    if protocols and mine not in protocols:
        out.append(f"protocol {mine or 'unknown'} (published rows: {', '.join(protocols)})")
    datasets = sorted({str(p.conventions.get("dataset")) for p in published})
    if row.conventions.get("dataset") not in datasets:
        out.append(f"dataset {row.conventions.get('dataset') or 'unknown'} (published rows: "
                   f"{', '.join(datasets)})")
    return out + row.caveats


def published_row(pub: PublishedRow, columns: Sequence[Column] = STANDARD_COLUMNS) -> Row:
    """Build the row of a published result; statistics the paper did not use are flagged."""
    cells = {}
    warnings = []
    for col in columns:
        value = pub.values.get(col.metric)
        stat = pub.statistics.get(col.metric, col.stat)
        cells[col.metric] = Cell(value, pub.n_samples if value is not None else None, stat)
        if value is not None and stat != col.stat:
            warnings.append(f"{col.label} is a {stat}, the column a {col.stat}")
    conv = {"dataset": pub.dataset, **{k: pub.conventions.get(k) for k in CONVENTION_KEYS},
            "n_samples": pub.n_samples}
    return Row(pub.method, "published", pub.source, pub.n_samples, cells, conv,
               warnings, note=pub.note, source_note=pub.conventions_note)


def build_table(runs: Sequence[ScoredRun], published: Sequence[PublishedRow] = (),
                baseline: ScoredRun | None = None,
                columns: Sequence[Column] = STANDARD_COLUMNS) -> tuple[list[Row], dict[str, Any]]:
    """Build all rows (published first, as in the papers), mark bests, add warnings.

    Parameters
    ----------
    runs : sequence of ScoredRun
        The scored runs, in display order (the baseline among them).
    published : sequence of PublishedRow
        Published rows to show, marked as published.
    baseline : ScoredRun, optional
        The run whose conventions are the reference; default: the majority of runs.
    columns : sequence of Column

    Returns
    -------
    rows : list of Row
    reference : dict
        The reference conventions the rows were checked against.
    """
    run_rows = [run_row(r, columns) for r in runs]
    rows = [published_row(p, columns) for p in published] + run_rows
    if baseline is not None:
        reference = dict(run_rows[[r is baseline for r in runs].index(True)].conventions)
    else:
        reference = reference_conventions([r.conventions for r in run_rows])
    pub = [r for r in rows if r.kind == "published"]
    for row in rows:
        row.warnings[:0] = convention_warnings(row.conventions, reference)
        row.not_comparable = not_comparable_reasons(row, pub)
    mark_best(rows, columns)
    return rows, reference


def reference_conventions(conventions: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per key, the known value most rows share (ties: the earliest row's)."""
    reference = {}
    for key in COMPARED_KEYS:
        known = [c.get(key) for c in conventions if c.get(key) is not None]
        counts = Counter(_canon(v) for v in known)
        top = max(counts.values(), default=0)
        reference[key] = next((v for v in known if counts[_canon(v)] == top), None)
    return reference


#: How a warning names each compared key (units named where a value has one).
KEY_LABELS = {"dataset": "dataset", "protocol": "protocol", "align": "alignment",
              "joints": "joint error", "center": "object centre frame",
              "voxel_size_m": "voxel size [m]", "n_points": "surface points per mesh",
              "seed": "scoring seed", "inside_test": "inside test", "n_samples": "test samples"}
#: Values that read better in words.
_VALUE_WORDS = {"unseeded": "not fixed (new random points each evaluation)"}


def convention_warnings(conv: dict[str, Any], reference: dict[str, Any]) -> list[str]:
    """One message per key whose known value differs from the known reference value.

    >>> convention_warnings({"seed": "unseeded", "n_samples": 6285}, {"seed": 0, "n_samples": 12})
    ['scoring seed: not fixed (new random points each evaluation); reference: 0', 'test samples: 6285; reference: 12']
    """
    out = []
    for key in COMPARED_KEYS:
        mine, ref = conv.get(key), reference.get(key)
        if mine is None or ref is None or _canon(mine) == _canon(ref):
            continue
        out.append(f"{KEY_LABELS[key]}: {_VALUE_WORDS.get(mine, mine)}; "
                   f"reference: {_VALUE_WORDS.get(ref, ref)}")
    return out


def _canon(value: Any) -> Any:
    """Comparable form: numbers rounded to 12 significant digits, the rest as strings."""
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, (int, float)):
        return float(f"{float(value):.12g}")
    return str(value)


def mark_best(rows: Sequence[Row], columns: Sequence[Column]) -> None:
    """Mark, per column, the rows holding the best value (ties all marked).

    A column with fewer than two reported values marks nothing: "best of one" says nothing.
    """
    for col in columns:
        vals = [(row, row.cells[col.metric].value) for row in rows
                if row.cells[col.metric].value is not None]
        if len(vals) < 2:
            continue
        best = max(v for _, v in vals) if col.higher_is_better else min(v for _, v in vals)
        for row, v in vals:
            if math.isclose(v, best, rel_tol=1e-12, abs_tol=1e-15):
                row.best.add(col.metric)
