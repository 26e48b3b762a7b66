"""DexYCB reader on the synthetic benchmark: agreement with what the generator wrote, the
toolkit's split rules and gSDF's selection, repeatability, streaming, damaged samples."""

from __future__ import annotations

import json
import os
import shutil
import tracemalloc

import numpy as np
import pytest
import yaml
from scipy.spatial.distance import cdist

from hoprep.datasets import open_dataset
from hoprep.datasets.record import record_arrays
from hoprep.datasets.transforms import apply_transform, box_corners
from hoprep.mano import TIP_VERTEX_IDS, ManoLayer, load_mano
from hoprep.synth.dexycb import camera_rig
from hoprep.synth.ycb import ycb_mesh

TIP_JOINTS = [4, 8, 12, 16, 20]  # thumb, index, middle, ring, little tips in the 21-joint order


def _labels(record):
    with np.load(record.mask_path) as npz:
        return {k: np.array(npz[k]) for k in npz.files}


def test_records_match_the_generator(synth_dexycb, mano_root):
    ds = open_dataset("dexycb", synth_dexycb, "train", mano_root=mano_root, right_only=False)
    records = list(ds.iter_records())
    assert not ds.failures, next(iter(ds.failures.values()))
    assert len(records) == len(ds.ids()) > 0
    assert {r.hand_side for r in records} == {"right", "left"}
    rig = camera_rig(0, 0, 2)
    for r in records[::3]:
        lab = _labels(r)
        meta = yaml.safe_load((r.image_path.parent.parent / "meta.yml").read_text())
        grasp = meta["ycb_grasp_ind"]
        assert r.extra["ycb_id"] == meta["ycb_ids"][grasp]
        assert np.abs(r.joints_3d - lab["joint_3d"][0]).max() < 1e-6
        assert np.abs(r.joints_2d - lab["joint_2d"][0]).max() < 1e-6
        # MANO fingertips are vertices: the rebuilt hand must carry the generator's tips.
        tips = r.hand_verts[list(TIP_VERTEX_IDS[r.hand_side])]
        assert np.abs(tips - lab["joint_3d"][0][TIP_JOINTS]).max() < 1e-6
        model = load_mano(mano_root, r.hand_side)
        assert np.array_equal(r.hand_faces, model.faces_closed)
        again = ManoLayer(model, use_pca=False, flat_hand_mean=True)(
            r.hand_pose[None], betas=r.hand_shape[None], trans=r.hand_trans[None]).vertices[0]
        assert np.abs(again - r.hand_verts).max() < 1e-9
        rest, faces = ycb_mesh(r.extra["ycb_id"])
        pose_y = lab["pose_y"][grasp].astype(np.float64)
        assert np.abs(r.obj_verts - apply_transform(pose_y, rest)).max() < 1e-6
        assert np.array_equal(r.obj_faces, faces)
        off = (rest.min(axis=0) + rest.max(axis=0)) / 2
        want_rest = box_corners(rest.min(axis=0), rest.max(axis=0), "trimesh") - off
        assert np.abs(r.obj_rest_corners_3d - want_rest).max() < 1e-6
        assert np.abs(r.obj_center_3d - apply_transform(pose_y, off[None])[0]).max() < 1e-6
        assert np.abs(r.obj_corners_3d - apply_transform(pose_y, want_rest + off)).max() < 1e-6
        assert np.allclose(r.obj_transform[:3, :3], pose_y[:, :3])
        assert np.abs(r.cam_K - rig[r.extra["serial"]]["K"]).max() < 1e-6
        assert r.image_size == (480, 640)


