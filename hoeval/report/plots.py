"""Plots of the report (matplotlib, Agg backend): per-metric distributions, F-score curves.

Each function returns the PNG bytes of one figure, or None when no run has the data it needs,
so the caller decides where the picture goes (a file, a data URI in the HTML page).
"""

from __future__ import annotations

import io
import math
from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # headless: never pick an interactive backend
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hoeval.report.columns import STANDARD_COLUMNS, Column  # noqa: E402
from hoeval.report.runs import SUMMARY, ScoredRun  # noqa: E402
from hoprep.errors import InputError  # noqa: E402

__all__ = ["run_colors", "distribution_figure", "fscore_curves", "fscore_curve_figure", "to_png"]

CURVE_KEY = "fscore_curve"
PARTS = {"hand": "hand", "obj": "object"}


def run_colors(n: int) -> list[str]:
    """``n`` distinct colours, the same run always getting the same one across figures."""
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return [cycle[i % len(cycle)] for i in range(n)]


def to_png(fig) -> bytes:
    """Render ``fig`` to PNG bytes and close it (figures are not kept alive)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def distribution_figure(runs: Sequence[ScoredRun],
                        columns: Sequence[Column] = STANDARD_COLUMNS) -> bytes | None:
    """Box plots of every column's per-sample values, one box per run.

    Columns no run has per sample are left out; NaNs (not computable) are dropped and the
    count left is written under each box. Chamfer distances are heavy-tailed, so a column
    whose values are all positive and spread over more than two decades gets a log axis.

    Returns
    -------
    bytes or None
        PNG bytes, or None when no run has per-sample values of any column.
    """
    data = []
    for col in columns:
        series = [_finite(r.values(col.metric)) for r in runs]
        if any(len(s) for s in series):
            data.append((col, series))
    if not data:
        return None
    ncols = min(4, len(data))
    nrows = math.ceil(len(data) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 2.9 * nrows), squeeze=False)
    colors = run_colors(len(runs))
    for ax, (col, series) in zip(axes.flat, data):
        _box_panel(ax, col, series, colors)
    for ax in list(axes.flat)[len(data):]:
        ax.set_visible(False)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.6) for c in colors]
    fig.legend(handles, [r.name for r in runs], loc="lower center", ncol=min(4, len(runs)),
               bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    return to_png(fig)


def _finite(values: np.ndarray | None) -> np.ndarray:
    if values is None:
        return np.zeros(0)
    return values[np.isfinite(values)]


def _box_panel(ax, col: Column, series: list[np.ndarray], colors: list[str]) -> None:
    pos = [i + 1 for i, s in enumerate(series) if len(s)]
    kept = [s for s in series if len(s)]
    box = ax.boxplot(kept, positions=pos, widths=0.6, patch_artist=True, showfliers=True,
                     flierprops={"markersize": 2})
    for patch, p in zip(box["boxes"], pos):
        patch.set_facecolor(colors[p - 1])
        patch.set_alpha(0.6)
    allv = np.concatenate(kept)
    if allv.min() > 0 and allv.max() / allv.min() > 100:
        ax.set_yscale("log")
    ax.set_xticks(range(1, len(series) + 1))
    ax.set_xticklabels([f"n={len(s)}" for s in series], fontsize=7)
    ax.set_title(col.html_header, fontsize=9)
    ax.tick_params(axis="y", labelsize=7)
    ax.grid(axis="y", alpha=0.3)


def fscore_curves(run: ScoredRun) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read the optional ``fscore_curve`` block of a run's summary.json.

    Expected (an additive extension of the architecture.md schema)::

        "fscore_curve": {"hand": {"thresholds_mm": [0.5, 1, ...], "mean": [0.1, 0.3, ...]},
                         "obj":  {"thresholds_mm": [...], "mean": [...]}}

    ``mean`` is the mean F-score over samples at each threshold (fractions in [0, 1]).

    Returns
    -------
    dict of str -> (thresholds_mm (K,), mean (K,))
        Per part present; empty when the summary has no curve.

    Raises
    ------
    InputError
        When the block is present but malformed.
    """
    block = run.summary.get(CURVE_KEY)
    if block is None:
        return {}
    path = run.run_dir / SUMMARY
    if not isinstance(block, dict):
        raise InputError(path, f"'{CURVE_KEY}' must be an object keyed by part (hand, obj)")
    curves = {}
    for part, entry in block.items():
        try:
            thr = np.asarray(entry["thresholds_mm"], dtype=np.float64)
            mean = np.asarray(entry["mean"], dtype=np.float64)
        except (TypeError, KeyError, ValueError) as exc:
            raise InputError(path, f"'{CURVE_KEY}.{part}' needs numeric 'thresholds_mm' and 'mean' lists") from exc
        if thr.ndim != 1 or thr.shape != mean.shape or len(thr) < 2:
            raise InputError(path, f"'{CURVE_KEY}.{part}': thresholds_mm and mean must be equal-length lists (>= 2)")
        curves[part] = (thr, mean)
    return curves


def fscore_curve_figure(runs: Sequence[ScoredRun]) -> bytes | None:
    """Mean F-score against threshold (mm), one panel per part, one line per run.

    Returns None when no run's summary has ``fscore_curve`` (the page then says so).
    """
    curves = [fscore_curves(r) for r in runs]
    parts = [p for p in PARTS if any(p in c for c in curves)]
    parts += sorted({p for c in curves for p in c} - set(parts))
    if not parts:
        return None
    fig, axes = plt.subplots(1, len(parts), figsize=(4.5 * len(parts), 3.4), squeeze=False)
    colors = run_colors(len(runs))
    for ax, part in zip(axes.flat, parts):
        for run, c, color in zip(runs, curves, colors):
            if part in c:
                thr, mean = c[part]
                ax.plot(thr, mean, marker="o", markersize=3, color=color, label=run.name)
        ax.set_xlabel("threshold [mm]")
        ax.set_ylabel("mean F-score")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"F-score curve, {PARTS.get(part, part)}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return to_png(fig)
