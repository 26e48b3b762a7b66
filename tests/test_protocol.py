"""``--protocol gsdf`` against ``--protocol exact``: one analytic case per step that differs.

gSDF's released chain (its ``recon.py`` ICP and written meshes, ``tools/eval_contact.py``)
differs from the exact procedure in four steps; each test below has an answer known in closed
form under both protocols.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoeval.io import Mesh, Sample
from hoeval.metrics import Conventions, select
from hoeval.metrics.align import Similarity, initial_scale_translation, scale_translation_icp
from hoprep.geometry import farthest_surface_distance
from hoeval.metrics.contact import aabb_intersection_grid, winding_contact_measures
from hoeval.metrics.conventions import for_protocol
from hoprep.geometry.inside import InsideTest
from hoprep.geometry.nn import PointTree
from hoeval.score import score_sample
from hoprep.errors import HoprepError
from hoprep.geometry.sdf import MeshDistance, winding_number


def _box(lo, hi, subdivisions: int = 0) -> Mesh:
    """A closed, outward box mesh from ``lo`` to ``hi`` (metres)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    for _ in range(subdivisions):
        box = box.subdivide()
    return Mesh(np.asarray(box.vertices) + (lo + hi) / 2, np.asarray(box.faces, dtype=np.int64))


def _sample(hand: Mesh, obj: Mesh) -> Sample:
    return Sample(hand=hand, obj=obj)


def _contact(gt: Sample, pred: Sample, conv: Conventions) -> dict:
    values, _ = score_sample("s", gt, pred, conv, select(["contact"]))
    return values


# -- 1. ICP stop rule: RMS below 1 mm keeps the initialisation ------------------------------
def test_prediction_within_1mm_keeps_the_initialisation_under_gsdf():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(6000, 3))
    gt = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    # The same points, half of them pushed 0.8 mm outwards: RMS about 0.4 mm after the
    # centroid-and-radius initialisation, and an ICP that still moves.
    pred = gt * (1 + 0.016 * (gt[:, 0] > 0))[:, None] * 1.02 + [0.003, 0, 0]
    src, dst = PointTree(pred), PointTree(gt)
    conv = for_protocol("gsdf")
    init_scale, init_shift = initial_scale_translation(pred, gt)
    kept = scale_translation_icp(src, dst, conv.icp_max_iter, conv.icp_tol_m,
                                 conv.icp_stop_rms_m, conv.icp_keep)
    assert kept.rms_m < 1e-3 and kept.iterations == 1
    assert kept.scale == init_scale and np.array_equal(kept.shift, init_shift)
    exact = for_protocol("exact")
    moved = scale_translation_icp(src, dst, exact.icp_max_iter, exact.icp_tol_m,
                                  exact.icp_stop_rms_m, exact.icp_keep)
    assert moved.iterations > 1 and moved.scale != init_scale and moved.rms_m < kept.rms_m


# -- 2. Contact on the aligned meshes -------------------------------------------------------
HAND = _box([0.0, 0.0, 0.5], [0.04, 0.04, 0.54], subdivisions=3)   # 4 cm cube, 50 cm away
OBJ = _box([0.03, 0.01, 0.51], [0.08, 0.03, 0.53], subdivisions=3)  # enters the hand by 1 cm
# The hand vertex deepest in the object: x = 4 cm, 1 cm inside OBJ's x = 3 cm face; the
# y and z faces are at least 1 cm away from the hand's vertices within OBJ's extent.
GT_DEPTH_CM = 1.0


def _scaled(mesh: Mesh, s: float, c: np.ndarray) -> Mesh:
    return Mesh((mesh.vertices - c) * s + c, mesh.faces)