def test_s0_split_and_indexing(synth_dexycb, mano_root):
    # 3 subjects x 5 sequences x 2 cameras x 10 frames; left hands: subject 1 seq 0, subject 2 seq 1.
    def ids(split, **kw):
        return open_dataset("dexycb", synth_dexycb, split, mano_root=mano_root, **kw).ids()

    train = ids("train", contact_filter=False)
    assert len(train) == 10 * 2 * 2  # 10 right-hand sequences with i % 5 != 4, frames 0 and 5
    assert len(ids("train", right_only=False)) == 12 * 2 * 2
    assert len(ids("train", frame_step=1)) == 10 * 2 * 10
    val = ids("val")
    assert {v.split("_")[0] for v in val} == {"1", "2"} and len(val) == 2 * 2 * 2
    test = ids("test", contact_filter=False)
    assert {t.split("_")[0] for t in test} == {"3"} and len(test) == 2 * 2
    # s1: test subjects 7 and 8 are not on disk (not an error); train subjects 0-5 and 9.
    assert ids("test", setup="s1") == []
    assert len(ids("train", setup="s1")) == 13 * 2 * 2
    # Toolkit flat index: sequence -> camera -> frame, 10 frames per camera.
    ds = open_dataset("dexycb", synth_dexycb, "test", mano_root=mano_root, contact_filter=False)
    recs = {r.id: r for r in ds.iter_records()}
    serials = sorted({r.extra["serial"] for r in recs.values()})
    for r in recs.values():
        assert r.index == serials.index(r.extra["serial"]) * 10 + r.extra["frame"]
        assert r.id == f"3_{r.extra['sequence']}_{r.extra['serial']}_{r.extra['frame']}"


def test_test_time_contact_filter(synth_dexycb, mano_root):
    all_recs = list(open_dataset("dexycb", synth_dexycb, "test", mano_root=mano_root,
                                 contact_filter=False).iter_records())
    near = {r.id for r in all_recs if cdist(r.obj_verts, r.hand_verts).min() <= 0.005}
    assert 0 < len(near) < len(all_recs)  # the synthetic test split has both kinds
    ds = open_dataset("dexycb", synth_dexycb, "test", mano_root=mano_root)  # on by default
    assert set(ds.ids()) == near
    assert ds.skipped.get("far_object", 0) == len(all_recs) - len(near)


def test_split_file_with_toolkit_indices(synth_dexycb, mano_root, tmp_path):
    ds = open_dataset("dexycb", synth_dexycb, "val", mano_root=mano_root)
    rec = next(ds.iter_records())
    split_file = tmp_path / "val_s0.json"
    split_file.write_text(json.dumps([f"{rec.index:08d}", "00099999", rec.id]))
    ds2 = open_dataset("dexycb", synth_dexycb, "val", mano_root=mano_root, split_file=split_file)
    assert [r.id for r in ds2.iter_records()] == [rec.id, rec.id]
    assert len(ds2.failures) == 1 and str(split_file) in next(iter(ds2.failures.values()))


def test_reading_twice_identical_and_streaming(synth_dexycb, mano_root):
    def read():
        return open_dataset("dexycb", synth_dexycb, "val", mano_root=mano_root)

    a, b = list(read().iter_records()), list(read().iter_records())
    for ra, rb in zip(a, b):
        for (key, va), vb in zip(record_arrays(ra).items(), record_arrays(rb).values()):
            assert (np.array_equal(va, vb) and va.dtype == vb.dtype) if isinstance(va, np.ndarray) \
                else va == vb, key
    ds = read()
    ids = ds.ids()
    for _ in ds.iter_records(ids):
        pass
    tracemalloc.start()
    try:
        for _ in ds.iter_records(ids):
            pass
        after_one, _ = tracemalloc.get_traced_memory()
        assert sum(1 for _ in ds.iter_records(ids * 2)) == 2 * len(ids)
        after_three, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after_three - after_one < 100_000  # one record holds > 100 kB of meshes


@pytest.fixture()
def dex_copy(synth_dexycb, tmp_path):
    """A copy of the synthetic root made of symlinks; damage replaces one link by a file."""
    return shutil.copytree(synth_dexycb, tmp_path / "dexycb", copy_function=os.symlink)


