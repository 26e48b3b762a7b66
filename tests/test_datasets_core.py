"""Pure parts of the dataset readers: transforms, corner orders, split rules, file loaders."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoprep.datasets import available, open_dataset
from hoprep.datasets.base import read_split_file
from hoprep.datasets.dexycb import SUBJECTS, sample_id, split_rule, subject_number
from hoprep.datasets.files import (
    check_image,
    get_array,
    load_npz,
    load_pickle_dict,
)
from hoprep.geometry.meshio import read_obj, write_obj
from hoprep.datasets.transforms import (
    CAM_FLIP,
    apply_transform,
    box_corners,
    homogeneous,
    min_distance,
    polar_rotation,
    rigid_procrustes,
    rotation_to_axis_angle,
)
from hoprep.errors import HoprepError, InputError, UnsafePickleError


def test_registry_lists_both_datasets():
    assert {"obman", "dexycb"} <= set(available())
    with pytest.raises(HoprepError, match="unknown dataset"):
        open_dataset("nope", ".", "test")


def test_unknown_option_is_named(tmp_path):
    (tmp_path / "test" / "meta").mkdir(parents=True)
    with pytest.raises(HoprepError, match="unknown option.*setup"):
        open_dataset("obman", tmp_path, "test", setup="s0")


def test_box_corners_orders():
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0])
    ob = box_corners(lo, hi, "obman")
    tm = box_corners(lo, hi, "trimesh")
    # ObMan: (m,m,m),(m,M,m),(M,m,m),(M,M,m),... ; trimesh: (m,m,m),(M,m,m),(M,M,m),(m,M,m),...
    assert ob[1].tolist() == [-1, 2, -3] and ob[2].tolist() == [1, -2, -3] and ob[7].tolist() == [1, 2, 3]
    assert tm[1].tolist() == [1, -2, -3] and tm[3].tolist() == [-1, 2, -3] and tm[7].tolist() == [-1, 2, 3]
    # Same set of 8 distinct corners.
    assert sorted(map(tuple, ob)) == sorted(map(tuple, tm)) and len(set(map(tuple, ob))) == 8
    import trimesh

    assert np.array_equal(tm, trimesh.bounds.corners(np.stack([lo, hi])))


def test_polar_rotation_recovers_rotation_of_scaled_transform():
    rot = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    u = polar_rotation(rot * 0.125)
    assert np.allclose(u, rot, atol=1e-12)
    with pytest.raises(InputError, match="reflection"):
        polar_rotation(rot @ np.diag([1.0, 1.0, -1.0]), "meta.pkl")
    with pytest.raises(InputError, match="singular"):
        polar_rotation(np.zeros((3, 3)))


def test_rigid_procrustes_is_exact_on_a_rigid_motion_and_never_reflects():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    rot = Rotation.from_rotvec([2.0, 0.5, -0.4]).as_matrix()
    tgt = src @ rot.T + [0.1, -0.2, 0.5]
    r, t = rigid_procrustes(src, tgt)
    assert np.allclose(r, rot, atol=1e-12) and np.allclose(t, [0.1, -0.2, 0.5], atol=1e-12)
    r2, _ = rigid_procrustes(src, src * [1, 1, -1])  # a mirror image: best proper rotation
    assert np.isclose(np.linalg.det(r2), 1.0)
    assert np.allclose(rotation_to_axis_angle(rot), [2.0, 0.5, -0.4])


def test_transform_helpers():
    rot = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()
    T = homogeneous(rot, [1.0, 2.0, 3.0])
    assert np.allclose(apply_transform(T, [[1.0, 0.0, 0.0]]), [[1.0, 3.0, 3.0]])
    assert np.allclose(apply_transform(T[:3], [[1.0, 0.0, 0.0]]), [[1.0, 3.0, 3.0]])
    assert np.allclose(CAM_FLIP @ [1.0, 2.0, -3.0], [1.0, -2.0, 3.0])
    assert np.isclose(min_distance([[0.0, 0.0, 0.0], [5.0, 0, 0]], [[0.0, 0.0, 0.003]]), 0.003)


def test_dexycb_split_rules():
    s0_test = split_rule("s0", "test")
    assert s0_test.subjects == tuple(range(2, 10))
    assert [i for i in range(10) if s0_test.sequence(i)] == [4, 9]
    s0_train = split_rule("s0", "train")
    assert [i for i in range(6) if s0_train.sequence(i)] == [0, 1, 2, 3, 5]
    assert split_rule("s0", "val").subjects == (0, 1)
    assert split_rule("s1", "test").subjects == (7, 8) and split_rule("s1", "val").subjects == (6,)
    assert split_rule("s1", "train").subjects == (0, 1, 2, 3, 4, 5, 9)
    assert split_rule("s2", "test").serials == (7,)
    s3_val = split_rule("s3", "val")
    assert [i for i in range(100) if s3_val.sequence(i)] == list(range(15, 20)) + list(range(95, 100))
    with pytest.raises(HoprepError):
        split_rule("s9", "test")


def test_dexycb_ids_follow_gsdf_file_name():
    assert subject_number(SUBJECTS[0]) == 1 and subject_number(SUBJECTS[9]) == 10
    assert sample_id(SUBJECTS[0], "20200709_141841", "932122060861", 50) == "1_20200709_141841_932122060861_50"


def test_obj_roundtrip_and_polygons(tmp_path):
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]) * 0.123456789
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    write_obj(tmp_path / "a.obj", verts, faces)
    v, f = read_obj(tmp_path / "a.obj")
    assert np.allclose(v, verts, atol=1e-12) and np.array_equal(f, faces)
    # A quad with v/vt/vn tokens and a negative (relative) index, fan-triangulated.
    (tmp_path / "q.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\n"
                                    "f 1/1/1 2/1/1 3/1/1 -1/1/1\n")
    v, f = read_obj(tmp_path / "q.obj")
    assert f.tolist() == [[0, 1, 2], [0, 2, 3]]
    # Triangles with v/vt/vn and v//vn tokens, a vertex with a w coordinate, comments.
    (tmp_path / "t.obj").write_text("# c\nv 0 0 0 1\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\n"
                                    "f 1/1/1 2/1/1 3/1/1\nf 1//1 3//1 4//1\n")
    v, f = read_obj(tmp_path / "t.obj")
    assert v.shape == (4, 3) and f.tolist() == [[0, 1, 2], [0, 2, 3]]


@pytest.mark.parametrize("text, problem", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "outside"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 3\n", "malformed"),
])
def test_broken_obj_names_the_file(tmp_path, text, problem):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(InputError, match=problem) as info:
        read_obj(path)
    assert str(path) in str(info.value)


def test_npz_loader_reports_truncation_and_missing_keys(tmp_path):
    path = tmp_path / "labels_000000.npz"
    np.savez(path, pose_m=np.zeros((1, 51)), joint_3d=np.zeros((1, 21, 3)))
    assert load_npz(path, ["pose_m"])["pose_m"].shape == (1, 51)
    with pytest.raises(InputError, match="missing array.*pose_y"):
        load_npz(path, ["pose_y"])
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(InputError, match="not a readable npz") as info:
        load_npz(path, ["pose_m"])
    assert str(path) in str(info.value)
    with pytest.raises(InputError, match="file not found"):
        load_npz(tmp_path / "absent.npz", ["pose_m"])


def test_pickle_loader_refuses_code_and_truncation(tmp_path):
    import pickle

    path = tmp_path / "00000001.pkl"
    path.write_bytes(pickle.dumps({"verts_3d": np.zeros((778, 3))}, protocol=2))
    assert load_pickle_dict(path)["verts_3d"].shape == (778, 3)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match="not a readable pickle"):
        load_pickle_dict(path)
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(b"cos\nsystem\n(S'echo hacked'\ntR.")
    with pytest.raises(UnsafePickleError, match="os.system"):
        load_pickle_dict(evil)


def test_get_array_checks_shape_and_values():
    data = {"a": np.zeros((21, 3)), "b": [[np.nan, 0.0]]}
    assert get_array(data, "a", (21, 3), "m.pkl").dtype == np.float64
    with pytest.raises(InputError, match=r"'a' has shape \(21, 3\), expected \(21x2\)"):
        get_array(data, "a", (21, 2), "m.pkl")
    with pytest.raises(InputError, match="NaN"):
        get_array(data, "b", (1, 2), "m.pkl")
    with pytest.raises(InputError, match="missing key 'c'"):
        get_array(data, "c", (3,), "m.pkl")


def test_check_image(tmp_path):
    import cv2

    img = np.full((20, 30, 3), 128, np.uint8)
    good = tmp_path / "a.jpg"
    cv2.imwrite(str(good), img)
    assert check_image(good) == (20, 30)
    trunc = tmp_path / "b.jpg"
    trunc.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    garbage = tmp_path / "c.jpg"
    garbage.write_bytes(b"not an image at all")
    for bad in (trunc, garbage):
        with pytest.raises(InputError) as info:
            check_image(bad)
        assert str(bad) in str(info.value)


def test_split_file(tmp_path):
    path = tmp_path / "test_6k.json"
    path.write_text(json.dumps(["00000007", "00000012"]))
    assert read_split_file(path) == ["00000007", "00000012"]
    path.write_text('{"not": "a list"}')
    with pytest.raises(InputError, match="JSON list"):
        read_split_file(path)
