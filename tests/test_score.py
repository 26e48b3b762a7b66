"""``hoeval score`` end to end on predictions made by perturbing a ground truth.

The GT directory is written here in the ``hoprep export-gt`` layout (docs/architecture.md)
from analytic meshes: an ellipsoid "hand" and a sphere "object", so the expected values are
known in closed form.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from hoeval.metrics import Conventions
from hoeval.metrics.surface import FSCORE_CURVE_MM, fscore, fscore_curve
from hoeval.report.plots import fscore_curves
from hoeval.report.runs import load_run
from hoeval.score import score
from conftest import (OBJ_CENTER, OBJ_RADIUS, box_corners, gt_joints, hand_mesh, obj_mesh, read_rows,
                      write_gt, write_pred)


def sampling_floor_cm2(mesh, n: int) -> float:
    """Chamfer between two independent n-point samplings of one surface of area A.

    For uniform points of density n / A the squared distance to the nearest one has mean
    A / (pi n) (2-D Poisson process); the Chamfer sums two directions.
    """
    area_cm2 = trimesh.Trimesh(*mesh, process=False).area * 1e4
    return 2 * area_cm2 / (math.pi * n)


def similarity(mesh, scale, shift):
    return np.asarray(mesh[0]) * scale + shift, mesh[1]


CONV = Conventions(n_points=4000, iou_points=4000, voxel_size_m=0.005, protocol="exact")


# -- the perturbation run ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def perturbed(tmp_path_factory):
    """GT of 4 ids and predictions: exact, similarity-moved, partly deleted, and none."""
    base = tmp_path_factory.mktemp("perturbed")
    gt = write_gt(base / "gt", ["a_exact", "b_moved", "c_partial", "d_none"])
    pred = base / "pred"
    hand, obj = hand_mesh(), obj_mesh()
    corners = box_corners(OBJ_CENTER, OBJ_RADIUS)
    write_pred(pred, "a_exact", hand, obj, gt_joints(0), OBJ_CENTER, corners)
    s, t = 1.1, np.array([0.005, 0.0, -0.01])
    moved_joints = gt_joints(1) + [0.01, 0.0, 0.0]          # 1 cm everywhere: 0 wrist-relative
    write_pred(pred, "b_moved", similarity(hand, s, t), similarity(obj, s, t), moved_joints,
               OBJ_CENTER + [0.0, 0.02, 0.0], suffix=".obj")
    one_off = gt_joints(2)
    one_off[20] += [0.0, 0.021, 0.0]                         # 2.1 cm on one joint
    write_pred(pred, "c_partial", hand=hand, joints=one_off)  # no object mesh, no object pose
    return gt, pred


@pytest.fixture(scope="module")
def perturbed_result(perturbed):
    gt, pred = perturbed
    return score(pred, gt, None, CONV, workers=1, progress=False)


def test_expected_values(perturbed_result):
    rows = {r["id"]: r for r in perturbed_result.rows}
    a, b, c, d = rows["a_exact"], rows["b_moved"], rows["c_partial"], rows["d_none"]
    # Identical meshes, independent samples: CD at the sampling floor, F@5mm 1.
    floor_hand = sampling_floor_cm2(hand_mesh(), CONV.n_points)
    floor_obj = sampling_floor_cm2(obj_mesh(), CONV.n_points)
    assert a["cd_hand_cm2"] == pytest.approx(floor_hand, rel=0.15)
    assert a["cd_obj_cm2"] == pytest.approx(floor_obj, rel=0.15)
    assert a["fs_hand_5mm"] == 1.0 and a["fs_obj_10mm"] == 1.0 and a["fs_obj_5mm"] == 1.0
    assert a["e_hand_cm"] == 0.0 and a["e_obj_center_cm"] == 0.0 and a["e_obj_corners_cm"] == 0.0
    assert a["auc_pck_0_5cm"] == 1.0 and a["iou_hand"] > 0.97 and a["nc_obj"] > 0.99
    # Moved by a similarity: the hand's ICP transform undoes it for both parts.
    assert b["cd_hand_cm2"] == pytest.approx(floor_hand, rel=0.15)
    assert b["cd_obj_cm2"] == pytest.approx(floor_obj, rel=0.15) and b["fs_obj_5mm"] == 1.0
    assert b["e_hand_cm"] == pytest.approx(0.0, abs=1e-9)
    assert b["e_obj_center_cm"] == pytest.approx(2.0)
    assert math.isnan(b["e_obj_corners_cm"]) and "pred corners: missing" in b["status"]
    # One joint 2.1 cm off: mean over 21 joints 0.1 cm; object items missing, not dropped.
    assert c["e_hand_cm"] == pytest.approx(0.1)
    assert c["cd_hand_cm2"] == pytest.approx(floor_hand, rel=0.15)
    for name in ("cd_obj_cm2", "fs_obj_5mm", "e_obj_center_cm", "contact_ratio_pct", "iou_obj"):
        assert math.isnan(c[name])
    assert "pred obj_mesh: missing" in c["status"] and "pred center: missing" in c["status"]
    assert all(math.isnan(d[n]) for n in d if n not in ("id", "status"))
    assert a["status"] == "ok"
    # Contact: the sphere touches the ellipsoid's top (y = 2 cm vs 4.5 - 3 = 1.5 cm): inside.
    assert a["contact_ratio_pct"] == 100.0 and a["pen_depth_cm"] == pytest.approx(0.5, rel=0.05)


def test_summary_counts(perturbed_result):
    summary = perturbed_result.summary
    m = summary["metrics"]
    assert summary["n_gt"] == 4
    assert m["cd_hand_cm2"]["count"] == 3 and m["cd_hand_cm2"]["missing"] == 1
    assert m["cd_obj_cm2"]["count"] == 2 and m["cd_obj_cm2"]["missing"] == 2
    assert m["e_hand_cm"]["mean"] == pytest.approx(0.1 / 3)
    assert m["contact_ratio_pct"]["mean_missing_as_no_contact"] == pytest.approx(
        m["contact_ratio_pct"]["mean"] * m["contact_ratio_pct"]["count"] / 4)
    assert set(summary["failures"]) == {"b_moved", "c_partial", "d_none"}
    assert summary["conventions"]["align"] == "scale-translation"
    assert summary["conventions"]["seed"] == 0 and summary["version"]
    assert {f["name"] for f in summary["families"]} >= {"surface", "contact", "iou"}
    on_disk = json.loads(perturbed_result.summary_path.read_text())
    assert on_disk["metrics"]["e_hand_cm"]["count"] == 3
    assert set(read_rows(perturbed_result.csv_path)) == {"a_exact", "b_moved", "c_partial",
                                                         "d_none"}


def test_align_none_on_a_shift(tmp_path):
    """A 0.5 cm shift, no alignment: a sphere's CD is 2 |t|^2 / 3 (E[(t.n)^2] = |t|^2/3)."""
    gt = write_gt(tmp_path / "gt", ["s"])
    t = np.array([0.005, 0.0, 0.0])
    write_pred(tmp_path / "pred", "s", similarity(hand_mesh(), 1.0, t),
               similarity(obj_mesh(), 1.0, t))
    conv = Conventions(align="none", n_points=20000, protocol="exact")
    res = score(tmp_path / "pred", gt, tmp_path / "out", conv, metrics=["surface"],
                progress=False)
    row = res.rows[0]
    assert row["cd_obj_cm2"] == pytest.approx(2 * 0.5 ** 2 / 3, rel=0.1)
    aligned = score(tmp_path / "pred", gt, tmp_path / "out2", Conventions(n_points=20000, protocol="exact"),
                    metrics=["surface"], progress=False).rows[0]
    assert aligned["cd_obj_cm2"] < 0.2 * row["cd_obj_cm2"]