def test_depth_in_the_aligned_frame_is_exact_for_the_inverse_similarity():
    s, c = 0.7, HAND.vertices.mean(axis=0)
    hand, obj = _scaled(HAND, s, c), _scaled(OBJ, s, c)
    tests = InsideTest(hand.vertices, hand.faces), InsideTest(obj.vertices, obj.faces)

    def depth(p):
        upper = np.linalg.norm(p[:, None] - obj.vertices[None], axis=2).min(axis=1)
        return farthest_surface_distance(obj.vertices, obj.faces, p, upper)
    back = Similarity(1.0 / s, c - c / s)
    _, raw, _ = winding_contact_measures(hand.vertices, obj.vertices, *tests, depth, 0.005)
    _, aligned, _ = winding_contact_measures(hand.vertices, obj.vertices, *tests, depth, 0.005,
                                             frame=back)
    assert raw == pytest.approx(s * GT_DEPTH_CM / 100, rel=1e-12)
    assert aligned == pytest.approx(GT_DEPTH_CM / 100, rel=1e-12)


def test_scaled_prediction_gets_gt_depth_under_gsdf_and_s_times_it_under_exact():
    s, c = 0.7, HAND.vertices.mean(axis=0)
    gt = _sample(HAND, OBJ)
    pred = _sample(_scaled(HAND, s, c), _scaled(OBJ, s, c))
    gsdf = _contact(gt, pred, for_protocol("gsdf", n_points=20_000))
    exact = _contact(gt, pred, for_protocol("exact", n_points=20_000))
    assert exact["pen_depth_cm"] == pytest.approx(s * GT_DEPTH_CM, rel=1e-9)
    # The ICP recovers 1/s from independent samples of the two surfaces: to a fraction of
    # the point spacing (about 0.6 mm), far from the factor s = 0.7.
    assert gsdf["pen_depth_cm"] == pytest.approx(GT_DEPTH_CM, rel=0.01)
    assert gsdf["contact_ratio_pct"] == exact["contact_ratio_pct"] == 100.0


# -- 3. Volume gate -------------------------------------------------------------------------
def test_non_contact_pair_with_overlapping_voxels_has_zero_volume_under_gsdf():
    hand = _box([0.0, 0.0, 0.5], [0.04, 0.04, 0.54])            # 8 vertices only
    obj = _box([0.01, 0.01, 0.53], [0.03, 0.03, 0.56])          # pokes 1 cm into its top face
    assert not InsideTest(obj.vertices, obj.faces)(hand.vertices).any()   # no vertex inside
    gt = pred = _sample(hand, obj)
    exact = _contact(gt, pred, for_protocol("exact", align="none"))
    gsdf = _contact(gt, pred, for_protocol("gsdf", align="none"))
    assert exact["contact_ratio_pct"] == gsdf["contact_ratio_pct"] == 0.0
    # Grid points 0.5 cm apart inside both meshes exist (the 2 x 2 x 1 cm overlap).
    assert exact["intersect_vol_cm3"] > 0
    assert gsdf["intersect_vol_cm3"] == 0.0


# -- 4. Sign of a point of winding number -1 -------------------------------------------------
def test_winding_number_minus_one_is_outside_under_gsdf_and_inside_under_exact():
    outer = _box([-0.05, -0.05, 0.45], [0.05, 0.05, 0.55], subdivisions=2)
    inverted = Mesh(outer.vertices, outer.faces[:, ::-1].copy())   # faces turned inwards
    hand = _box([-0.01, -0.01, 0.49], [0.01, 0.01, 0.51], subdivisions=1)
    assert set(InsideTest(inverted.vertices, inverted.faces).winding_number(
        hand.vertices).tolist()) == {-1}
    gt = pred = _sample(hand, inverted)
    exact = _contact(gt, pred, for_protocol("exact", align="none"))
    gsdf = _contact(gt, pred, for_protocol("gsdf", align="none"))
    # exact: |w| >= 0.5, the hand is inside the object, 4 cm from its nearest face.
    assert exact["contact_ratio_pct"] == 100.0
    assert exact["pen_depth_cm"] == pytest.approx(5.0 - 1.0, rel=1e-12)
    # gsdf: libigl's (1 - 2w) d = 3 d > 0: outside, no contact, no volume (the gate).
    assert gsdf["contact_ratio_pct"] == 0.0 and gsdf["pen_depth_cm"] == 0.0
    assert gsdf["intersect_vol_cm3"] == 0.0


