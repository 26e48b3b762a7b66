"""ObMan reader on the synthetic benchmark: exact agreement with what the generator wrote,
repeatability, streaming, and one clear failure per damaged sample."""

from __future__ import annotations

import json
import pickle
import shutil
import tracemalloc
import types

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hoprep.datasets import open_dataset
from hoprep.geometry.meshio import read_obj
from hoprep.datasets.record import record_arrays
from hoprep.datasets.transforms import apply_transform, box_corners
from hoprep.errors import InputError
from hoprep.mano import load_mano
from hoprep.synth.camera import OBMAN_K
from hoprep.synth.shapes import object_mesh

FLIP = np.array([1.0, -1.0, -1.0])


def _meta(root, split, sid):
    with open(root / split / "meta" / f"{sid}.pkl", "rb") as f:
        return pickle.load(f)  # our own generator's file: plain pickle is fine in a test


@pytest.fixture()
def obman_copy(synth_obman, tmp_path):
    """A private copy of the synthetic root, to damage."""
    return shutil.copytree(synth_obman, tmp_path / "obman")


def test_records_match_the_generator(synth_obman, mano_root):
    ds = open_dataset("obman", synth_obman, "train", mano_root=mano_root)
    faces_closed = load_mano(mano_root, "right").faces_closed
    records = list(ds.iter_records())
    assert [r.id for r in records] == ds.ids() and len(records) >= 5 and not ds.failures
    for r in records:
        m = _meta(synth_obman, "train", r.id)
        assert r.index == int(r.id) and r.dataset == "obman" and r.hand_side == "right"
        assert np.abs(r.hand_verts - m["verts_3d"] * FLIP).max() < 1e-6
        assert np.array_equal(r.hand_faces, faces_closed)
        assert np.abs(r.joints_3d - m["coords_3d"] * FLIP).max() < 1e-6
        assert np.abs(r.joints_2d - m["coords_2d"]).max() < 1e-6
        # The generator's hand_pose / hand_trans are camera-frame MANO values: the Procrustes
        # wrist rotation and the fitted translation must give them back.
        assert np.abs(r.hand_pose - np.asarray(m["hand_pose"])).max() < 1e-5
        assert np.abs(r.hand_trans - np.asarray(m["hand_trans"])).max() < 1e-6
        assert r.extra["hand_fit_rmse_m"] < 1e-6
        # Object: the generator's analytic description, meshed by the generator, moved by the
        # record's rigid transform, is the record's mesh (same vertex set; order may differ).
        rest, _ = object_mesh(r.extra["synth_object"])
        posed = apply_transform(r.obj_transform, rest)
        assert len(posed) == len(r.obj_verts)
        assert cKDTree(posed).query(r.obj_verts)[0].max() < 1e-6
        assert cKDTree(r.obj_verts).query(posed)[0].max() < 1e-6
        rot = r.obj_transform[:3, :3]
        assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(rot), 1)
        assert np.abs(r.obj_center_3d - np.asarray(m["affine_transform"])[:3, 3] * FLIP).max() < 1e-6
        want_rest = box_corners(rest.min(axis=0), rest.max(axis=0), "obman")
        assert np.abs(r.obj_rest_corners_3d - want_rest).max() < 1e-6
        assert np.abs(r.obj_corners_3d - apply_transform(r.obj_transform, want_rest)).max() < 1e-6
        assert np.array_equal(r.cam_K, OBMAN_K) and r.image_size == (256, 256)
        assert r.image_path.is_file() and r.mask_path.is_file()


def test_reading_twice_gives_identical_records(synth_obman, mano_root):
    a = list(open_dataset("obman", synth_obman, "test", mano_root=mano_root).iter_records())
    b = list(open_dataset("obman", synth_obman, "test", mano_root=mano_root).iter_records())
    assert len(a) == len(b) > 0
    for ra, rb in zip(a, b):
        for (key, va), vb in zip(record_arrays(ra).items(), record_arrays(rb).values()):
            if isinstance(va, np.ndarray):
                assert va.dtype == vb.dtype and np.array_equal(va, vb), key
            elif key != "extra":
                assert va == vb, key


def test_iteration_streams(synth_obman, mano_root):
    ds = open_dataset("obman", synth_obman, "test", mano_root=mano_root)
    ids = ds.ids()
    assert isinstance(ds.iter_records(), types.GeneratorType)
    for _ in ds.iter_records(ids):  # warm the bounded caches (MANO layers, recent meshes)
        pass
    tracemalloc.start()
    try:
        for _ in ds.iter_records(ids):
            pass
        after_one, _ = tracemalloc.get_traced_memory()
        count = sum(1 for _ in ds.iter_records(ids * 3))
        after_four, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # Keeping the 2 * len(ids) extra records would hold > 100 kB each (hand + object mesh).
    assert count == 3 * len(ids)
    assert after_four - after_one < 100_000