def test_reproducible_with_one_or_two_workers(perturbed, tmp_path):
    gt, pred = perturbed
    one = score(pred, gt, tmp_path / "w1", CONV, workers=1, progress=False)
    two = score(pred, gt, tmp_path / "w2", CONV, workers=2, progress=False)
    assert one.csv_path.read_bytes() == two.csv_path.read_bytes()
    other_seed = Conventions(**{**CONV.as_dict(), "seed": 1})
    three = score(pred, gt, tmp_path / "s1", other_seed, workers=1, progress=False)
    assert three.csv_path.read_bytes() != one.csv_path.read_bytes()


def test_object_gets_the_hands_transform(tmp_path):
    """Only the object moved: the hand's ICP (identity) leaves it moved; per-part fixes it."""
    gt = write_gt(tmp_path / "gt", ["o"])
    write_pred(tmp_path / "pred", "o", hand_mesh(), similarity(obj_mesh(), 1.2, [0.0, 0.01, 0.0]))
    rows = {}
    for align in ("scale-translation", "scale-translation-per-part"):
        conv = Conventions(align=align, n_points=4000, protocol="exact")
        rows[align] = score(tmp_path / "pred", gt, tmp_path / align, conv, metrics=["surface"],
                            progress=False).rows[0]
    floor_obj = sampling_floor_cm2(obj_mesh(), 4000)
    assert rows["scale-translation-per-part"]["cd_obj_cm2"] == pytest.approx(floor_obj, rel=0.15)
    assert rows["scale-translation"]["cd_obj_cm2"] > 10 * floor_obj
    assert rows["scale-translation"]["cd_hand_cm2"] == pytest.approx(
        rows["scale-translation-per-part"]["cd_hand_cm2"])


