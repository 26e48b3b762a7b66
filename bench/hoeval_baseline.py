"""The straightforward implementation of the published evaluation, for bench_hoeval.py.

What the reference scripts do, on today's stack (docs/metric-definitions.md, docs/published-results.md#what-the-reference-implementations-do):

- trimesh surface sampling (``trimesh.sample.sample_surface``), 30,000 points per mesh;
- scipy ``cKDTree`` with ``workers=1`` (no threads);
- the scale-translation ICP rebuilding a tree on the moved prediction at every iteration;
- libigl ``igl.signed_distance`` (its default sign) for the hand vertices and on the whole
  intersection-volume grid for both meshes;
- libigl's fast winding number (``|w| >= 0.5``, the IoU convention) on all IoU samples, for
  both meshes (not ``igl.signed_distance`` with the winding-number sign, which also
  computes a closest point per sample, which an inside test does not need).

It reuses only the toolkit's pure formulas (Chamfer, F-score, joints, ...), so that the speed
difference comes from the procedure, and so that given the same surface samples the two give
the same numbers (bench_hoeval.py checks that).
"""

from __future__ import annotations

import igl
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from hoeval.metrics import surface as S
from hoeval.metrics.align import fit_scale_translation, initial_scale_translation
from hoeval.metrics.contact import aabb_intersection_grid
from hoeval.metrics.joints import joint_errors_m, pck_auc, procrustes_errors_m
from hoeval.metrics.objpose import center_error_m, corner_error_m
from hoprep.seeding import rng_for


def trimesh_sampler(mesh, n, rng):
    """trimesh's sampler: points (n, 3) and face normals (n, 3)."""
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    points, face = trimesh.sample.sample_surface(tm, n, seed=rng)
    return np.asarray(points), np.asarray(tm.face_normals[face])


def icp(src, dst, max_iter=100, tol=1e-5):
    """Scale-translation ICP, trees rebuilt on the moved points every iteration."""
    scale, shift = initial_scale_translation(src, dst)
    dst_tree = cKDTree(dst)
    best, prev = (scale, shift, np.inf), np.inf
    for _ in range(max_iter):
        moved = src * scale + shift
        d_sd, i_sd = dst_tree.query(moved, workers=1)
        d_ds, i_ds = cKDTree(moved).query(dst, workers=1)
        rms = np.sqrt((np.sum(d_sd ** 2) + np.sum(d_ds ** 2)) / (len(src) + len(dst)))
        if rms < best[2]:
            best = (scale, shift, rms)
        if prev - rms < tol:
            break
        prev = rms
        scale, shift = fit_scale_translation(np.concatenate([src, src[i_ds]]),
                                             np.concatenate([dst[i_sd], dst]))
        if not scale > 0:
            break
    return best[0], best[1]


def _inside(points, mesh):
    return igl.signed_distance(points, mesh.vertices, mesh.faces)[0] < 0


def baseline_sample(id, gt, pred, conv, sampler=trimesh_sampler) -> dict:
    """All metrics of one sample by the straightforward procedure (same names and units)."""
    surf = {}
    for who, side in (("gt", gt), ("pred", pred)):
        for part in ("hand", "obj"):
            rng = rng_for(conv.seed, f"hoeval/surface/{id}/{who}_{part}")
            surf[who, part] = sampler(getattr(side, part), conv.n_points, rng)
    scale, shift = icp(surf["pred", "hand"][0], surf["gt", "hand"][0], conv.icp_max_iter,
                       conv.icp_tol_m)
    out = {}
    for part in ("hand", "obj"):
        (g, gn), (p, pn) = surf["gt", part], surf["pred", part]
        p = p * scale + shift
        d_gp, i_gp = cKDTree(p).query(g, workers=1)
        d_pg, i_pg = cKDTree(g).query(p, workers=1)
        nn = S.NNDistances(d_gp ** 2, i_gp, d_pg ** 2, i_pg)
        out[f"cd_{part}_cm2"] = S.chamfer_cm2(nn.sq_gp, nn.sq_pg)
        for mm in S.FSCORE_THRESHOLDS_MM[part]:
            out[f"fs_{part}_{mm}mm"] = S.fscore(nn.sq_gp, nn.sq_pg, mm * 1e-3)
        out[f"cdl1_{part}_mm"] = S.chamfer_l1_mm(nn.sq_gp, nn.sq_pg)
        out[f"nc_{part}"] = S.normal_consistency(gn, pn, nn)
        out[f"iou_{part}"] = _iou(id, part, gt, pred, scale, shift, conv)
    out.update(_contact(pred, conv))
    out.update(_poses(gt, pred, conv))
    return out


def _iou(id, part, gt, pred, scale, shift, conv):
    g = getattr(gt, part)
    p = type(g)(getattr(pred, part).vertices * scale + shift, getattr(pred, part).faces)
    lo = np.minimum(p.vertices.min(0), g.vertices.min(0))
    hi = np.maximum(p.vertices.max(0), g.vertices.max(0))
    pts = rng_for(conv.seed, f"hoeval/iou/{id}/{part}").uniform(lo, hi, (conv.iou_points, 3))
    # The IoU convention is the generalised winding number (robust for open meshes).
    a, b = (np.abs(igl.fast_winding_number(m.vertices, m.faces, pts)) >= 0.5 for m in (p, g))
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def _contact(pred, conv):
    hand, obj = pred.hand, pred.obj
    min_sd = float(igl.signed_distance(hand.vertices, obj.vertices, obj.faces)[0].min())
    grid = aabb_intersection_grid(hand.vertices, obj.vertices, conv.voxel_size_m)
    count = int(np.count_nonzero(_inside(grid, hand) & _inside(grid, obj))) if len(grid) else 0
    return {"contact_ratio_pct": 100.0 if min_sd <= 0 else 0.0,
            "pen_depth_cm": 100.0 * (abs(min_sd) if min_sd <= 0 else 0.0),
            "intersect_vol_cm3": 1e6 * count * conv.voxel_size_m ** 3}


def _poses(gt, pred, conv):
    errors = joint_errors_m(pred.joints, gt.joints, conv.joints)
    return {"e_hand_cm": 100 * errors.mean(),
            "pa_mpjpe_cm": 100 * procrustes_errors_m(pred.joints, gt.joints).mean(),
            "auc_pck_0_5cm": pck_auc(errors, conv.pck_max_m),
            "e_obj_center_cm": 100 * center_error_m(pred.center, gt.center, conv.center),
            "e_obj_corners_cm": 100 * corner_error_m(pred.corners, gt.corners, conv.center)}
