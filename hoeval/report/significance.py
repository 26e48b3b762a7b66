"""Paired bootstrap of the difference between two runs scored on the same samples.

"Run A is better than run B" should mean better beyond sampling noise. Both runs are resampled
with the SAME sample indices (paired), the column's statistic (mean, or median for CD) is
recomputed on each resample, and the percentile interval of the difference A - B is reported.
An interval that excludes 0 marks a difference beyond noise at that confidence.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from hoeval.report.columns import STANDARD_COLUMNS, Column
from hoeval.report.runs import ScoredRun
from hoprep.errors import InputError
from hoprep.seeding import rng_for

__all__ = ["paired_bootstrap", "verdict", "compare_runs"]

_STATS = {"mean": np.mean, "median": np.median}
_CHUNK = 256  # resamples per block: bounds memory at _CHUNK * n floats per array


def paired_bootstrap(a, b, stat: str = "mean", n_boot: int = 2000, seed: int = 0,
                     key: str = "", confidence: float = 0.95) -> dict[str, Any]:
    """Percentile bootstrap interval of ``stat(a) - stat(b)`` over paired samples.

    Parameters
    ----------
    a, b : (N,) float
        Per-sample values of the same metric for two runs, aligned by sample; pairs where
        either is NaN are dropped (their count is returned).
    stat : {"mean", "median"}
        Statistic over samples.
    n_boot : int
        Number of resamples (>= 100).
    seed : int
        Seed; with ``key`` it fixes the resamples (:func:`hoprep.seeding.rng_for`).
    key : str
        Name of the stream (e.g. the metric), so each comparison is reproducible alone.
    confidence : float
        Interval coverage in (0, 1).

    Returns
    -------
    dict
        ``diff`` (observed A - B), ``ci`` ([low, high]), ``confidence``, ``n_pairs``,
        ``n_dropped``; ``diff`` and ``ci`` are None when no pair is left.

    Examples
    --------
    >>> a = np.arange(50.0); r = paired_bootstrap(a + 1.0, a, n_boot=200)
    >>> r["diff"], r["ci"]
    (1.0, [1.0, 1.0])
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise InputError(None, f"paired values must be two (N,) arrays, got {a.shape} and {b.shape}")
    if stat not in _STATS:
        raise InputError(None, f"stat must be one of {sorted(_STATS)}, got {stat!r}")
    if n_boot < 100 or not 0 < confidence < 1:
        raise InputError(None, f"need n_boot >= 100 and 0 < confidence < 1, got {n_boot}, {confidence}")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    out = {"stat": stat, "confidence": confidence, "n_boot": n_boot, "seed": seed,
           "n_pairs": int(ok.sum()), "n_dropped": int((~ok).sum()), "diff": None, "ci": None}
    if len(a) == 0:
        return out
    fn = _STATS[stat]
    rng = rng_for(seed, f"hoeval/report/bootstrap/{key}")
    diffs = np.empty(n_boot)
    for start in range(0, n_boot, _CHUNK):
        idx = rng.integers(0, len(a), size=(min(_CHUNK, n_boot - start), len(a)))
        diffs[start:start + len(idx)] = fn(a[idx], axis=1) - fn(b[idx], axis=1)
    tail = 50.0 * (1.0 - confidence)
    low, high = np.percentile(diffs, [tail, 100.0 - tail])
    out["diff"] = float(fn(a) - fn(b))
    out["ci"] = [float(low), float(high)]
    return out


def verdict(result: dict[str, Any], higher_is_better: bool) -> str:
    """``"better"`` / ``"worse"`` (A vs B, beyond noise), ``"no significant difference"``, ``"n/a"``."""
    if result["ci"] is None:
        return "n/a"
    low, high = result["ci"]
    if low > 0 or high < 0:
        a_higher = low > 0
        return "better" if a_higher == higher_is_better else "worse"
    return "no significant difference"


def compare_runs(run: ScoredRun, baseline: ScoredRun, columns: Sequence[Column] = STANDARD_COLUMNS,
                 n_boot: int = 2000, seed: int = 0, confidence: float = 0.95) -> dict[str, Any] | None:
    """Paired bootstrap of ``run - baseline`` for every column both have per sample.

    Samples are matched by id (per_sample.csv); only the common ids are used.

    Returns
    -------
    dict or None
        ``{"run", "baseline", "n_common", "only_run", "only_baseline", "metrics": {metric:
        {diff, ci, n_pairs, ..., verdict}}}``; None when the runs share no sample id.
    """
    common = sorted(set(run.ids) & set(baseline.ids))
    if not common:
        return None
    pos_r = {s: i for i, s in enumerate(run.ids)}
    pos_b = {s: i for i, s in enumerate(baseline.ids)}
    ir = np.array([pos_r[s] for s in common])
    ib = np.array([pos_b[s] for s in common])
    metrics = {}
    for col in columns:
        va, vb = run.values(col.metric), baseline.values(col.metric)
        if va is None or vb is None:
            continue
        res = paired_bootstrap(va[ir], vb[ib], col.stat, n_boot, seed, col.metric, confidence)
        res["verdict"] = verdict(res, col.higher_is_better)
        metrics[col.metric] = res
    return {"run": run.name, "baseline": baseline.name, "n_common": len(common),
            "only_run": len(run.ids) - len(common), "only_baseline": len(baseline.ids) - len(common),
            "metrics": metrics}
