"""Reading a scored run: ``summary.json`` and ``per_sample.csv`` as ``hoeval score`` writes them.

The schema is fixed in docs/architecture.md ("Score output"). This module only reads and
checks it; every problem is reported with the file that has it.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoeval.io import read_json
from hoeval.score import csv_sha256
from hoprep.errors import InputError

__all__ = ["ScoredRun", "load_run", "unique_names"]

SUMMARY = "summary.json"
PER_SAMPLE = "per_sample.csv"


@dataclass
class ScoredRun:
    """One scored run, as read from its directory.

    Attributes
    ----------
    name : str
        Display name (``run_name`` of the summary, made unique by :func:`unique_names`).
    run_dir : Path
        The directory holding summary.json and per_sample.csv.
    summary : dict
        The parsed summary.json.
    ids : list of str
        Sample ids, in the order of per_sample.csv (empty when the CSV is absent).
    per_sample : dict of str -> (N,) float64
        One array per metric column of per_sample.csv, aligned with ``ids``; NaN where
        the metric was not computable.
    status : list of str
        The ``status`` column (``ok`` or the reasons).
    """

    name: str
    run_dir: Path
    summary: dict[str, Any]
    ids: list[str] = field(default_factory=list)
    per_sample: dict[str, np.ndarray] = field(default_factory=dict)
    status: list[str] = field(default_factory=list)

    @property
    def conventions(self) -> dict[str, Any]:
        """The ``conventions`` block of the summary."""
        return self.summary.get("conventions", {})

    @property
    def n_gt(self) -> int | None:
        """Number of ground-truth samples the run was scored against."""
        return self.summary.get("n_gt")

    def metric(self, name: str) -> dict[str, Any] | None:
        """The summary entry of metric ``name`` (mean, median, ci95, count, ...), or None."""
        return self.summary["metrics"].get(name)

    def values(self, name: str) -> np.ndarray | None:
        """Per-sample values of metric ``name`` (NaN where missing), or None if absent."""
        return self.per_sample.get(name)


def load_run(run_dir: str | Path) -> ScoredRun:
    """Read a scored run directory.

    Parameters
    ----------
    run_dir : str or Path
        A directory written by ``hoeval score`` (summary.json, per_sample.csv). A missing
        per_sample.csv is allowed (the run then has no distributions, gallery or
        significance tests); a missing or malformed summary.json is not.

    Returns
    -------
    ScoredRun

    Raises
    ------
    InputError
        When the directory or summary.json is missing or does not follow the schema,
        per_sample.csv is malformed, or the two are not of one run (the CSV's SHA-256 is not
        the summary's ``per_sample_sha256``: a score killed between its two renames, or a
        file copied from another run; summaries of older versions record no hash).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(run_dir, "is not a directory (expected a scored run: summary.json, per_sample.csv)")
    summary = _read_summary(run_dir / SUMMARY)
    name = str(summary.get("run_name") or run_dir.name)
    run = ScoredRun(name=name, run_dir=run_dir, summary=summary)
    csv_path = run_dir / PER_SAMPLE
    if csv_path.exists():
        _check_pair(csv_path, run_dir / SUMMARY, summary)
        run.ids, run.per_sample, run.status = _read_per_sample(csv_path)
    return run


def _check_pair(csv_path: Path, summary_path: Path, summary: dict[str, Any]) -> None:
    """Raise, naming both files, when ``csv_path`` is not the CSV ``summary`` was written with."""
    recorded = summary.get("per_sample_sha256")
    if recorded is None:
        return  # written by an older version
    try:
        found = csv_sha256(csv_path.read_bytes())
    except OSError as exc:
        raise InputError(csv_path, f"cannot be read: {exc.strerror or exc}") from exc
    if found != recorded:
        raise InputError(csv_path, f"is not the per-sample table of {summary_path} (its SHA-256 "
                                   f"{found[:12]}... is not the recorded per_sample_sha256 "
                                   f"{str(recorded)[:12]}...): the two files are of different "
                                   "runs (a score killed between its two renames?); score again")


def _read_summary(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise InputError(path, "not found: is this a directory written by `hoeval score`?")
    summary = read_json(path)
    if not isinstance(summary, dict):
        raise InputError(path, "must hold a JSON object")
    metrics = summary.get("metrics")
    if not isinstance(metrics, dict):
        raise InputError(path, "has no 'metrics' object")
    for name, entry in metrics.items():
        if not isinstance(entry, dict):
            raise InputError(path, f"metric {name!r} must be an object with mean/median/count")
        _check_numbers(path, name, entry)
    if not isinstance(summary.get("conventions", {}), dict):
        raise InputError(path, "'conventions' must be an object")
    return summary


# The numeric fields of a metric entry (hoeval.metrics.aggregate.summarize): a number or null,
# the intervals two of them.
_NUMBER_KEYS = ("mean", "median", "std", "count", "missing", "mean_missing_as_no_contact")
_INTERVAL_KEYS = ("ci95", "ci95_median")


def _is_number(value: Any) -> bool:
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool))


def _check_numbers(path: Path, name: str, entry: dict) -> None:
    """Raise naming the file and the key when a numeric field of a metric is not a number."""
    for key in _NUMBER_KEYS:
        if key in entry and not _is_number(entry[key]):
            raise InputError(path, f"metrics.{name}.{key} must be a number or null, "
                                   f"got {entry[key]!r}")
    for key in _INTERVAL_KEYS:
        value = entry.get(key, [None, None])
        if not (isinstance(value, list) and len(value) == 2 and all(map(_is_number, value))):
            raise InputError(path, f"metrics.{name}.{key} must be two numbers or nulls, got {value!r}")


def _read_per_sample(path: Path) -> tuple[list[str], dict[str, np.ndarray], list[str]]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, f"cannot be read as CSV: {exc}") from exc
    if not rows or "id" not in rows[0]:
        raise InputError(path, "has no header with an 'id' column")
    header = rows[0]
    body = [r for r in rows[1:] if r]
    for lineno, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise InputError(path, f"line {lineno} has {len(row)} fields, the header {len(header)}")
    cols = {name: [r[i] for r in body] for i, name in enumerate(header)}
    ids = cols.pop("id")
    if len(set(ids)) != len(ids):
        raise InputError(path, "has duplicate ids")
    status = cols.pop("status", ["ok"] * len(ids))
    per_sample = {}
    for name, raw in cols.items():
        try:
            per_sample[name] = np.array([_to_float(v) for v in raw], dtype=np.float64)
        except ValueError as exc:
            raise InputError(path, f"column {name!r} holds a non-number: {exc}") from exc
    return ids, per_sample, status


def _to_float(text: str) -> float:
    text = text.strip()
    return math.nan if text == "" else float(text)


def unique_names(runs: list[ScoredRun]) -> None:
    """Make run names unique in place, appending the directory name (then an index) on clashes."""
    seen: dict[str, int] = {}
    for run in runs:
        seen[run.name] = seen.get(run.name, 0) + 1
    used: set[str] = set()
    for run in runs:
        name = run.name
        if seen[name] > 1:
            name = f"{name} ({run.run_dir.name})"
        base, k = name, 2
        while name in used:
            name, k = f"{base} #{k}", k + 1
        used.add(name)
        run.name = name
