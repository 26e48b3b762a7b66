"""``hoeval score``: score a prediction directory against a ground-truth export.

For every GT id: load both sides (:mod:`hoeval.io`), compute the selected metric families
(:mod:`hoeval.metrics`) on a :class:`~hoeval.metrics.sample.SampleContext`, and record a
status (``ok`` or the reasons a metric is NaN). Samples run through :func:`hoprep.runner.run_tasks`
(process pool, progress bar); each sample's random streams derive from (seed, id), so the
numbers do not depend on the number of workers.

Outputs (written atomically): ``per_sample.csv`` (one row per GT id) and ``summary.json``
(docs/architecture.md, extended with ``families``, ``status_counts``, ``unknown_ids``,
timings and ``per_sample_sha256``, the hash of the CSV written with it).
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoeval import __version__
from hoeval.io import (GtIndex, Sample, load_gt_sample, load_prediction, prediction_ids,
                       read_gt_index, read_json)
from hoeval.metrics import Conventions, metric_specs, select
from hoeval.metrics.conventions import DEFAULT_PROTOCOL, for_protocol
from hoeval.metrics.aggregate import summarize
from hoeval.metrics.sample import SampleContext
from hoeval.metrics.surface import FSCORE_CURVE_MM
from hoprep.errors import HoprepError, InputError
from hoprep.geometry import announce_compilation, one_thread
from hoprep.io import check_writable, json_text, remove_stale_temps, write_files_atomic
from hoprep.runner import Outcome, run_tasks, stage

__all__ = ["score_sample", "ScoreTask", "ScoreResult", "score", "format_table", "status_line",
           "not_predicted"]

# The prediction items of hoeval.io.load_prediction, and which of them each family reads.
PRED_ITEMS = ("hand_mesh", "obj_mesh", "joints", "center", "corners")
_FAMILY_INPUTS = {"hand_joints": ("joints",), "contact": ("hand_mesh", "obj_mesh")}

# Metrics whose benchmark tables report the median (docs/metric-definitions.md#chamfer-distance): they also get the
# bootstrap interval of the median.
MEDIAN_HEADLINE = ("cd_hand_cm2", "cd_obj_cm2")


def _input_reasons(gt: Sample, pred: Sample) -> list[str]:
    return ([f"gt {item}: {why}" for item, why in gt.problems.items()]
            + [f"pred {item}: {why}" for item, why in pred.problems.items()])


def score_sample(id: str, gt: Sample, pred: Sample, conventions: Conventions,
                 families=None, timings: dict | None = None,
                 curves: dict | None = None) -> tuple[dict[str, float], str]:
    """Every selected metric of one sample, and its status.

    Parameters
    ----------
    id : str
    gt, pred : hoeval.io.Sample
        The loaded ground truth and prediction (``None`` items and their problems allowed).
    conventions : Conventions
    families : list of Family or None
        The families to compute (:func:`hoeval.metrics.select`); None: all.
    timings : dict or None
        When given, seconds per family are added to it (shared steps such as sampling and
        the ICP count towards the first family that needs them, ``surface`` by default).
    curves : dict or None
        When given, receives the per-part F-score curves (``{"hand": (40,) float64}``, at
        :data:`hoeval.metrics.surface.FSCORE_CURVE_MM`) of the parts the surface family
        scored.

    Returns
    -------
    values : dict of str to float
        One value per metric of the selected families, NaN where not computable.
    status : str
        ``ok``, or the reasons (``;``-separated): unavailable inputs first, then metrics
        that failed on available inputs.
    """
    families = families if families is not None else select(None)
    ctx = SampleContext(id, gt, pred, conventions)
    values: dict[str, float] = {}
    with one_thread():
        for family in families:
            with stage(timings if timings is not None else {}, family.name):
                values.update(family.evaluate(ctx))
    if curves is not None:
        curves.update(ctx.curves)
    reasons = list(dict.fromkeys(_input_reasons(gt, pred) + ctx.reasons))
    return values, "ok" if not reasons else "; ".join(reasons)


@dataclass
class ScoreTask:
    """One sample's scoring as a :mod:`hoprep.runner` task (picklable)."""

    gt_index: GtIndex
    pred_dir: Path
    conventions: Conventions
    family_names: tuple[str, ...]

    def __call__(self, id: str) -> Outcome:
        timings: dict[str, float] = {}
        curves: dict = {}
        cpu0 = time.process_time()
        with stage(timings, "load"):
            gt = load_gt_sample(self.gt_index, id)
            pred = load_prediction(self.pred_dir, id)
        values, status = score_sample(id, gt, pred, self.conventions, select(self.family_names),
                                      timings, curves)
        info = {"values": values, "status": status,
                "pred_missing": [i for i in PRED_ITEMS if pred.problems.get(i) == "missing"],
                "fscore_curve": {part: c.tolist() for part, c in curves.items()}}
        # The process's CPU seconds for the sample (all its threads): below the wall time
        # when the cores are shared with other work.
        timings["cpu"] = time.process_time() - cpu0
        return Outcome(id=id, info=info, timings=timings)

    def outputs(self, id: str) -> list[Path]:
        return []  # nothing per sample: the rows are collected and written once


