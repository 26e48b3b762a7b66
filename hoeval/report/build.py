"""Top level: ``build_leaderboard`` (several runs) and ``build_report`` (one run).

Both read scored runs, build the table, the paired comparisons and the figures, and write
them atomically. The CLI commands ``hoeval leaderboard`` and ``hoeval report`` only call these.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence

from tqdm import tqdm

from hoeval.published import load_published
from hoeval.report.columns import STANDARD_COLUMNS
from hoeval.report.gallery import gallery_figure
from hoeval.report.html import render_page
from hoeval.report.plots import distribution_figure, fscore_curve_figure
from hoeval.report.runs import ScoredRun, load_run, unique_names
from hoeval.report.significance import compare_runs
from hoeval.report.table import build_table
from hoeval.report.writers import columns_record, row_record, to_csv, to_markdown
from hoprep import __version__
from hoprep.errors import InputError
from hoprep.io import write_bytes_atomic, write_json_atomic, write_text_atomic

__all__ = ["build_leaderboard", "build_report"]


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "run"


def _analyse(runs: list[ScoredRun], published: str | None, baseline: ScoredRun | None,
             n_boot: int, seed: int, gallery_k: int, progress: bool) -> dict[str, Any]:
    """Everything the writers need: rows, reference, comparisons, figures."""
    if n_boot < 100 or gallery_k < 0:
        raise InputError(None, f"need n_boot >= 100 and gallery K >= 0, got {n_boot} and {gallery_k}")
    pub_rows = load_published(published) if published else []
    rows, reference = build_table(runs, pub_rows, baseline)
    ref_run = baseline if baseline is not None else runs[0]
    comparisons = []
    for run in runs:
        if run is ref_run:
            continue
        comp = compare_runs(run, ref_run, STANDARD_COLUMNS, n_boot=n_boot, seed=seed)
        if comp is not None:
            comparisons.append(comp)
    galleries = []
    for run in tqdm(runs, desc="gallery", unit="run", disable=not progress or gallery_k == 0):
        if gallery_k > 0:
            png, info = gallery_figure(run, k=gallery_k)
            galleries.append((run.name, png, info))
    figures = {"distributions": distribution_figure(runs), "fscore_curve": fscore_curve_figure(runs),
               "galleries": galleries}
    return {"rows": rows, "reference": reference, "comparisons": comparisons, "figures": figures,
            "baseline": ref_run.name, "published": published, "n_boot": n_boot, "seed": seed,
            "n_runs": len(runs)}


def _write_pngs(out_dir: Path, figures: dict[str, Any], prefix: str) -> dict[str, Any]:
    """Write the figures as PNG files; return name -> file name (None = skipped, with reason)."""
    written: dict[str, Any] = {}
    for key in ("distributions", "fscore_curve"):
        png = figures[key]
        written[key] = None if png is None else f"{prefix}{key}.png"
        if png is not None:
            write_bytes_atomic(out_dir / written[key], png)
    written["galleries"] = {}
    for name, png, info in figures["galleries"]:
        fname = None if png is None else f"{prefix}gallery_{_safe(name)}.png"
        if png is not None:
            write_bytes_atomic(out_dir / fname, png)
        written["galleries"][name] = {"file": fname, **info}
    return written


def _record(kind: str, res: dict[str, Any], files: dict[str, Any]) -> dict[str, Any]:
    return {"tool": "hoeval", "version": __version__, "kind": kind,
            "columns": columns_record(STANDARD_COLUMNS),
            "rows": [row_record(r) for r in res["rows"]],
            "reference_conventions": res["reference"], "published": res["published"],
            "significance": {"method": "paired percentile bootstrap of run - baseline over common ids",
                             "baseline": res["baseline"], "n_boot": res["n_boot"], "seed": res["seed"],
                             "confidence": 0.95, "comparisons": res["comparisons"]},
            "figures": files}


def _meta(res: dict[str, Any]) -> str:
    boot = (f"; paired bootstrap vs {res['baseline']}: {res['n_boot']} resamples, "
            f"seed {res['seed']}, 95% percentile intervals" if res["n_runs"] >= 2 else "")
    return (f"hoeval {__version__}{boot}"
            + (f"; published rows: {res['published']}" if res["published"] else ""))


def build_leaderboard(run_dirs: Sequence[str | Path], out_dir: str | Path, published: str | None = None,
                      baseline: str | Path | None = None, n_boot: int = 2000, seed: int = 0,
                      gallery_k: int = 3, progress: bool = True) -> dict[str, Any]:
    """Compare scored runs; write leaderboard.{md,csv,json,html} and the PNGs into ``out_dir``.

    Parameters
    ----------
    run_dirs : sequence of path
        Directories written by ``hoeval score``.
    out_dir : path
        Output directory (created).
    published : {"obman", "dexycb"}, optional
        Add the published rows of that dataset (gSDF paper Tables 5 / 6).
    baseline : path, optional
        A run (added to the table if not in ``run_dirs``) whose conventions are the
        reference and which every other run is compared to; default: the first run is the
        comparison baseline and the majority of runs sets the reference conventions.
    n_boot, seed : int
        Paired bootstrap resamples and seed.
    gallery_k : int
        Best and worst samples per run in the gallery (0: no gallery).
    progress : bool
        Show a tqdm bar while rendering.

    Returns
    -------
    dict
        The record written to leaderboard.json.
    """
    if not run_dirs and baseline is None:
        raise InputError(None, "give at least one scored run directory")
    paths = [Path(p).resolve() for p in run_dirs]
    base_path = None if baseline is None else Path(baseline).resolve()
    if base_path is not None and base_path not in paths:
        paths.insert(0, base_path)
    if len(set(paths)) != len(paths):
        raise InputError(None, "the same run directory is given twice")
    runs = [load_run(p) for p in paths]
    unique_names(runs)
    base_run = None if base_path is None else runs[paths.index(base_path)]
    res = _analyse(runs, published, base_run, n_boot, seed, gallery_k, progress)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = _write_pngs(out_dir, res["figures"], "")
    record = _record("leaderboard", res, files)
    write_text_atomic(out_dir / "leaderboard.md", to_markdown(res["rows"], STANDARD_COLUMNS))
    write_text_atomic(out_dir / "leaderboard.csv", to_csv(res["rows"], STANDARD_COLUMNS))
    write_json_atomic(out_dir / "leaderboard.json", record, indent=1)
    page = render_page("hoeval leaderboard", res["rows"], STANDARD_COLUMNS, res["reference"],
                       res["comparisons"], res["figures"], _meta(res))
    write_text_atomic(out_dir / "leaderboard.html", page)
    return record


def build_report(run_dir: str | Path, published: str | None = None, n_boot: int = 2000,
                 seed: int = 0, gallery_k: int = 3, progress: bool = True) -> dict[str, Any]:
    """The page of one run: RUN_DIR/report.html, report.json and report_*.png.

    Parameters are those of :func:`build_leaderboard`; there is no comparison (one run).

    Returns
    -------
    dict
        The record written to report.json.
    """
    run = load_run(Path(run_dir).resolve())
    res = _analyse([run], published, None, n_boot, seed, gallery_k, progress)
    out_dir = run.run_dir
    files = _write_pngs(out_dir, res["figures"], "report_")
    record = _record("report", res, files)
    write_json_atomic(out_dir / "report.json", record, indent=1)
    page = render_page(f"hoeval report: {run.name}", res["rows"], STANDARD_COLUMNS, res["reference"],
                       res["comparisons"], res["figures"], _meta(res))
    write_text_atomic(out_dir / "report.html", page)
    return record
