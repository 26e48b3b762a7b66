"""Gallery of a run's best and worst samples: prediction and ground truth side by side.

Samples are ranked by one metric (hand Chamfer distance by default, the object's when the
hand's is absent). Meshes are read from the run's ``pred_dir`` and ``gt_dir`` (summary.json)
in the layouts of docs/architecture.md and rendered by :mod:`hoeval.report.render`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hoeval.report.columns import column_for
from hoeval.report.plots import to_png
from hoeval.report.render import HAND_RGB, OBJ_RGB, fit_view, render
from hoeval.report.runs import ScoredRun
from hoeval.io import load_mesh, load_prediction, read_gt_index
from hoprep.errors import InputError

__all__ = ["RANK_METRICS", "select_samples", "gt_mesh_dirs", "sample_meshes", "gallery_figure"]

RANK_METRICS = ("cd_hand_cm2", "cd_obj_cm2")


def select_samples(run: ScoredRun, k: int = 3,
                   metrics: Sequence[str] = RANK_METRICS) -> tuple[str | None, list[dict[str, Any]]]:
    """Pick the ``k`` best and ``k`` worst samples by the first metric the run has.

    Returns
    -------
    metric : str or None
        The ranking metric, None when the run has none of ``metrics`` per sample.
    picks : list of dict
        ``{"id", "rank" ("best 1", ..., "worst 1", ...), "value"}``, best first; a sample
        appears once even when fewer than 2k samples have a value.
    """
    for metric in metrics:
        values = run.values(metric)
        if values is None or not np.isfinite(values).any():
            continue
        col = column_for(metric)
        ok = np.flatnonzero(np.isfinite(values))
        # Stable sort on (value, id) so ties do not depend on CSV order.
        order = sorted(ok, key=lambda i: (values[i], run.ids[i]))
        if col.higher_is_better:
            order = order[::-1]
        best = order[:k]
        worst = [i for i in order[::-1][:k] if i not in best]
        picks = [{"id": run.ids[i], "rank": f"best {n + 1}", "value": float(values[i])}
                 for n, i in enumerate(best)]
        picks += [{"id": run.ids[i], "rank": f"worst {n + 1}", "value": float(values[i])}
                  for n, i in enumerate(worst)]
        return metric, picks
    return None, []


def _resolve(run: ScoredRun, key: str) -> Path | None:
    raw = run.summary.get(key)
    if not raw:
        return None
    path = Path(raw)
    if not path.is_absolute() and not path.exists():
        path = run.run_dir / path  # a relative path in summary.json is relative to the run
    return path if path.is_dir() else None


def gt_mesh_dirs(gt_dir: Path) -> dict[str, Path]:
    """The folders of the GT hand and object meshes: ``{"hand": DIR, "obj": DIR}``.

    Taken from the export's index (``hoprep export-gt`` writes them under ``data/...``), so
    the gallery reads the meshes that ``hoeval score`` scored; where ``gt_dir`` holds no
    readable index, the flat layout's ``gt_dir/mesh_hand`` and ``gt_dir/mesh_obj``.
    """
    try:
        index = read_gt_index(gt_dir)
    except InputError:
        return {part: gt_dir / f"mesh_{part}" for part in ("hand", "obj")}
    return {part: index.mesh_dir(f"mesh_{part}") for part in ("hand", "obj")}


def sample_meshes(run: ScoredRun, sample_id: str,
                  gt_dirs: dict[str, Path] | None = None) -> dict[str, dict[str, Any]]:
    """Predicted and GT meshes of one sample: ``{"pred"|"gt": {"hand"|"obj": (v, f) or None}}``.

    Read with the loaders of ``hoeval score`` (:mod:`hoeval.io`) from the run's ``pred_dir``
    and the GT export's mesh folders (``gt_dirs``, default :func:`gt_mesh_dirs` of the run's
    ``gt_dir``); a missing or unreadable mesh is None (the gallery lists the part as missing).
    """
    pred_dir, gt_dir = _resolve(run, "pred_dir"), _resolve(run, "gt_dir")
    out: dict[str, dict[str, Any]] = {"pred": {"hand": None, "obj": None},
                                      "gt": {"hand": None, "obj": None}}
    if pred_dir is not None:
        pred = load_prediction(pred_dir, sample_id)
        out["pred"] = {"hand": pred.hand, "obj": pred.obj}
    if gt_dirs is None and gt_dir is not None:
        gt_dirs = gt_mesh_dirs(gt_dir)
    for part, folder in (gt_dirs or {}).items():
        try:
            out["gt"][part] = load_mesh(folder / f"{sample_id}.obj")
        except InputError:
            pass  # shown as "gt <part>" in the missing list
    for side in out.values():
        for part, mesh in side.items():
            side[part] = None if mesh is None else (mesh.vertices, mesh.faces)
    return out


def gallery_figure(run: ScoredRun, k: int = 3, size: int = 192) -> tuple[bytes | None, dict[str, Any]]:
    """Render the best and worst samples of ``run``: one column per sample, prediction above GT.

    Returns
    -------
    png : bytes or None
        None when the run has no ranking metric or none of its meshes can be found.
    info : dict
        ``{"metric", "samples": [{"id", "rank", "value", "missing": [...]}], "reason"}``.
    """
    import matplotlib.pyplot as plt

    metric, picks = select_samples(run, k)
    info: dict[str, Any] = {"metric": metric, "samples": [], "reason": None}
    if metric is None:
        info["reason"] = "no per-sample Chamfer distance to rank samples by"
        return None, info
    rendered = []
    gt_dir = _resolve(run, "gt_dir")
    gt_dirs = None if gt_dir is None else gt_mesh_dirs(gt_dir)
    for pick in picks:
        meshes = sample_meshes(run, pick["id"], gt_dirs)
        missing = [f"{s} {p}" for s, d in meshes.items() for p, m in d.items() if m is None]
        info["samples"].append({**pick, "missing": missing})
        present = [m for d in meshes.values() for m in d.values() if m is not None]
        if not present:
            continue
        view = fit_view(present, size=size)
        images = []
        for side in ("pred", "gt"):
            parts = [(meshes[side][p], c) for p, c in (("hand", HAND_RGB), ("obj", OBJ_RGB))
                     if meshes[side][p] is not None]
            images.append(render([m for m, _ in parts], [c for _, c in parts], view))
        rendered.append((pick, images))
    if not rendered:
        info["reason"] = "no mesh found under pred_dir / gt_dir of summary.json"
        return None, info
    unit = column_for(metric).unit
    # Samples as columns, prediction above ground truth: the page stays short.
    n = len(rendered)
    fig, axes = plt.subplots(2, n, figsize=(1.75 * n + 0.6, 4.1), squeeze=False)
    for j, (pick, images) in enumerate(rendered):
        for i, image in enumerate(images):
            ax = axes[i, j]
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
        axes[0, j].set_title(f"{pick['rank']}: {pick['id']}\n{pick['value']:.3g} {unit}", fontsize=7)
    axes[0, 0].set_ylabel("prediction", fontsize=8)
    axes[1, 0].set_ylabel("ground truth", fontsize=8)
    fig.suptitle(f"{run.name}: best and worst by {metric}", fontsize=9)
    fig.tight_layout()
    return to_png(fig), info