@dataclass
class ScoreResult:
    """What a run produced: the rows (in GT id order), the summary dict, the output paths."""

    rows: list[dict] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    csv_path: Path | None = None
    summary_path: Path | None = None


def not_predicted(outcomes) -> list[str]:
    """The prediction items that no sample of the run has (the method does not predict them).

    A method without ``corners`` in any ``obj_pose`` file, or without a ``hand_pose/``
    directory, is not wrong on every sample: those items are "not predicted" for the whole
    run. An item that some samples have and others lack stays a problem of those others.
    """
    done = [o for o in outcomes if o.status != "failed"]
    if not done:
        return []
    return [i for i in PRED_ITEMS if all(i in o.info.get("pred_missing", ()) for o in done)]


def _without_not_predicted(status: str, items: list[str]) -> str:
    """``status`` less the "pred ITEM: missing" reasons of not-predicted items."""
    drop = {f"pred {i}: missing" for i in items}
    kept = [r for r in status.split("; ") if r not in drop]
    return "; ".join(kept) if kept else "ok"


def _rows(outcomes, names: list[str], absent: list[str] = ()) -> list[dict]:
    rows = []
    for out in outcomes:
        if out.status == "failed":  # a bug or an unexpected exception: record, go on
            values, status = {}, f"error: {out.error}"
        else:
            values = out.info["values"]
            status = _without_not_predicted(out.info["status"], list(absent))
        rows.append({"id": out.id, **{n: values.get(n, math.nan) for n in names},
                     "status": status})
    return rows


def _metric_inputs(family: str, metric: str) -> tuple[str, ...]:
    """The prediction items a metric reads."""
    if family in _FAMILY_INPUTS:
        return _FAMILY_INPUTS[family]
    if family == "object_pose":
        return ("corners",) if "corners" in metric else ("center",)
    return ("hand_mesh",) if "hand" in metric else ("obj_mesh",)


def _curve_summary(outcomes) -> dict:
    """Mean F-score curve per part over the samples that have one (the report's plot)."""
    per_part: dict[str, list] = {}
    for out in outcomes:
        if out.status != "failed":
            for part, curve in out.info.get("fscore_curve", {}).items():
                per_part.setdefault(part, []).append(curve)
    return {part: {"thresholds_mm": list(FSCORE_CURVE_MM),
                   "mean": np.mean(np.asarray(c, dtype=np.float64), axis=0).tolist(),
                   "count": len(c)}
            for part, c in per_part.items()}


def _csv_text(rows: list[dict], names: list[str]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["id", *names, "status"])
    for row in rows:
        # repr() of a float round-trips exactly: the CSV holds the computed bits.
        writer.writerow([row["id"], *(repr(float(row[n])) for n in names), row["status"]])
    return buf.getvalue()


def _summary(index: GtIndex, pred_dir: Path, rows: list[dict], families, conv: Conventions,
             unknown: list[str], run, absent: list[str] = ()) -> dict:
    specs = metric_specs()
    metrics = {}
    for fam in families:
        for spec in fam.metrics:
            values = np.array([r[spec.name] for r in rows], dtype=np.float64)
            rec = summarize(values, conv.seed, spec.name, median_ci=spec.name in MEDIAN_HEADLINE)
            if spec.name == "contact_ratio_pct":
                # docs/metric-definitions.md#contact-and-intersection: samples missing a mesh count as "no contact".
                rec["mean_missing_as_no_contact"] = (
                    float(np.nan_to_num(values, nan=0.0).mean()) if len(values) else None)
            metrics[spec.name] = {**rec, "unit": specs[spec.name].unit,
                                  "higher_is_better": spec.higher_is_better,
                                  "not_predicted": any(i in absent for i in
                                                       _metric_inputs(fam.name, spec.name))}
    failures = {r["id"]: r["status"] for r in rows if r["status"] != "ok"}
    n_not_ok = len(failures)
    failures.update({i: "id not in the ground truth (prediction ignored)" for i in unknown})
    n_error = sum(r["status"].startswith("error:") for r in rows)
    return {
        "tool": "hoeval", "version": __version__, "run_name": pred_dir.name,
        "pred_dir": str(pred_dir), "gt_dir": str(index.root), "dataset": index.dataset,
        "split": index.split, "n_gt": len(index.ids),
        "protocol": conv.protocol, "gt_provenance": gt_provenance(index.root),
        "prediction": _prediction_record(pred_dir),
        "conventions": {**conv.as_dict(), "overridden": conv.overridden()},
        "families": [{"name": f.name, "metrics": list(f.metric_names),
                      "conventions": {c: getattr(conv, c) for c in f.conventions}}
                     for f in families],
        "metrics": metrics,
        "status_counts": {"ok": len(rows) - n_not_ok, "incomplete": n_not_ok - n_error,
                          "error": n_error, "unknown_ids": len(unknown)},
        "not_predicted": list(absent),
        "unknown_ids": unknown, "failures": failures,
        "wall_s": run.wall_s, "workers": run.workers,
        "stage_s": run.timings,
    }


