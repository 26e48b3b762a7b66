"""Aggregation over the test set: mean, median, seeded bootstrap interval, counts.

A NaN value is a sample where the metric could not be computed; it is counted under
``missing`` and never enters the statistics, and the record says over how many samples they
were computed (the reference evaluations drop such samples silently).
"""

from __future__ import annotations

import numpy as np

from hoprep.seeding import rng_for

__all__ = ["bootstrap_ci", "summarize"]


def bootstrap_ci(values: np.ndarray, rng: np.random.Generator, n_boot: int = 1000,
                 level: float = 0.95, statistic: str = "mean") -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (or median) of ``values``.

    Parameters
    ----------
    values : (N,) float64
        Finite per-sample values, N >= 1.
    rng : numpy.random.Generator
        Source of the resampling indices (seeded by the caller: reproducible).
    n_boot : int
        Resamples.
    level : float
        Coverage (0.95 gives the 2.5 and 97.5 percentiles).
    statistic : str
        ``mean`` or ``median``.

    Returns
    -------
    (low, high) : tuple of float
    """
    n = len(values)
    # Resample in blocks so that memory stays bounded for large test sets.
    stats = np.empty(n_boot)
    block = max(1, min(n_boot, 4_000_000 // max(n, 1)))
    func = np.mean if statistic == "mean" else np.median
    for start in range(0, n_boot, block):
        stop = min(n_boot, start + block)
        idx = rng.integers(0, n, size=(stop - start, n))
        stats[start:stop] = func(values[idx], axis=1)
    alpha = 0.5 * (1.0 - level) * 100.0
    low, high = np.percentile(stats, [alpha, 100.0 - alpha])
    return float(low), float(high)


def summarize(values, seed: int, key: str, n_boot: int = 1000, median_ci: bool = False) -> dict:
    """Aggregate one metric's per-sample values.

    Parameters
    ----------
    values : (N,) array-like of float
        One value per GT sample, NaN where not computable.
    seed : int
        The run's seed; the bootstrap draws from ``rng_for(seed, "bootstrap/" + key)``.
    key : str
        The metric's name (each metric gets its own stream).
    n_boot : int
        Bootstrap resamples.
    median_ci : bool
        Also give ``ci95_median``, the interval of the median (for metrics whose tables
        report the median, the Chamfer distances).

    Returns
    -------
    dict
        ``mean``, ``median``, ``ci95`` (interval of the mean; ``None`` values when nothing
        was computed), ``count`` (computed), ``missing`` (NaN).

    Examples
    --------
    >>> s = summarize([1.0, 2.0, float("nan"), 3.0], seed=0, key="x")
    >>> s["mean"], s["median"], s["count"], s["missing"]
    (2.0, 2.0, 3, 1)
    """
    arr = np.asarray(values, dtype=np.float64).ravel()
    ok = arr[np.isfinite(arr)]
    out = {"count": int(len(ok)), "missing": int(len(arr) - len(ok))}
    if len(ok) == 0:
        empty = {"mean": None, "median": None, "ci95": [None, None]}
        return {**empty, **({"ci95_median": [None, None]} if median_ci else {}), **out}
    res = {"mean": float(np.mean(ok)), "median": float(np.median(ok)),
           "ci95": list(bootstrap_ci(ok, rng_for(seed, f"bootstrap/{key}"), n_boot))}
    if median_ci:
        res["ci95_median"] = list(bootstrap_ci(ok, rng_for(seed, f"bootstrap-median/{key}"),
                                               n_boot, statistic="median"))
    return {**res, **out}
