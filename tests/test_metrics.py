"""Metric families on analytic cases with exact answers (spheres, known transforms, arrays)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

import doctest

from hoeval.metrics import aggregate, align, contact, joints, objpose, surface, volume
from hoeval.metrics import metric_specs, select
from hoeval.metrics.aggregate import summarize
from hoeval.metrics.align import scale_translation_icp
from hoeval.metrics.contact import (aabb_intersection_grid, contact_measures, inside_mesh,
                                    intersection_volume_m3, min_signed_distance,
                                    penetration_depth_m)
from hoeval.metrics.joints import joint_errors_m, pck_auc, procrustes_errors_m
from hoeval.metrics.objpose import center_error_m, corner_error_m
from hoeval.metrics.surface import (chamfer_cm2, chamfer_l1_mm, fscore, nn_distances,
                                    normal_consistency)
from hoeval.metrics.volume import volumetric_iou
from hoprep.errors import HoprepError
from hoprep.geometry import nn
from hoprep.geometry.nn import PointTree
from hoprep.geometry.sdf import MeshDistance


def sphere_points(n: int, radius: float, seed: int, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Uniform points on a sphere (Gaussian directions), metres."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return np.asarray(center) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def trees(gt: np.ndarray, pred: np.ndarray):
    return PointTree(gt), PointTree(pred)


def test_concentric_spheres_chamfer_and_fscore():
    r1, r2 = 0.05, 0.045  # 5 cm and 4.5 cm: gap 0.5 cm
    gt, pred = trees(sphere_points(20000, r1, 0), sphere_points(20000, r2, 1))
    nn = nn_distances(gt, pred)
    expected = 2 * ((r1 - r2) * 100) ** 2  # cm^2
    assert chamfer_cm2(nn.sq_gp, nn.sq_pg) == pytest.approx(expected, rel=0.02)
    assert chamfer_l1_mm(nn.sq_gp, nn.sq_pg) == pytest.approx(5.0, rel=0.02)
    assert fscore(nn.sq_gp, nn.sq_pg, 0.004) == 0.0       # threshold below the gap
    assert fscore(nn.sq_gp, nn.sq_pg, 0.006) == 1.0       # above gap + point spacing


def test_identical_surfaces():
    pts = sphere_points(5000, 0.03, 2)
    nn = nn_distances(*trees(pts, pts))
    assert chamfer_cm2(nn.sq_gp, nn.sq_pg) == 0.0
    for t in (1e-4, 1e-3, 5e-3, 1e-2):
        assert fscore(nn.sq_gp, nn.sq_pg, t) == 1.0
    normals = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert normal_consistency(normals, normals, nn) == pytest.approx(1.0)
    # Orthogonal normals on the prediction: consistency 0.
    ortho = np.cross(normals, [0.0, 0.0, 1.0])
    ortho /= np.linalg.norm(ortho, axis=1, keepdims=True)
    assert normal_consistency(normals, ortho, nn) == pytest.approx(0.0, abs=1e-9)


def test_fscore_is_strict_and_zero_when_nothing_matches():
    sq = np.array([0.01 ** 2])
    assert fscore(sq, sq, 0.01) == 0.0           # d == t does not count (strict <)
    assert fscore(sq, sq, 0.0100001) == 1.0
    with pytest.raises(ValueError):
        fscore(sq, sq, 0.0)


def test_fscore_curve_equals_fscore_at_every_threshold():
    rng = np.random.default_rng(11)
    sq_gp, sq_pg = rng.exponential(1e-5, 3000), rng.exponential(3e-5, 2500)
    sq_gp[:50] = 0.005 ** 2          # exactly at a threshold: not counted (strict <)
    for thresholds in (surface.FSCORE_CURVE_MM, (5.0, 0.5, 1.0, 1.0, 20.0)):
        curve = surface.fscore_curve(sq_gp, sq_pg, thresholds)
        expected = [fscore(sq_gp, sq_pg, mm * 1e-3) for mm in thresholds]
        np.testing.assert_array_equal(curve, expected)
        for mm, value in zip(thresholds, curve):   # the definition, written out in numpy
            r, p = np.mean(sq_gp < (mm * 1e-3) ** 2), np.mean(sq_pg < (mm * 1e-3) ** 2)
            assert value == 2 * p * r / (p + r)
    assert np.all(np.diff(surface.fscore_curve(sq_gp, sq_pg)) >= 0)
    far = np.ones(10)
    np.testing.assert_array_equal(surface.fscore_curve(far, far, (1.0, 2.0)), [0.0, 0.0])
    sq_gp[7] = np.nan                 # counted below no threshold, as np.mean(sq < t2) does
    np.testing.assert_array_equal(surface.fscore_curve(sq_gp, sq_pg, (0.5, 5.0)),
                                  [fscore(sq_gp, sq_pg, mm * 1e-3) for mm in (0.5, 5.0)])


def test_transformed_query_equals_tree_on_transformed_points():
    pts, q = sphere_points(3000, 0.05, 3), sphere_points(2000, 0.05, 4)
    s, t = 1.3, np.array([0.01, -0.02, 0.03])
    sq_a, idx_a = PointTree(pts).query(q, s, t)
    sq_b, idx_b = PointTree(pts * s + t).query(q)
    np.testing.assert_array_equal(idx_a, idx_b)
    np.testing.assert_allclose(sq_a, sq_b, rtol=1e-12, atol=1e-18)


def test_fit_over_matches_equals_the_fit_over_gathered_pairs():
    rng = np.random.default_rng(12)
    src = sphere_points(3000, 0.05, 13) * [1.0, 0.7, 0.5]
    dst = src * 1.1 + [0.01, 0.0, -0.02] + rng.normal(0, 1e-3, src.shape)
    idx_sd, idx_ds = rng.integers(0, 3000, 3000), rng.integers(0, 3000, 3000)
    scale, shift = align.fit_matched(src, dst, idx_sd, idx_ds)
    p, q = np.concatenate([src, src[idx_ds]]), np.concatenate([dst[idx_sd], dst])
    pc, qc = p - p.mean(axis=0), q - q.mean(axis=0)
    ref_scale = np.sum(pc * qc) / np.sum(pc * pc)          # the closed form, in numpy
    ref_shift = q.mean(axis=0) - ref_scale * p.mean(axis=0)
    assert align.fit_scale_translation(p, q)[0] == pytest.approx(ref_scale, rel=1e-13)
    assert scale == pytest.approx(ref_scale, rel=1e-13)
    np.testing.assert_allclose(shift, ref_shift, rtol=0, atol=1e-15)
    # exact pairs: the transform itself
    scale, shift = align.fit_matched(src, dst, np.arange(3000), np.arange(3000))
    assert scale == pytest.approx(1.1, rel=1e-2)


@pytest.mark.parametrize("scale,shift", [(1.25, (0.02, -0.01, 0.03)), (0.8, (0.0, 0.05, 0.0))])
def test_icp_recovers_scale_and_shift(scale, shift):
    # A non-symmetric shape (ellipsoid), so the alignment has one right answer.
    gt = sphere_points(4000, 1.0, 5) * [0.05, 0.03, 0.02]
    pred = (gt - shift) / scale        # gt = scale * pred + shift
    sim = scale_translation_icp(PointTree(pred), PointTree(gt))
    assert sim.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(sim.shift, shift, atol=1e-10)
    nn = nn_distances(PointTree(gt), PointTree(pred), sim.scale, sim.shift)
    assert chamfer_cm2(nn.sq_gp, nn.sq_pg) < 1e-12
    # The ICP's own matching at its result is exactly what nn_distances computes.
    for field in ("sq_gp", "idx_gp", "sq_pg", "idx_pg"):
        np.testing.assert_array_equal(getattr(sim.matches, field), getattr(nn, field))


def test_icp_on_independent_samples_of_the_same_surface():
    gt = sphere_points(8000, 1.0, 6) * [0.05, 0.03, 0.02]
    pred = (sphere_points(8000, 1.0, 7) * [0.05, 0.03, 0.02] - 0.01) / 1.1
    sim = scale_translation_icp(PointTree(pred), PointTree(gt))
    assert sim.scale == pytest.approx(1.1, rel=0.01)
    np.testing.assert_allclose(sim.shift, [0.01] * 3, atol=5e-4)
    assert 1 <= sim.iterations <= 100


def test_joint_errors_hand_made():
    gt = np.arange(63, dtype=float).reshape(21, 3) * 0.01
    shifted = gt + [0.03, 0.04, 0.0]                  # 5 cm translation
    assert joint_errors_m(shifted, gt, "absolute").mean() == pytest.approx(0.05)
    assert joint_errors_m(shifted, gt, "wrist-relative").max() == pytest.approx(0.0)
    moved_tip = gt.copy()
    moved_tip[20] += [0.0, 0.0, 0.021]                # one joint off by 2.1 cm
    assert joint_errors_m(moved_tip, gt).mean() == pytest.approx(0.001)
    with pytest.raises(ValueError):
        joint_errors_m(gt, gt, "bogus")


def test_pa_mpjpe_invariant_to_similarity_and_nonzero_for_shape_change():
    rng = np.random.default_rng(8)
    gt = rng.normal(size=(21, 3)) * 0.03
    angle = 0.7
    rot = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0],
                    [0, 0, 1]])
    assert procrustes_errors_m(1.7 * gt @ rot.T + [0.1, 0.2, 0.5], gt).max() < 1e-12
    noisy = gt + rng.normal(size=gt.shape) * 0.005
    pa = procrustes_errors_m(noisy, gt).mean()
    assert 0 < pa < joint_errors_m(noisy, gt, "absolute").mean()


def test_pck_auc():
    assert pck_auc(np.zeros(21)) == 1.0
    assert pck_auc(np.full(21, 0.06)) == 0.0
    # Errors uniform in [0, 5 cm]: PCK(t) = t / 5 cm, area 1/2.
    assert pck_auc(np.linspace(0, 0.05, 10001)) == pytest.approx(0.5, abs=1e-3)


def test_object_pose_errors():
    gt_c, pred_c = np.array([0.0, 0.0, 0.5]), np.array([0.03, 0.04, 0.5])
    assert center_error_m(pred_c, gt_c) == pytest.approx(0.05)
    # Wrist-relative: the same 5 cm offset on both wrists cancels the error.
    assert center_error_m(pred_c, gt_c, "wrist-relative", np.array([0.03, 0.04, 0.4]),
                          np.array([0.0, 0.0, 0.4])) == pytest.approx(0.0)
    with pytest.raises(ValueError):
        center_error_m(pred_c, gt_c, "wrist-relative")
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T * 0.1
    off = corners.copy()
    off[0] += [0.08, 0.0, 0.0]
    assert corner_error_m(off, corners) == pytest.approx(0.01)


def _sphere_mesh(radius, center, subdivisions=4):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices) + center, np.asarray(mesh.faces, dtype=np.int64)


def test_overlapping_spheres_contact():
    r, d = 0.02, 0.03                                   # 2 cm spheres, centers 3 cm apart
    va, fa = _sphere_mesh(r, [0.0, 0.0, 0.0])
    vb, fb = _sphere_mesh(r, [d, 0.0, 0.0])
    min_sd = min_signed_distance(va, MeshDistance(vb, fb))
    assert min_sd < 0
    assert penetration_depth_m(min_sd) == pytest.approx(2 * r - d, rel=0.01)  # 1 cm overlap
    h = 0.001
    lens = math.pi * (4 * r + d) * (2 * r - d) ** 2 / 12.0
    volume = intersection_volume_m3(MeshDistance(va, fa), MeshDistance(vb, fb), h)
    # Grid quantisation: a shell of about one voxel over the lens surface (~2 pi r h_lens).
    assert volume == pytest.approx(lens, rel=0.06)
    # The fused single-query version gives the same two numbers; an open object too.
    assert contact_measures(MeshDistance(va, fa), MeshDistance(vb, fb), h) == (min_sd, volume)
    open_b = MeshDistance(vb, fb[5:])
    assert contact_measures(MeshDistance(va, fa), open_b, h) == (
        min_signed_distance(va, open_b), intersection_volume_m3(MeshDistance(va, fa), open_b, h))


def test_winding_contact_measures_equal_the_signed_distance_definition():
    from hoeval.metrics.contact import winding_contact_measures
    from hoprep.geometry import farthest_surface_distance
    from hoprep.geometry.inside import InsideTest
    r, h = 0.02, 0.002
    va, fa = _sphere_mesh(r, [0.0, 0.0, 0.0], 3)
    for d, open_obj in ((0.03, False), (0.03, True), (0.05, False)):
        vb, fb = _sphere_mesh(r, [d, 0.0, 0.0], 3)
        fb = fb[5:] if open_obj else fb
        hand, obj = MeshDistance(va, fa), MeshDistance(vb, fb)
        min_sd, volume = contact_measures(hand, obj, h)
        asked = []

        def depth_of(p):
            asked.append(len(p))
            return farthest_surface_distance(vb, fb, p, np.linalg.norm(p - vb[0], axis=1))
        touching, depth, vol = winding_contact_measures(
            va, vb, InsideTest(va, fa), InsideTest(vb, fb), depth_of, h)
        assert touching == (min_sd <= 0) and vol == volume
        assert depth == pytest.approx(penetration_depth_m(min_sd), abs=1e-12)
        # Distances are asked only for the hand vertices inside the object, if any.
        assert asked == ([] if d == 0.05 else [int(np.sum(obj.signed_distance(va).distance < 0))])


def _all_face_distances(v, f, pts):
    """(N, F) exact distance of every point to every face (the brute-force reference)."""
    from hoprep.geometry import TriangleTable
    table = TriangleTable(v, f)
    n = len(pts)
    faces = np.tile(np.arange(len(f)), n)
    _, _, off = table.closest(np.ascontiguousarray(np.repeat(pts, len(f), axis=0).T), faces)
    return np.sqrt(off[0] ** 2 + off[1] ** 2 + off[2] ** 2).reshape(n, len(f))


def test_farthest_surface_distance_is_the_exact_maximum():
    from hoprep.geometry import farthest_surface_distance
    # A box of half-sizes (0.03, 0.02, 0.01): a point's depth is its distance to the nearest
    # face plane, exactly.
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.02))
    v, f = np.asarray(box.vertices), np.asarray(box.faces, dtype=np.int64)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (200, 3)) * [0.029, 0.019, 0.009]
    depth = np.min(np.abs(np.abs(pts) - [0.03, 0.02, 0.01]), axis=1)
    far = np.max(np.linalg.norm(pts[:, None] - v[None], axis=2), axis=1)   # any vertex bounds it
    got = farthest_surface_distance(v, f, pts, far)
    assert got == pytest.approx(depth.max(), abs=1e-15)
    # Against every face of a finer mesh (a sphere), with loose and with tight bounds.
    vs, fs = _sphere_mesh(0.02, [0.0, 0.0, 0.0], 3)
    pts = rng.normal(size=(40, 3)) * 0.006
    exact = _all_face_distances(vs, fs, pts).min(axis=1)
    assert farthest_surface_distance(vs, fs, pts, exact + 0.05) == exact.max()
    assert farthest_surface_distance(vs, fs, pts, exact) == exact.max()
    # Points at the centre of the sphere are almost equally far from every face: more
    # candidate pairs than the brute force takes (the BVH path).
    centre = rng.normal(size=(5, 3)) * 1e-4
    d = _all_face_distances(vs, fs, centre).min(axis=1).max()
    assert farthest_surface_distance(vs, fs, centre, np.full(5, 0.03)) == pytest.approx(
        d, abs=1e-12)
    # A bound below the true distance finds no face: the point still gets its distance.
    assert farthest_surface_distance(vs, fs, pts[:1], exact[:1] * 0.5) == pytest.approx(
        exact[0], abs=1e-12)


def test_disjoint_spheres_no_contact():
    va, fa = _sphere_mesh(0.02, [0.0, 0.0, 0.0], 3)
    vb, fb = _sphere_mesh(0.02, [0.05, 0.0, 0.0], 3)
    min_sd = min_signed_distance(va, MeshDistance(vb, fb))
    assert min_sd == pytest.approx(0.01, rel=0.01)
    assert penetration_depth_m(min_sd) == 0.0
    assert intersection_volume_m3(MeshDistance(va, fa), MeshDistance(vb, fb), 0.005) == 0.0
    assert len(aabb_intersection_grid(va, vb, 0.005)) == 0


def test_aabb_grid_padding():
    a = np.array([[0.0, 0, 0], [1, 1, 1]])
    grid = aabb_intersection_grid(a, a + 0.5, 0.5)
    assert grid.min(axis=0).tolist() == [0.0] * 3 and grid.max(axis=0).tolist() == [1.5] * 3


def test_volumetric_iou_of_shifted_spheres():
    r, d = 0.02, 0.02
    va, fa = _sphere_mesh(r, [0.0, 0.0, 0.0], 3)
    vb, fb = _sphere_mesh(r, [d, 0.0, 0.0], 3)
    lens = math.pi * (4 * r + d) * (2 * r - d) ** 2 / 12.0
    ball = 4 / 3 * math.pi * r ** 3
    expected = lens / (2 * ball - lens)
    a, b = MeshDistance(va, fa), MeshDistance(vb, fb)
    box_a, box_b = (np.stack([v.min(0), v.max(0)]) for v in (va, vb))
    rng = np.random.default_rng(0)
    iou = volumetric_iou(box_a, lambda p: inside_mesh(a, p), box_b, lambda p: inside_mesh(b, p),
                         40000, rng)      # above WINDING_BATCH: the winding-number path
    assert iou == pytest.approx(expected, abs=0.02)
    small = volumetric_iou(box_a, lambda p: inside_mesh(a, p), box_b,
                           lambda p: inside_mesh(b, p), 8000, rng)   # the sign path
    assert small == pytest.approx(expected, abs=0.03)
    assert volumetric_iou(box_a, lambda p: inside_mesh(a, p), box_a,
                          lambda p: inside_mesh(a, p), 2000, rng) == 1.0


def test_inside_mesh_open_mesh_uses_winding_number():
    va, fa = _sphere_mesh(0.02, [0.0, 0.0, 0.0], 3)
    open_mesh = MeshDistance(va, fa[10:])          # a few faces removed: not watertight
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.005, 0.003, -0.002]])
    assert inside_mesh(open_mesh, pts).tolist() == [True, False, True]


def test_summarize_counts_missing_and_is_seeded():
    vals = np.r_[np.linspace(0, 1, 50), [np.nan] * 3]
    a, b = summarize(vals, 0, "m"), summarize(vals, 0, "m")
    assert a == b
    assert a["count"] == 50 and a["missing"] == 3
    assert a["ci95"][0] < a["mean"] < a["ci95"][1]
    assert summarize(vals, 1, "m")["ci95"] != a["ci95"]
    empty = summarize([np.nan], 0, "m")
    assert empty["mean"] is None and empty["missing"] == 1


@pytest.mark.parametrize("module", [aggregate, align, contact, joints, nn, objpose, surface,
                                    volume])
def test_docstring_examples(module):
    result = doctest.testmod(module, extraglobs={"np": np})
    assert result.failed == 0 and result.attempted > 0


def test_registry():
    specs = metric_specs()
    for name in ("cd_hand_cm2", "fs_obj_10mm", "e_hand_cm", "pa_mpjpe_cm", "auc_pck_0_5cm",
                 "e_obj_corners_cm", "contact_ratio_pct", "intersect_vol_cm3", "iou_obj",
                 "cdl1_hand_mm", "nc_obj"):
        assert name in specs
    assert len(specs) == 20
    assert [f.name for f in select(["fs_hand_1mm"])] == ["surface"]
    assert {f.name for f in select(["hand_joints", "nc_hand"])} == {"hand_joints", "surface_halo"}
    with pytest.raises(HoprepError, match="unknown metric"):
        select(["cd_foot"])