def _prediction_record(pred_dir: Path) -> dict | None:
    """The predictor's ``prediction.json`` (e.g. ``hogsdf predict``: conventions, reconstruction
    centre, ``ground_truth_at_test``), or None when the folder has none.

    Raises
    ------
    InputError
        When the file is there but unreadable or not a JSON object: what it would record
        (ground truth used at test time) cannot be left out of the summary silently.
    """
    path = pred_dir / "prediction.json"
    if not path.exists() and not path.is_symlink():
        return None
    record = read_json(path)
    if not isinstance(record, dict):
        raise InputError(path, "expected a JSON object")
    return record


def score(pred_dir: str | Path, gt_dir: str | Path, out_dir: str | Path | None = None,
          conventions: Conventions | None = None, metrics=None, workers: int = 1,
          progress: bool = True) -> ScoreResult:
    """Score ``pred_dir`` against ``gt_dir``; write ``per_sample.csv`` and ``summary.json``.

    Parameters
    ----------
    pred_dir, gt_dir : path
        Prediction directory and ``hoprep export-gt`` directory (layouts in
        docs/architecture.md).
    out_dir : path or None
        Output directory (default ``pred_dir/eval``).
    conventions : Conventions or None
        Default: the ``gsdf`` protocol (:func:`hoeval.metrics.conventions.for_protocol`):
        gSDF's ICP and contact chain, wrist-relative joints, camera-frame center, 0.5 cm
        voxels, 30,000 points, seed 0.
    metrics : iterable of str or None
        Metric or family names to compute (None: all).
    workers : int
        Processes; the numbers are identical for any value.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    ScoreResult
    """
    conv = conventions or for_protocol(DEFAULT_PROTOCOL)
    pred_dir, out = Path(pred_dir), Path(out_dir) if out_dir is not None else None
    index = read_gt_index(gt_dir)
    families = select(metrics)
    predicted = _prediction_ids_or_raise(pred_dir)
    unknown = sorted(predicted - set(index.ids))
    if len(unknown) == len(predicted):
        raise HoprepError(f"{pred_dir}: none of its {len(predicted)} prediction ids is in the "
                          f"ground truth {index.root}")
    task = ScoreTask(index, pred_dir, conv, tuple(f.name for f in families))
    out = out if out is not None else pred_dir / "eval"
    check_writable(out)  # fail before the first sample
    remove_stale_temps(out)  # a killed score's (only a dead process's of this host)
    announce_compilation()  # a new installation's first sample compiles the kernels
    run = run_tasks(task, list(index.ids), workers=workers, progress=progress, desc="samples",
                    id_source=index.ids_path)
    names = [m for f in families for m in f.metric_names]
    absent = not_predicted(run.outcomes)
    rows = _rows(run.outcomes, names, absent)
    summary = _summary(index, pred_dir, rows, families, conv, unknown, run, absent)
    curve = _curve_summary(run.outcomes)
    if curve:
        summary["fscore_curve"] = curve
    csv_path, summary_path = out / "per_sample.csv", out / "summary.json"
    csv_text = _csv_text(rows, names)
    # The pair's seal: the two renames of write_outputs are not one step, so a kill between
    # them leaves files of two runs, which hoeval.report.runs.load_run refuses.
    summary["per_sample_sha256"] = csv_sha256(csv_text.encode("utf-8"))
    write_outputs(csv_path, csv_text, summary_path, summary)
    return ScoreResult(rows, summary, csv_path, summary_path)


def csv_sha256(data: bytes) -> str:
    """``summary.json -> per_sample_sha256``: the hex SHA-256 of the ``per_sample.csv`` bytes."""
    return hashlib.sha256(data).hexdigest()