# -- the F-score curve of summary.json (read by hoeval report's curve plot) ---------------------

def test_curve_is_the_fscore_at_each_threshold():
    # GT points at 1, 3 mm from the prediction, predicted points at 2 mm from the GT.
    sq_gp, sq_pg = np.array([1e-6, 9e-6]), np.array([4e-6])
    curve = fscore_curve(sq_gp, sq_pg, [0.5, 1.0, 1.5, 2.5, 3.5])
    # recall 0, 0, .5, .5, 1 (strict <); precision 0, 0, 0, 1, 1
    assert curve.tolist() == [0.0, 0.0, 0.0, pytest.approx(2 / 3), 1.0]
    assert len(FSCORE_CURVE_MM) == 40 and FSCORE_CURVE_MM[0] == 0.5 and FSCORE_CURVE_MM[-1] == 20


def test_summary_curve(perturbed_result):
    summary, metrics = perturbed_result.summary, perturbed_result.summary["metrics"]
    block = summary["fscore_curve"]
    assert set(block) == {"hand", "obj"}
    for part, table in (("hand", (1, 5)), ("obj", (5, 10))):
        thr, mean = np.array(block[part]["thresholds_mm"]), np.array(block[part]["mean"])
        assert thr.tolist() == list(FSCORE_CURVE_MM) and mean.shape == (40,)
        assert np.all(np.diff(mean) >= 0) and 0 <= mean[0] and mean[-1] <= 1
        assert block[part]["count"] == metrics[f"fs_{part}_{table[0]}mm"]["count"]
        for mm in table:   # the table's F-scores are points of the curve
            k = FSCORE_CURVE_MM.index(mm)
            assert mean[k] == pytest.approx(metrics[f"fs_{part}_{mm}mm"]["mean"], rel=1e-12)
    # The moved sample is scored after alignment, the exact one is exact: the curve rises
    # from a low value at 0.5 mm (4,000 points: spacing ~1 mm on the hand) to 1.
    assert block["hand"]["mean"][0] < 0.9 and block["hand"]["mean"][-1] == 1.0