def test_libigl_depth_weights_a_doubly_covered_vertex_by_three():
    # Two coincident copies of the object: w = 2 inside, libigl's (1 - 2w) d = -3 d.
    v, f = OBJ.vertices, OBJ.faces
    twice = Mesh(np.concatenate([v, v]), np.concatenate([f, f + len(v)]))
    gt = pred = _sample(HAND, twice)
    exact = _contact(gt, pred, for_protocol("exact", align="none"))
    gsdf = _contact(gt, pred, for_protocol("gsdf", align="none"))
    assert exact["pen_depth_cm"] == pytest.approx(GT_DEPTH_CM, rel=1e-12)
    assert gsdf["pen_depth_cm"] == pytest.approx(3 * GT_DEPTH_CM, rel=1e-12)


# -- protocol records -------------------------------------------------------------------------
def test_protocol_presets_and_overrides():
    conv = for_protocol("gsdf", n_points=5000, voxel_size_m=None)
    assert conv.protocol == "gsdf" and conv.overridden() == ["n_points"]
    assert conv.icp_stop_rms_m == 1e-3 and conv.contact_frame == "aligned" and conv.volume_gate
    assert for_protocol("exact") == Conventions(protocol="exact")
    halo = for_protocol("halo")
    assert (halo.align, halo.n_points, halo.iou_points, halo.iou_inside) == (
        "none", 100_000, 100_000, "parity")
    with pytest.raises(HoprepError, match="protocol must be one of"):
        for_protocol("paper")


def test_float32_grid_is_gsdf_accumulation():
    a = np.array([[0.0, 0.0, 0.5], [0.04, 0.04, 0.54]])
    b = a + 0.013
    g32 = aabb_intersection_grid(a, b, 0.005, "float32")
    g64 = aabb_intersection_grid(a, b, 0.005)
    assert g32.shape == g64.shape
    x = np.float32(0.013 - 0.005)
    for _ in range(3):
        x = np.float32(x + np.float32(0.005))
    assert np.float64(x) in g32[:, 0]
    assert np.abs(g32 - g64).max() < 1e-6


@pytest.mark.parametrize("module", ["hoeval.metrics.conventions", "hoeval.score"])
def test_docstring_examples(module):
    import doctest
    import importlib
    result = doctest.testmod(importlib.import_module(module), extraglobs={"np": np})
    assert result.failed == 0 and result.attempted > 0


def test_icp_keep_last_after_the_iteration_cap_is_the_last_fit():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    gt = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    pred = gt * (1 + 0.3 * (gt[:, 0] > 0))[:, None] * 1.2 + [0.01, 0, 0]   # far: RMS > 1 mm
    src, dst = PointTree(pred), PointTree(gt)
    init = initial_scale_translation(pred, gt)
    one = scale_translation_icp(src, dst, 1, 1e-5, 1e-3, "last")
    # One fit ran and was kept, although the loop never measured it; its RMS is measured.
    assert one.iterations == 1 and one.scale != init[0]
    moved = pred * one.scale + one.shift
    sq_gp = PointTree(moved).query(gt)[0]
    sq_pg = dst.query(moved)[0]
    assert one.rms_m == pytest.approx(np.sqrt((sq_gp.sum() + sq_pg.sum()) / 6000), rel=1e-12)