def write_outputs(csv_path: Path, csv_text: str, summary_path: Path, summary: dict) -> None:
    """Write ``per_sample.csv`` and ``summary.json``: both are replaced, or neither is.

    Up to the two renames, which follow each other but are two steps: a process killed
    between them leaves the new CSV next to the previous summary, whose
    ``per_sample_sha256`` then names other bytes.

    Raises
    ------
    hoprep.errors.OutputError
        Naming the file that could not be written (no space left, read-only directory).
    """
    write_files_atomic({csv_path: csv_text, summary_path: json_text(summary, indent=1)})


def gt_provenance(gt_dir: Path) -> dict:
    """What ``gt_info.json`` says the ground truth is made of (``synthetic``, ``hand_model``,
    and ``object_repair`` for an export whose objects' inside tests use repaired meshes).

    None for a key the export does not record (exports of older versions).
    """
    try:
        info = read_json(Path(gt_dir) / "gt_info.json")
    except InputError:
        info = {}
    info = info if isinstance(info, dict) else {}
    return {"synthetic": info.get("synthetic"), "hand_model": info.get("hand_model"),
            **({"object_repair": info["object_repair"]} if "object_repair" in info else {})}


def _prediction_ids_or_raise(pred_dir: Path) -> set[str]:
    """The ids with a prediction file; a missing or empty directory is an error."""
    if not pred_dir.is_dir():
        raise HoprepError(f"{pred_dir}: prediction directory does not exist")
    ids = prediction_ids(pred_dir)
    if not ids:
        raise HoprepError(f"{pred_dir}: no prediction file (sdf_mesh/ID_hand.ply, "
                          "sdf_mesh/ID_obj.ply, hand_pose/ID.json, obj_pose/ID.json)")
    return ids


def _row_decimals(values) -> int:
    """Decimals that give the row's largest value 4 significant digits (0 to 8)."""
    finite = [abs(v) for v in values if v is not None and math.isfinite(v)]
    top = max(finite, default=0.0)
    if top == 0.0:
        return 4
    return min(8, max(0, 3 - math.floor(math.log10(top))))


def _fmt(value, decimals: int) -> str:
    if value is None:
        return "-"
    return f"{value:.{decimals}f}" if math.isfinite(value) else str(value)


def format_table(summary: dict) -> str:
    """The summary as a fixed-width text table (one row per metric, unit in the name).

    The numbers of a row share one fixed-point format (4 significant digits for its largest
    value), so mean, median and interval read against each other without exponents.
    """
    header = (f"{'metric':<20} {'mean':>11} {'median':>11} {'ci95 (mean)':>25} {'count':>6} "
              f"{'missing':>7}")
    lines = [header, "-" * len(header)]
    for name, rec in summary["metrics"].items():
        if rec.get("not_predicted"):
            lines.append(f"{name:<20} {'(not predicted)':>49} {rec['count']:>6} {'-':>7}")
            continue
        d = _row_decimals([rec["mean"], rec["median"], *rec["ci95"]])
        ci = f"[{_fmt(rec['ci95'][0], d)}, {_fmt(rec['ci95'][1], d)}]"
        lines.append(f"{name:<20} {_fmt(rec['mean'], d):>11} {_fmt(rec['median'], d):>11} "
                     f"{ci:>25} {rec['count']:>6} {rec['missing']:>7}")
    lines += [_conventions_line(summary), status_line(summary)]
    return "\n".join(lines)


def _conventions_line(summary: dict) -> str:
    conv = summary["conventions"]
    over = conv.get("overridden") or []
    return (f"protocol={conv.get('protocol', 'not recorded')}"
            f"{' (overridden: ' + ', '.join(over) + ')' if over else ''} "
            f"align={conv['align']} joints={conv['joints']} center={conv['center']} "
            f"voxel={conv['voxel_size_m'] * 100:g} cm points={conv['n_points']} "
            f"score seed={conv['seed']}")


def status_line(summary: dict) -> str:
    """One line of what the run scored: GT samples by status, then what lies outside them.

    Examples
    --------
    >>> status_line({"n_gt": 8, "status_counts": {"ok": 8, "incomplete": 0, "error": 0,
    ...              "unknown_ids": 0}, "not_predicted": ["corners"]})
    '8 GT samples: 8 scored completely, 0 incomplete, 0 errors; not predicted: corners'
    """
    c = summary["status_counts"]
    line = (f"{summary['n_gt']} GT samples: {c['ok']} scored completely, {c['incomplete']} "
            f"incomplete, {c['error']} errors")
    if summary.get("not_predicted"):
        line += f"; not predicted: {', '.join(summary['not_predicted'])}"
    if c.get("unknown_ids"):
        line += f"; {c['unknown_ids']} predictions without ground truth (ignored)"
    return line