def _replace(path, data: bytes):
    path.unlink()
    path.write_bytes(data)


def _val_layout(root):
    seq = sorted((root / "20200709-subject-01").iterdir())[4]
    cam = min(p for p in seq.iterdir() if p.is_dir())
    return seq, cam


@pytest.mark.parametrize("damage", ["truncated npz", "missing labels", "unreadable image",
                                    "mesh without faces", "NaN vertex", "missing meta.yml"])
def test_damaged_sample_fails_alone(dex_copy, mano_root, damage):
    ids = open_dataset("dexycb", dex_copy, "val", mano_root=mano_root).ids()
    seq, cam = _val_layout(dex_copy)
    labels, image = cam / "labels_000000.npz", cam / "color_000000.jpg"
    meta = yaml.safe_load((seq / "meta.yml").read_text())
    model = dex_copy / "models" / _model_name(dex_copy, meta) / "textured_simple.obj"
    first = f"1_{seq.name}_{cam.name}_0"
    if damage == "truncated npz":
        _replace(labels, labels.read_bytes()[:500])
        lost, where, problem = [first], labels, "not a readable npz"
    elif damage == "missing labels":
        labels.unlink()
        lost, where, problem = [first], labels, "file not found"
    elif damage == "unreadable image":
        _replace(image, b"\x00" * 64)
        lost, where, problem = [first], image, "not a readable image"
    elif damage in ("mesh without faces", "NaN vertex"):
        lines = model.read_text().splitlines(True)
        text = ("".join(l for l in lines if not l.startswith("f ")) if damage == "mesh without faces"
                else "v nan 0 0\n" + "".join(lines))
        _replace(model, text.encode())
        lost = [i for i in ids if i.startswith(f"1_{seq.name}_")]  # all grasp this model
        where, problem = model, "no faces" if damage == "mesh without faces" else "NaN"
    else:
        (seq / "meta.yml").unlink()
        lost, where, problem = [i for i in ids if i.startswith(f"1_{seq.name}_")], seq / "meta.yml", \
            "file not found"
    ds = open_dataset("dexycb", dex_copy, "val", mano_root=mano_root)
    read = [r.id for r in ds.iter_records()]
    assert read == [i for i in ids if i not in lost] and len(read) > 0
    # One failure per broken sample; an unreadable meta.yml fails its whole sequence, once.
    expect = [f"1_{seq.name}"] if damage == "missing meta.yml" else lost
    assert sorted(ds.failures) == sorted(expect)
    for msg in ds.failures.values():
        assert str(where) in msg and problem in msg and "\n" not in msg


def _model_name(root, meta):
    from hoprep.datasets.dexycb import YCB_CLASSES

    return YCB_CLASSES[meta["ycb_ids"][meta["ycb_grasp_ind"]]]


def test_pairs_of_a_sequence_and_camera_run_as_one_group(synth_dexycb, mano_root, tmp_path):
    from hoprep.pipeline.config import BuildOptions
    from hoprep.pipeline.task import PairTask

    opts = BuildOptions("dexycb", str(synth_dexycb), "train", str(tmp_path), mano_root=str(mano_root),
                        dataset_options=(("setup", "s0"),))
    ds = open_dataset("dexycb", synth_dexycb, "train", setup="s0", mano_root=mano_root)
    ids = ds.ids()
    groups = PairTask(opts).order(ids)
    assert sorted(i for g in groups for i in g) == sorted(ids)
    records = {i: ds.read(i) for i in ids}
    for group in groups:
        # one camera of one sequence: one grasped object
        assert len({(records[i].extra["sequence"], records[i].extra["serial"]) for i in group}) == 1
        assert len({records[i].extra["ycb_id"] for i in group}) == 1
    assert len(groups) == len({(r.extra["sequence"], r.extra["serial"]) for r in records.values()})
