"""hoeval report: the ray-cast renderer, the gallery, the single-run page, a real score run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from hoeval.report import build_leaderboard, build_report, load_run
from hoeval.report.gallery import gallery_figure, sample_meshes, select_samples
from hoeval.report.render import HAND_RGB, View, fit_view, render
from conftest import two_runs, write_sphere_box_gt


def test_render_sphere_silhouette_area_and_shading():
    r = 0.05
    s = trimesh.creation.icosphere(4, radius=r)
    s.apply_translation([0.01, -0.02, 0.6])
    view = View(x0=0.01 - 0.1, y0=-0.02 - 0.1, pixel_m=0.2 / 200, z0=0.0, width=200, height=200)
    img = render([(s.vertices, s.faces)], [HAND_RGB], view)
    assert img.shape == (200, 200, 3) and img.dtype == np.uint8
    covered = (img != 255).any(axis=2)
    disk = math.pi * r ** 2 / 0.2 ** 2   # orthographic silhouette of a sphere: a disk
    assert covered.mean() == pytest.approx(disk, rel=0.02)
    assert covered[100, 100] and not covered[2, 2] and not covered[100, 180]
    gray = img.astype(float).mean(axis=2)
    # The light comes from up-left of the viewer: the up-left rim is brighter than down-right.
    assert gray[100 - 30, 100 - 30] > gray[100 + 30, 100 + 30] + 20
    blank = render([], [], view)
    assert (blank == 255).all()


def test_fit_view_frames_all_meshes():
    a = trimesh.creation.box([0.02, 0.02, 0.02])
    b = trimesh.creation.box([0.02, 0.02, 0.02])
    b.apply_translation([0.1, 0.05, 0.3])
    view = fit_view([(a.vertices, a.faces), (b.vertices, b.faces)], size=64, margin=0.1)
    side = 0.12 * 1.2
    assert view.pixel_m * 64 == pytest.approx(side)
    assert view.x0 < -0.01 and view.x0 + side > 0.11 and view.z0 < -0.01
    img = render([(a.vertices, a.faces), (b.vertices, b.faces)], [HAND_RGB, HAND_RGB], view)
    assert (img != 255).any(axis=2).sum() > 2 * (0.02 / view.pixel_m) ** 2 * 0.8


def test_gallery_selects_best_and_worst_and_renders(tmp_path):
    a, b, base, _ = two_runs(tmp_path, n=8, meshes=True)
    run = load_run(a)
    metric, picks = select_samples(run, k=2)
    order = np.argsort(base["cd_hand_cm2"])
    assert metric == "cd_hand_cm2"
    assert [p["id"] for p in picks] == [f"{order[0]:08d}", f"{order[1]:08d}",
                                        f"{order[-1]:08d}", f"{order[-2]:08d}"]
    meshes = sample_meshes(run, picks[0]["id"])
    assert all(meshes[s][p] is not None for s in ("pred", "gt") for p in ("hand", "obj"))
    png, info = gallery_figure(run, k=2, size=48)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(info["samples"]) == 4
    assert info["samples"][0]["missing"] == []
    # Remove one predicted hand: the sample is still shown, the part listed as missing.
    (run.run_dir.parent / "runA_pred" / "sdf_mesh" / f"{picks[0]['id']}_hand.ply").unlink()
    png, info = gallery_figure(run, k=2, size=48)
    assert info["samples"][0]["missing"] == ["pred hand"] and png is not None


def test_build_report_single_run(tmp_path):
    a, _, _, _ = two_runs(tmp_path, n=6, meshes=True, curve=True)
    record = build_report(a, published="obman", n_boot=200, gallery_k=1, progress=False)
    page = (a / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == 3   # distributions, curve, gallery
    assert (a / "report_distributions.png").exists() and (a / "report_gallery_runA.png").exists()
    assert record["significance"]["comparisons"] == [] and len(record["rows"]) == 6
    assert json.loads((a / "report.json").read_text())["kind"] == "report"
    # One run: no paired comparison is announced; the caption says what the picture shows.
    assert "paired bootstrap" not in page.lower()
    assert "prediction above, ground truth below" in page


def _gt_export(root, ids):
    """The flat GT layout (also read by hoeval): spheres as hands, boxes as objects, with annotations."""
    write_sphere_box_gt(root, ids)
    anns = []
    for i, sid in enumerate(ids):
        joints = np.array([0.01 * i, 0.0, 0.5]) + np.linspace(0, 0.04, 63).reshape(21, 3)
        corners = trimesh.creation.box([0.05, 0.04, 0.05]).vertices[:8] + [0.01 * i + 0.06, 0.01, 0.52]
        anns.append({"id": i, "image_id": i, "file_name": sid, "hand_joints_3d": joints.tolist(),
                     "obj_center_3d": [0.01 * i + 0.06, 0.01, 0.52], "obj_corners_3d": corners.tolist()})
    (root / "annotations.json").write_text(json.dumps({"images": [], "annotations": anns}))
    (root / "ids.json").write_text(json.dumps(ids))
    (root / "gt_info.json").write_text(json.dumps({"dataset": "obman", "split": "test",
                                                  "annotations": "annotations.json", "ids": "ids.json"}))
    return anns


def _prediction(root, gt, ids, anns, scale, joint_err_m):
    for sid, ann in zip(ids, anns):
        for part in ("hand", "obj"):
            mesh = trimesh.load(gt / f"mesh_{part}" / f"{sid}.obj", process=False)
            c = mesh.vertices.mean(axis=0)
            mesh.vertices = c + scale * (mesh.vertices - c)
            (root / "sdf_mesh").mkdir(parents=True, exist_ok=True)
            mesh.export(root / "sdf_mesh" / f"{sid}_{part}.ply")
        (root / "hand_pose").mkdir(exist_ok=True)
        joints = np.array(ann["hand_joints_3d"]) + joint_err_m
        joints[0] = ann["hand_joints_3d"][0]
        (root / "hand_pose" / f"{sid}.json").write_text(json.dumps({"joints": joints.tolist()}))
        (root / "obj_pose").mkdir(exist_ok=True)
        (root / "obj_pose" / f"{sid}.json").write_text(json.dumps({"center": ann["obj_center_3d"]}))
    return root


def test_leaderboard_over_real_score_runs(tmp_path):
    from hoeval.metrics import Conventions
    from hoeval.score import score

    ids = [f"{i:04d}" for i in range(4)]
    gt = tmp_path / "gt"
    anns = _gt_export(gt, ids)
    conv = Conventions(align="none", n_points=2000, protocol="exact")
    outs = []
    for name, scale, err in (("close", 1.02, 0.002), ("far", 1.25, 0.01)):
        pred = _prediction(tmp_path / name, gt, ids, anns, scale, err)
        outs.append(tmp_path / f"{name}_eval")
        score(pred, gt, outs[-1], conventions=conv, metrics=["surface", "hand_joints", "object_pose"],
              progress=False)
    record = build_leaderboard(outs, tmp_path / "lb", n_boot=300, gallery_k=1, progress=False)
    close, far = record["rows"]
    summary = json.loads((outs[0] / "summary.json").read_text())
    assert close["values"]["cd_hand_cm2"]["value"] == summary["metrics"]["cd_hand_cm2"]["median"]
    assert close["values"]["cd_hand_cm2"]["best"] and not far["values"]["cd_hand_cm2"]["best"]
    assert close["values"]["e_hand_cm"]["value"] == pytest.approx(0.2 * 20 / 21 * math.sqrt(3))
    comp = record["significance"]["comparisons"][0]
    assert (comp["run"], comp["baseline"], comp["n_common"]) == ("far", "close", 4)  # run_name = pred dir
    assert comp["metrics"]["cd_hand_cm2"]["verdict"] == "worse"
    assert comp["metrics"]["e_hand_cm"]["verdict"] == "worse"
    assert record["figures"]["galleries"][close["name"]]["file"] is not None


def test_gallery_and_page_on_a_real_export_gt_tree(tmp_path_factory, synth_obman, mano_root):
    """The gallery reads the GT meshes where ``hoprep export-gt`` put them (``data/test/...``)."""
    from hoeval.io import read_gt_index
    from hoeval.metrics import Conventions
    from hoeval.score import score
    from hoprep.datasets import open_dataset
    from hoprep.datasets.export import export_ground_truth
    from hoprep.geometry import read_obj

    gt = tmp_path_factory.mktemp("gallery_gt")
    export_ground_truth(open_dataset("obman", synth_obman, "test", mano_root=mano_root), gt,
                        progress=False)
    index = read_gt_index(gt)
    assert index.mesh_dir("mesh_hand") != gt / "mesh_hand" and not (gt / "mesh_hand").exists()
    pred = tmp_path_factory.mktemp("gallery_pred")
    (pred / "sdf_mesh").mkdir()
    for sid in index.ids:
        for part in ("hand", "obj"):
            v, f = read_obj(index.mesh_dir(f"mesh_{part}") / f"{sid}.obj")
            trimesh.Trimesh(v * 1.0 + [0.002, 0, 0], f, process=False).export(
                pred / "sdf_mesh" / f"{sid}_{part}.ply")
    run_dir = pred / "eval"
    score(pred, gt, run_dir, conventions=Conventions(n_points=2000), metrics=["surface"],
          progress=False)
    run = load_run(run_dir)
    picks = select_samples(run, k=1)[1]
    meshes = sample_meshes(run, picks[0]["id"])
    assert all(meshes["gt"][p] is not None for p in ("hand", "obj"))
    view = fit_view([m for d in meshes.values() for m in d.values()], size=48)
    gt_image = render([meshes["gt"]["hand"], meshes["gt"]["obj"]], [HAND_RGB, HAND_RGB], view)
    assert (gt_image != 255).any(axis=2).mean() > 0.05   # the ground-truth row is not blank
    png, info = gallery_figure(run, k=1, size=48)
    assert png is not None and all(s["missing"] == [] for s in info["samples"])
    # A GT mesh that disappears is listed on the page, the rest is still drawn.
    worst = info["samples"][-1]["id"]
    (index.mesh_dir("mesh_obj") / f"{worst}.obj").unlink()
    build_report(run_dir, n_boot=100, gallery_k=1, progress=False)
    page = (run_dir / "report.html").read_text()
    assert f"{worst}: gt obj" in page and "meshes not found or not readable" in page