def test_split_file_and_missing_listed_id(synth_obman, mano_root, tmp_path):
    ids = open_dataset("obman", synth_obman, "train", mano_root=mano_root).ids()
    split_file = tmp_path / "train_2.json"
    split_file.write_text(json.dumps([ids[2], "09999999", ids[0]]))
    ds = open_dataset("obman", synth_obman, "train", mano_root=mano_root, split_file=split_file)
    assert [r.id for r in ds.iter_records()] == [ids[2], ids[0]]
    msg = ds.failures["09999999"]
    assert str(split_file) in msg and "09999999.pkl" in msg and "\n" not in msg


def test_shapenet_root_option_and_pkl_cache(obman_copy, mano_root, tmp_path):
    ref = open_dataset("obman", obman_copy, "test", mano_root=mano_root).ids()
    moved = shutil.move(obman_copy / "ShapeNetCore.v2", tmp_path / "shapenet")
    # Without ROOT/ShapeNetCore.v2 the stored (relative) obj_path is used: now missing.
    ds = open_dataset("obman", obman_copy, "test", mano_root=mano_root)
    assert list(ds.iter_records()) == [] and set(ds.failures) == set(ref)
    assert all("file not found" in m for m in ds.failures.values())
    ds = open_dataset("obman", obman_copy, "test", mano_root=mano_root, shapenet_root=moved)
    rec = ds.read(ref[0])
    # A model_normalized.pkl cache next to the OBJ is read instead of the OBJ.
    obj = moved / rec.extra["class_id"] / rec.extra["sample_id"] / "models" / "model_normalized.obj"
    verts, faces = read_obj(obj)
    with open(obj.with_suffix(".pkl"), "wb") as f:
        pickle.dump({"vertices": verts.astype(np.float32), "faces": faces}, f)
    obj.unlink()
    again = open_dataset("obman", obman_copy, "test", mano_root=mano_root,
                         shapenet_root=moved).read(ref[0])
    assert np.array_equal(again.obj_faces, rec.obj_faces)
    assert np.abs(again.obj_verts - rec.obj_verts).max() < 1e-6


def _model_of(root, sid):
    m = _meta(root, "test", sid)
    return root / m["obj_path"]


_DAMAGE = {
    "missing meta": lambda root, sid: (root / "test" / "meta" / f"{sid}.pkl").unlink(),
    "truncated pickle": lambda root, sid: _truncate(root / "test" / "meta" / f"{sid}.pkl"),
    "unreadable image": lambda root, sid: (root / "test" / "rgb" / f"{sid}.jpg").write_bytes(b"junk"),
    "missing mesh": lambda root, sid: _model_of(root, sid).unlink(),
    "mesh without faces": lambda root, sid: _strip_faces(_model_of(root, sid)),
    "NaN vertex": lambda root, sid: _nan_vertex(_model_of(root, sid)),
}
_EXPECTED = {"missing meta": ("split.json", "meta file is missing"),
             "truncated pickle": ("meta", "not a readable pickle"),
             "unreadable image": ("rgb", "not a readable image"),
             "missing mesh": ("model_normalized.obj", "file not found"),
             "mesh without faces": ("model_normalized.obj", "no faces"),
             "NaN vertex": ("model_normalized.obj", "NaN")}


def _truncate(path):
    path.write_bytes(path.read_bytes()[:300])


def _strip_faces(path):
    path.write_text("".join(l for l in path.read_text().splitlines(True) if not l.startswith("f ")))


def _nan_vertex(path):
    lines = path.read_text().splitlines(True)
    lines[0] = "v nan 0 0\n"
    path.write_text("".join(lines))


@pytest.mark.parametrize("damage", sorted(_DAMAGE))
def test_damaged_sample_fails_alone(obman_copy, mano_root, damage):
    ds = open_dataset("obman", obman_copy, "test", mano_root=mano_root, split_file=None)
    ids = ds.ids()
    bad = ids[0]
    _DAMAGE[damage](obman_copy, bad)
    if damage == "missing meta":  # an id that a split file lists but the disk lacks
        split_file = obman_copy / "split.json"
        split_file.write_text(json.dumps(ids))
        ds = open_dataset("obman", obman_copy, "test", mano_root=mano_root, split_file=split_file)
    else:
        ds = open_dataset("obman", obman_copy, "test", mano_root=mano_root)
    seen = []
    read = [r.id for r in ds.iter_records(on_error=lambda sid, msg: seen.append((sid, msg)))]
    assert read == ids[1:]
    assert list(ds.failures) == [bad] and seen == [(bad, ds.failures[bad])]
    where, problem = _EXPECTED[damage]
    msg = ds.failures[bad]
    assert where in msg and problem in msg and "\n" not in msg
    with pytest.raises(InputError):
        ds.read(bad)