def test_gsdf_scores_equal_with_one_or_two_workers(tmp_path):
    from conftest import gt_joints, hand_mesh, obj_mesh, write_gt, write_pred
    from hoeval.score import score
    ids = ["a", "b", "c"]
    gt = write_gt(tmp_path / "gt", ids)
    for k, i in enumerate(ids):
        v, f = hand_mesh(2)
        write_pred(tmp_path / "pred", i, ((v - v.mean(0)) * (0.8 + 0.1 * k) + v.mean(0), f),
                   obj_mesh(2), gt_joints(k))
    conv = for_protocol("gsdf", n_points=3000, iou_points=3000)
    one = score(tmp_path / "pred", gt, tmp_path / "w1", conv, workers=1, progress=False)
    two = score(tmp_path / "pred", gt, tmp_path / "w2", conv, workers=2, progress=False)
    assert one.csv_path.read_text() == two.csv_path.read_text()
    assert one.summary["protocol"] == "gsdf"


def test_gsdf_on_open_meshes_contact_and_iou_together_give_the_numbers_alone():
    # An open object (a tenth of its faces removed) and an open hand: the IoU's inside test
    # (libigl's fast winding number, built once per mesh) and the contact family's (the exact
    # one, as libigl's default signed distance) side by side. Contact and IoU together or the
    # IoU alone: the same IoU.
    hand = _box([0.0, 0.0, 0.5], [0.04, 0.04, 0.54], subdivisions=3)
    obj = _box([0.03, 0.01, 0.51], [0.08, 0.03, 0.53], subdivisions=3)
    open_obj = Mesh(obj.vertices, obj.faces[: int(0.9 * len(obj.faces))])
    open_hand = Mesh(hand.vertices, hand.faces[: len(hand.faces) - 20])
    gt, pred = _sample(hand, obj), _sample(open_hand, open_obj)
    conv = for_protocol("gsdf", n_points=3000, iou_points=3000)
    both, _ = score_sample("s", gt, pred, conv, select(["contact", "iou"]))
    alone, _ = score_sample("s", gt, pred, conv, select(["iou"]))
    assert InsideTest(open_obj.vertices, open_obj.faces).exact is False
    assert both["iou_hand"] == alone["iou_hand"] and both["iou_obj"] == alone["iou_obj"]
    assert both["contact_ratio_pct"] == 100.0 and both["pen_depth_cm"] > 0
    # libigl's depth on the open object: max over the hand vertices with w > 0.5 of (2w - 1) d,
    # with the exact winding number.
    raw, _ = score_sample("s", gt, pred, for_protocol("gsdf", align="none"), select(["contact"]))
    w = winding_number(open_obj.vertices, open_obj.faces, open_hand.vertices, exact=True)
    d = MeshDistance(open_obj.vertices, open_obj.faces).closest(open_hand.vertices)[0]
    inside = w > 0.5
    assert raw["pen_depth_cm"] == pytest.approx(100 * np.max((2 * w[inside] - 1) * d[inside]),
                                                rel=1e-9)


def test_one_default_protocol_for_the_class_the_function_and_the_cli():
    """``Conventions()``, ``for_protocol()``, ``score()`` and ``hoeval score`` share one default."""
    import inspect

    from cli.hoeval_main import build_parser
    from hoeval.metrics.conventions import DEFAULT_PROTOCOL, PROTOCOLS
    from hoeval.score import format_table, score

    assert Conventions() == for_protocol() == for_protocol(DEFAULT_PROTOCOL)
    assert Conventions().protocol == DEFAULT_PROTOCOL and Conventions().overridden() == []
    # A field given to the class is an override of the default protocol, as with for_protocol.
    assert Conventions(n_points=5000) == for_protocol(n_points=5000)
    assert Conventions(n_points=5000).overridden() == ["n_points"]
    assert Conventions(protocol="exact").inside_test == PROTOCOLS["exact"]["inside_test"]
    # Every protocol sets every field but the run's own.
    run_fields = {"seed", "pck_max_m", "protocol"}
    names = set(Conventions().as_dict()) - run_fields
    assert all(set(p) == names for p in PROTOCOLS.values())
    args = build_parser().parse_args(["score", "pred", "--gt", "gt"])
    assert args.protocol == DEFAULT_PROTOCOL
    # score()'s docstring names the same default, and a summary without a recorded protocol
    # is printed as such, not as one of the protocols.
    assert f"``{DEFAULT_PROTOCOL}`` protocol" in inspect.getdoc(score)
    conv = {**Conventions().as_dict(), "overridden": []}
    del conv["protocol"]
    table = format_table({"metrics": {}, "conventions": conv, "n_gt": 0,
                          "status_counts": {"ok": 0, "incomplete": 0, "error": 0}})
    assert "protocol=not recorded" in table