def test_report_reads_the_curve(perturbed_result):
    on_disk = json.loads(perturbed_result.summary_path.read_text())
    assert on_disk["fscore_curve"]["obj"]["mean"] == perturbed_result.summary["fscore_curve"][
        "obj"]["mean"]
    curves = fscore_curves(load_run(perturbed_result.summary_path.parent))
    assert set(curves) == {"hand", "obj"} and curves["hand"][0][9] == 5.0


def test_fscore_curve_matches_fscore_on_random_distances():
    rng = np.random.default_rng(3)
    sq_gp, sq_pg = rng.uniform(0, 4e-4, 500), rng.uniform(0, 4e-4, 700)
    curve = fscore_curve(sq_gp, sq_pg)
    assert np.all(np.diff(curve) >= 0)
    assert curve[FSCORE_CURVE_MM.index(10)] == fscore(sq_gp, sq_pg, 10 * 1e-3)


def test_shared_winding_queries_give_the_same_numbers():
    """Contact and IoU share the predicted meshes' winding-number calls: same numbers."""
    from hoeval.io import Mesh, Sample
    from hoeval.metrics import select
    from hoeval.metrics.sample import SampleContext
    from hoeval.score import score_sample
    from hoprep.geometry.sdf import contains, winding_number
    gt, pred = Sample(), Sample()
    gt.hand, gt.obj = Mesh(*hand_mesh()), Mesh(*obj_mesh())
    s, t = 1.05, np.array([0.002, 0.001, -0.003])
    pred.hand, pred.obj = (Mesh(*similarity(hand_mesh(), s, t)),
                           Mesh(*similarity(obj_mesh(), s, t + [0.0, 0.003, 0.0])))
    together, _ = score_sample("x", gt, pred, CONV)
    alone = {**score_sample("x", gt, pred, CONV, select(["contact"]))[0],
             **score_sample("x", gt, pred, CONV, select(["iou"]))[0]}
    names = ("contact_ratio_pct", "pen_depth_cm", "intersect_vol_cm3", "iou_hand", "iou_obj")
    assert [together[n] for n in names] == [alone[n] for n in names]
    assert together["contact_ratio_pct"] == 100.0 and 0.5 < together["iou_obj"] < 1.0
    # Closed meshes: the exact winding number, equal to libigl's on these sets.
    ctx = SampleContext("x", gt, pred, CONV)
    assert ctx.inside_test("pred", "obj").exact
    probe = pred.hand.vertices[:50]
    queries = ctx.iou_samples("obj").pred_query
    for pts in (probe, queries):
        assert np.array_equal(ctx.inside("pred", "obj", pts),
                              contains(pred.obj.vertices, pred.obj.faces, pts))
    # An open predicted object: libigl's fast winding number, its hierarchy built once per
    # mesh; contact and IoU together give the numbers they give alone.
    pred.obj = Mesh(pred.obj.vertices, pred.obj.faces[4:])
    together, _ = score_sample("x", gt, pred, CONV)
    alone = {**score_sample("x", gt, pred, CONV, select(["contact"]))[0],
             **score_sample("x", gt, pred, CONV, select(["iou"]))[0]}
    assert [together[n] for n in names] == [alone[n] for n in names]
    ctx = SampleContext("x", gt, pred, CONV)
    assert not ctx.inside_test("pred", "obj").exact
    queries = ctx.iou_samples("obj").pred_query
    assert np.array_equal(ctx.inside("pred", "obj", probe),
                          contains(pred.obj.vertices, pred.obj.faces, probe))
    fast = ctx.inside_test("pred", "obj")._fast
    assert np.array_equal(ctx.inside("pred", "obj", queries),
                          contains(pred.obj.vertices, pred.obj.faces, queries))
    assert fast is not None and ctx.inside_test("pred", "obj")._fast is fast  # built once
    # The libigl convention's winding numbers: exact on the open mesh too, as libigl's
    # default signed distance computes them.
    np.testing.assert_allclose(ctx.winding("pred", "obj", queries),
                               winding_number(pred.obj.vertices, pred.obj.faces, queries, exact=True),
                               rtol=0, atol=1e-12)
