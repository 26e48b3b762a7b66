"""``hoprep export-gt``: the ground-truth layout hoeval reads, from the synthetic benchmark."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from cli.hoprep_main import main
from hoprep.crop import project
from hoprep.datasets import open_dataset
from hoprep.datasets.export import build_annotation
from hoprep.geometry.meshio import read_obj

ANN_KEYS = {"id", "image_id", "file_name", "bbox", "fx", "fy", "cx", "cy", "hand_joints_3d",
            "hand_joints_2d", "hand_poses", "hand_shapes", "hand_trans", "hand_side",
            "obj_transform", "obj_center_3d", "obj_corners_3d", "obj_rest_corners_3d", "image_size"}


def _json(path):
    return json.loads(path.read_text())


def test_obman_export_matches_records_and_reads_in_hoeval(synth_obman, mano_root, tmp_path):
    out = tmp_path / "gt"
    rc = main(["export-gt", "obman", str(synth_obman), "--split", "test", "--out", str(out),
               "--mano-root", str(mano_root), "--no-progress"])
    assert rc == 0
    records = {r.id: r for r in open_dataset("obman", synth_obman, "test",
                                             mano_root=mano_root).iter_records()}
    extras = out / "hoprep" / "obman_test"
    info = _json(extras / "gt_info.json")
    assert info["dataset"] == "obman" and info["split"] == "test" and info["n_samples"] == len(records)
    assert _json(extras / "gt_ids.json") == sorted(records) and _json(extras / "gt_failures.json") == {}
    coco = _json(out / "obman_test.json")  # gSDF's names: obman_STAGE.json, data/STAGE/mesh_*
    # gSDF's split file: the annotation ids as 8-digit strings, read with int()
    split = _json(out / "splits" / f"test_{len(records)}p.json")
    assert sorted(int(i) for i in split) == sorted(a["id"] for a in coco["annotations"])
    assert [im["file_name"] for im in coco["images"]] == [a["file_name"] for a in coco["annotations"]]
    for ann in coco["annotations"]:
        r = records[ann["file_name"]]
        assert set(ann) == ANN_KEYS
        assert ann["id"] == ann["image_id"] == int(r.id) and ann["bbox"] == [0, 0, 256, 256]
        assert (ann["fx"], ann["fy"], ann["cx"], ann["cy"]) == (480, 480, 128, 128)
        assert ann["hand_side"] == 1 and len(ann["hand_poses"]) == 48 and ann["hand_shapes"] == [0.0] * 10
        assert np.allclose(ann["hand_joints_3d"], r.joints_3d, atol=0)
        assert np.allclose(ann["obj_corners_3d"], r.obj_corners_3d, atol=0)
        for part, verts, faces in (("hand", r.hand_verts, r.hand_faces), ("obj", r.obj_verts, r.obj_faces)):
            v, f = read_obj(out / "data" / "test" / f"mesh_{part}" / f"{r.id}.obj")
            assert np.abs(v - verts).max() < 1e-8 and np.array_equal(f, faces)
        assert (out / "data" / "test" / "rgb" / f"{r.id}.jpg").is_file()  # gSDF's test loader reads it
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]  # atomic writes left nothing
    from hoeval.io import load_gt_sample, read_gt_index

    index = read_gt_index(out)
    sample = load_gt_sample(index, index.ids[0])
    assert not sample.problems and sample.hand.vertices.shape == (778, 3)


def test_dexycb_export_with_a_damaged_sample(synth_dexycb, mano_root, tmp_path, capsys):
    root = shutil.copytree(synth_dexycb, tmp_path / "dexycb", copy_function=os.symlink)
    ids = open_dataset("dexycb", root, "val", mano_root=mano_root).ids()
    subject, date, time, serial, frame = ids[0].split("_")
    labels = next(root.glob(f"*-subject-0{subject}")) / f"{date}_{time}" / serial / f"labels_{int(frame):06d}.npz"
    data = labels.read_bytes()
    labels.unlink()
    labels.write_bytes(data[: len(data) // 3])
    out = tmp_path / "gt"
    rc = main(["export-gt", "dexycb", str(root), "--split", "val", "--out", str(out),
               "--mano-root", str(mano_root), "--no-progress"])
    assert rc == 1  # one sample failed (docs/conventions.md, exit codes)
    err = capsys.readouterr().err
    assert err.count("skipped") == 1 and str(labels) in err
    extras = out / "hoprep" / "dexycb_val_s0"
    failures = _json(extras / "gt_failures.json")
    assert list(failures) == [ids[0]] and str(labels) in failures[ids[0]]
    assert _json(extras / "gt_ids.json") == sorted(ids[1:])
    coco = _json(out / "dexycb_val_s0.json")
    assert all((out / "data" / "mesh_data" / "mesh_hand" / f"{i}.obj").is_file() for i in ids[1:])
    for ann in coco["annotations"]:
        assert set(ann) == ANN_KEYS | {"ycb_id"}
        x0, y0, w, h = ann["bbox"]
        # gSDF's box: square, and it holds the joints and the projected object corners.
        K = np.array([[ann["fx"], 0, ann["cx"]], [0, ann["fy"], ann["cy"]], [0, 0, 1]])
        pts = np.vstack([ann["hand_joints_2d"], project(K, np.array(ann["obj_corners_3d"]))])
        assert np.isclose(w, h) and (pts >= [x0, y0]).all() and (pts <= [x0 + w, y0 + h]).all()
        assert ann["image_size"] == [480, 640]
    assert _json(extras / "gt_info.json")["n_failures"] == 1


def test_build_annotation_is_json_ready(synth_obman, mano_root):
    rec = next(open_dataset("obman", synth_obman, "val", mano_root=mano_root).iter_records())
    ann = json.loads(json.dumps(build_annotation(rec)))
    assert ann["file_name"] == rec.id and np.allclose(ann["obj_transform"], rec.obj_transform)


@pytest.mark.parametrize("argv, message", [
    (["export-gt", "nope", ".", "--out", "x"], "unknown dataset"),
    (["export-gt", "obman", "{root}", "--setup", "s1", "--out", "x"], "--setup is for dexycb only"),
    (["export-gt", "obman", "{root}", "--dataset-option", "setup=s1", "--out", "x"], "unknown option"),
])
def test_cli_user_errors_are_one_line(argv, message, synth_obman, capsys):
    argv = [a.format(root=synth_obman) for a in argv]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