def test_score_table_numbers_share_one_format_per_row():
    from hoeval.score import format_table

    def rec(mean, median, lo, hi):
        return {"mean": mean, "median": median, "ci95": [lo, hi], "count": 5, "missing": 0}

    summary = {"metrics": {"cd_hand_cm2": rec(1.234e-5, 9.9e-6, 8e-6, 2.1e-5),
                           "e_hand_cm": rec(12.345, 11.0, 10.5, 14.25),
                           "fs_hand_5mm": rec(0.5, 0.5, None, None)},
               "conventions": {**Conventions(seed=3).as_dict(), "overridden": []},
               "n_gt": 5, "status_counts": {"ok": 5, "incomplete": 0, "error": 0}}
    table = format_table(summary)
    cd, e, fs = table.splitlines()[2:5]
    assert not any("e-" in row or "e+" in row for row in (cd, e, fs))
    assert cd.split()[1:3] == ["0.00001234", "0.00000990"]
    assert e.split()[1:3] == ["12.35", "11.00"]   # 4 significant digits for the row's largest
    assert fs.split()[1:4] == ["0.5000", "0.5000", "[-,"]
    assert "score seed=3" in table


def test_gsdf_scores_joints_in_the_camera_frame_as_its_evaluation_does():
    """gSDF's released evaluation: mean L2 of camera-frame joints; ``exact``: wrist-relative."""
    rng = np.random.default_rng(3)
    gt_j = np.array([0.0, 0.0, 0.5]) + rng.normal(scale=0.03, size=(21, 3))
    shift = np.array([0.006, -0.008, 0.0])          # 1 cm, the same for every joint
    gt, pred = Sample(joints=gt_j), Sample(joints=gt_j + shift)
    fams = select(["e_hand_cm"])
    gsdf, _ = score_sample("j", gt, pred, for_protocol("gsdf"), fams)
    exact, _ = score_sample("j", gt, pred, for_protocol("exact"), fams)
    assert gsdf["e_hand_cm"] == pytest.approx(1.0, abs=1e-12)
    assert exact["e_hand_cm"] == pytest.approx(0.0, abs=1e-12)
    assert for_protocol("gsdf", joints="wrist-relative").overridden() == ["joints"]


def test_libigl_inside_test_takes_the_exact_winding_number_on_open_meshes():
    """libigl's default signed distance sums every triangle's solid angle; so does the preset."""
    from hoeval.metrics.sample import SampleContext
    from hoprep.geometry.sdf import FastWindingNumber

    sphere = trimesh.creation.icosphere(3, radius=0.04)
    keep = sphere.triangles_center[:, 2] < 0.03          # a sphere with its cap cut off: open
    v, f = sphere.vertices + [0, 0, 0.5], sphere.faces[keep]
    obj = Mesh(np.asarray(v), np.asarray(f))
    ctx = SampleContext("o", Sample(), Sample(obj=obj), for_protocol("gsdf"))
    rng = np.random.default_rng(0)
    pts = np.array([0, 0, 0.5]) + rng.uniform(-0.05, 0.05, size=(4000, 3))
    w = ctx.winding("pred", "obj", pts)
    exact = winding_number(obj.vertices, obj.faces, pts, exact=True)
    np.testing.assert_allclose(w, exact, rtol=0, atol=1e-12)
    fast = FastWindingNumber(obj.vertices, obj.faces)(pts)
    assert np.abs(fast - exact).max() > 1e-6    # the approximation differs: the test can fail
