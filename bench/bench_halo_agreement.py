"""``--protocol halo`` against an independent evaluation of the Occupancy Networks formulas.

HALO's set (volumetric IoU, Chamfer-L1, normal consistency) is defined by Occupancy Networks'
mesh evaluator. This script evaluates those published formulas a second way, with other
libraries and other random streams, and compares them with hoeval's ``halo`` protocol:

- surface points: ``trimesh.sample.sample_surface`` (area-weighted, with each point's face
  normal), nearest neighbours by ``scipy.spatial.cKDTree``;
- Chamfer-L1 = (mean accuracy + mean completeness) / 2 with unsquared distances, in mm;
- normal consistency = (mean |n_pred . n_gt(nn)| + mean |n_gt . n_pred(nn)|) / 2;
- IoU: uniform points in the union of the two meshes' bounding boxes, inside by ray-crossing
  parity (``trimesh``'s ``contains``), |A and B| / |A or B|.

Cases: analytic ones whose values are known in closed form (concentric spheres: Chamfer-L1 =
|r1 - r2|, IoU = (r_small / r_big)^3, NC = 1 up to the facets; nested boxes: IoU = volume ratio) and the stand-in
MANO hand scenes of bench/bench_hoeval.py (a perturbed hand, a marching-cubes object). Each
evaluation runs under ``--seeds`` seeds; the table gives, per case and metric, the closed form
(where known), both means with their seed-to-seed standard deviation, and the difference of
the means, also in units of the larger standard deviation (agreement within sampling noise:
|diff/sd| of about 2 or less; where both deviations are near 0, the absolute difference says more).

    python bench/bench_halo_agreement.py --seeds 5 --scenes 2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hoeval import GRID_FOR_TRIANGLES, scene  # noqa: E402

from hoeval.io import Mesh, Sample  # noqa: E402
from hoeval.metrics import select  # noqa: E402
from hoeval.metrics.conventions import for_protocol  # noqa: E402
from hoeval.score import score_sample  # noqa: E402
from hoprep.mano import ManoLayer, load_mano, resolve_mano_root  # noqa: E402

METRICS = ("cdl1_{}_mm", "nc_{}", "iou_{}")
N_POINTS = 100_000


def reference(gt: trimesh.Trimesh, pred: trimesh.Trimesh, seed: int) -> dict[str, float]:
    """The Occupancy Networks formulas, evaluated with trimesh and scipy (metres in, mm out)."""
    p_gt, f_gt = trimesh.sample.sample_surface(gt, N_POINTS, seed=seed)
    p_pr, f_pr = trimesh.sample.sample_surface(pred, N_POINTS, seed=seed + 10_000)
    n_gt, n_pr = gt.face_normals[f_gt], pred.face_normals[f_pr]
    d_acc, i_acc = cKDTree(p_gt).query(p_pr)     # prediction -> ground truth
    d_com, i_com = cKDTree(p_pr).query(p_gt)     # ground truth -> prediction
    cdl1 = 0.5 * (d_acc.mean() + d_com.mean())
    nc = 0.5 * (np.abs((n_pr * n_gt[i_acc]).sum(1)).mean() + np.abs((n_gt * n_pr[i_com]).sum(1)).mean())
    lo = np.minimum(gt.bounds[0], pred.bounds[0])
    hi = np.maximum(gt.bounds[1], pred.bounds[1])
    pts = np.random.default_rng(seed + 20_000).uniform(lo, hi, size=(N_POINTS, 3))
    a, b = gt.contains(pts), pred.contains(pts)
    return {"cdl1_mm": 1000.0 * cdl1, "nc": float(nc), "iou": float((a & b).sum() / (a | b).sum())}


def hoeval_halo(gt: Sample, pred: Sample, seed: int) -> dict[str, dict[str, float]]:
    conv = for_protocol("halo", seed=seed)
    values, status = score_sample(f"s{seed}", gt, pred, conv, select(["iou", "cdl1_hand_mm", "nc_hand"]))
    if status != "ok":
        raise RuntimeError(status)
    return {part: {name.format(part).replace(f"_{part}", ""): values[name.format(part)]
                   for name in METRICS} for part in ("hand", "obj")}


def _sphere(r: float, centre) -> trimesh.Trimesh:
    s = trimesh.creation.icosphere(6, radius=r)
    s.apply_translation(centre)
    return s


def _box(extent: float, centre) -> trimesh.Trimesh:
    b = trimesh.creation.box([extent] * 3)
    for _ in range(5):   # small faces: the surface samples are area-uniform either way
        b = b.subdivide()
    b.apply_translation(centre)
    return b


def analytic_cases():
    """(name, gt hand, gt obj, pred hand, pred obj, closed forms per part)."""
    c_h, c_o = np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.06, 0.5])
    r1, r2, e1, e2 = 0.040, 0.042, 0.050, 0.054
    yield ("spheres r 40/42 mm, boxes 50/54 mm",
           _sphere(r1, c_h), _box(e1, c_o), _sphere(r2, c_h), _box(e2, c_o),
           {"hand": {"cdl1_mm": 1000 * (r2 - r1), "nc": 1.0, "iou": (r1 / r2) ** 3},
            "obj": {"iou": (e1 / e2) ** 3}})


def _as_trimesh(mesh: Mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per case (default 5)")
    ap.add_argument("--scenes", type=int, default=2, help="stand-in hand scenes (default 2)")
    args = ap.parse_args(argv)
    cases = []
    for name, gh, go, ph, po, exact in analytic_cases():
        cases.append((name, gh, go, ph, po, exact))
    layer = ManoLayer(load_mano(resolve_mano_root(None), side="right"), use_pca=True,
                      ncomps=45, flat_hand_mean=True)
    for k in range(args.scenes):
        gt, pred = scene(layer, k, GRID_FOR_TRIANGLES[20_000], 0)
        cases.append((f"stand-in hand scene {k}", _as_trimesh(gt.hand), _as_trimesh(gt.obj),
                      _as_trimesh(pred.hand), _as_trimesh(pred.obj), {}))
    print(f"{'case':<36} {'metric':<11} {'closed form':>11} {'reference':>19} {'hoeval halo':>19} "
          f"{'diff':>9} {'diff/sd':>8}")
    for name, gh, go, ph, po, exact in cases:
        gt = Sample(hand=Mesh(np.asarray(gh.vertices), np.asarray(gh.faces)),
                    obj=Mesh(np.asarray(go.vertices), np.asarray(go.faces)))
        pred = Sample(hand=Mesh(np.asarray(ph.vertices), np.asarray(ph.faces)),
                      obj=Mesh(np.asarray(po.vertices), np.asarray(po.faces)))
        ref = {"hand": [reference(gh, ph, s) for s in range(args.seeds)],
               "obj": [reference(go, po, s) for s in range(args.seeds)]}
        ours = [hoeval_halo(gt, pred, s) for s in range(args.seeds)]
        for part in ("hand", "obj"):
            for metric in ("cdl1_mm", "nc", "iou"):
                r = np.array([v[metric] for v in ref[part]])
                h = np.array([v[part][metric] for v in ours])
                sd = max(r.std(ddof=1), h.std(ddof=1), 1e-12)
                closed = exact.get(part, {}).get(metric)
                closed_text = "-" if closed is None else f"{closed:.5f}"
                print(f"{name:<36} {metric + ' ' + part:<11} {closed_text:>11} "
                      f"{r.mean():>10.5f} ± {r.std(ddof=1):<6.5f} {h.mean():>10.5f} ± "
                      f"{h.std(ddof=1):<6.5f} {h.mean() - r.mean():>+9.5f} "
                      f"{(h.mean() - r.mean()) / sd:>+8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
