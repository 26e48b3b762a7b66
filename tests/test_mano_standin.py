"""Tests of MANO loading (official-format pickles without chumpy), the stand-in and the root."""

from __future__ import annotations

import copyreg
import io
import pickle
import threading

import numpy as np
import pytest
import scipy.sparse
import trimesh

from hoprep.errors import InputError, UnsafePickleError
from hoprep.mano import boundary_loops, closed_faces, load_mano, resolve_mano_root, standin
from hoprep.mano.loader import standin_cache_dir
from hoprep.safe_pickle import restricted_load


@pytest.fixture(scope="module")
def raw_right(mano_root):
    return restricted_load(mano_root / "MANO_RIGHT.pkl")


def test_standin_file_has_the_official_keys_types_and_shapes(raw_right):
    d = raw_right
    assert d["v_template"].shape == (778, 3) and d["v_template"].dtype == np.float64
    assert d["f"].shape == (1538, 3) and d["f"].dtype == np.uint32
    assert d["J"].shape == (16, 3) and d["weights"].shape == (778, 16)
    assert isinstance(d["J_regressor"], scipy.sparse.csc_matrix) and d["J_regressor"].shape == (16, 778)
    assert d["posedirs"].shape == (778, 3, 135)
    assert d["kintree_table"].dtype == np.int64
    parents = [4294967295, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
    np.testing.assert_array_equal(d["kintree_table"][0], parents)
    np.testing.assert_array_equal(d["kintree_table"][1], np.arange(16))
    assert d["hands_components"].shape == (45, 45) and d["hands_mean"].shape == (45,)
    assert d["hands_coeffs"].shape == (1554, 45)
    assert d["bs_style"] == "lbs" and d["bs_type"] == "lrotmin"
    # shapedirs is a chumpy Select over a Ch, as in the official file.
    sd = d["shapedirs"]
    assert sd.chumpy_name == "chumpy.reordering.Select" and sd.state["a"].chumpy_name == "chumpy.ch.Ch"
    assert sd.state["a"].state["x"].shape == (778, 3, 20) and sd.state["idxs"].shape == (23340,)


def test_standin_semantics(raw_right):
    d = raw_right
    np.testing.assert_allclose(d["J_regressor"] @ d["v_template"], d["J"], atol=1e-15)
    np.testing.assert_allclose(d["weights"].sum(axis=1), 1.0)
    assert d["weights"].min() >= 0.0
    np.testing.assert_allclose(d["hands_components"] @ d["hands_components"].T, np.eye(45), atol=1e-12)
    assert np.abs(d["posedirs"]).max() > 1e-4
    # A plausible right hand, metres: wrist near the origin, fingers along -x, thumb towards +z.
    v = d["v_template"]
    extent = np.ptp(v, axis=0)
    assert 0.15 < extent[0] < 0.22 and 0.015 < extent[1] < 0.06 and 0.07 < extent[2] < 0.2
    assert np.linalg.norm(d["J"][0]) < 0.01
    assert v[745, 2] > v[317, 2] > v[444, 2] > v[556, 2] > v[673, 2]   # thumb..little along -z
    assert np.linalg.norm(v[444] - v[445]) < 0.005


def test_standin_mesh_topology(mano_root):
    model = load_mano(mano_root)
    loops = boundary_loops(model.faces)
    assert len(loops) == 1 and len(loops[0]) == 16
    assert model.faces_closed.shape == (1552, 3)
    np.testing.assert_array_equal(model.faces_closed[:1538], model.faces)
    mesh = trimesh.Trimesh(model.v_template, model.faces_closed, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.euler_number == 2
    assert mesh.volume > 0   # outward normals
    # Each fingertip vertex is the far end of its finger.
    for tip in model.tip_vertex_ids:
        assert model.v_template[tip, 0] < -0.07


def test_closing_a_box_with_a_missing_face_gives_the_box_back():
    box = trimesh.creation.box()
    faces = np.asarray(box.faces)
    normals = box.face_normals
    open_faces = faces[~np.isclose(normals[:, 0], 1.0)]        # drop the two +x triangles
    closed = closed_faces(open_faces)
    assert len(closed) == len(faces)
    mesh = trimesh.Trimesh(box.vertices, closed, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(1.0)


def test_generation_is_deterministic_and_left_is_mirrored(tmp_path, mano_root):
    standin.build_standin_model.cache_clear()
    again = standin.write_standin(tmp_path / "again")
    for name in ("MANO_RIGHT.pkl", "MANO_LEFT.pkl"):
        assert (again / name).read_bytes() == (mano_root / name).read_bytes()
    right, left = load_mano(mano_root, "right"), load_mano(mano_root, "left")
    np.testing.assert_allclose(left.v_template, right.v_template * [-1.0, 1.0, 1.0])
    np.testing.assert_array_equal(left.faces, right.faces[:, ::-1])
    assert list(left.tip_vertex_ids) == [745, 317, 445, 556, 673]
    assert list(right.tip_vertex_ids) == [745, 317, 444, 556, 673]


def test_plain_ndarray_shapedirs_load_the_same(tmp_path, mano_root):
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(standin.standin_pickle_bytes("right", chumpy_shapedirs=False))
    assert isinstance(restricted_load(path)["shapedirs"], np.ndarray)
    plain, official = load_mano(tmp_path), load_mano(mano_root)
    np.testing.assert_array_equal(plain.shapedirs, official.shapedirs)
    assert plain.shapedirs.shape == (778, 3, 10)


class _OldStylePickler(standin._Py2Pickler):
    """Writes chumpy and scipy objects through copy_reg._reconstructor with extra state keys,
    as older Python-2 writers did, to check the loader does not depend on one encoding."""

    def reducer_override(self, obj):
        if isinstance(obj, standin._ChumpySelect):
            state = dict(vars(obj), _dirty_vars=set(), _cache={})
            return copyreg._reconstructor, (standin._ChumpySelect, object, None), state
        if isinstance(obj, scipy.sparse.csc_matrix):
            state = {"_shape": obj.shape, "maxprint": 50, "format": "csc", "indices": obj.indices,
                     "indptr": obj.indptr, "data": obj.data}
            return copyreg._reconstructor, (scipy.sparse.csc_matrix, object, None), state
        return super().reducer_override(obj)


def test_reconstructor_style_pickle_loads_the_same(tmp_path, mano_root):
    model = dict(standin.build_standin_model())
    model["shapedirs"] = standin.as_chumpy_select(model["shapedirs"])
    buf = io.BytesIO()
    _OldStylePickler(buf, protocol=2).dump(model)
    assert b"copy_reg\n_reconstructor" in buf.getvalue()
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(buf.getvalue())
    old, new = load_mano(tmp_path), load_mano(mano_root)
    for name in ("J_regressor", "shapedirs", "v_template", "weights", "posedirs"):
        np.testing.assert_array_equal(getattr(old, name), getattr(new, name))


def test_missing_and_wrong_files_name_the_file(tmp_path):
    with pytest.raises(InputError, match="MANO_LEFT.pkl"):
        load_mano(tmp_path, "left")
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(b"not a pickle at all")
    with pytest.raises(InputError, match="MANO_RIGHT.pkl"):
        load_mano(tmp_path, "right")
    broken = dict(standin.build_standin_model())
    del broken["weights"]
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(pickle.dumps(broken, protocol=2))
    with pytest.raises(InputError, match=r"MANO_RIGHT.pkl.*'weights'"):
        load_mano(tmp_path, "right")
    broken["weights"] = np.zeros((778, 15))
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(pickle.dumps(broken, protocol=2))
    with pytest.raises(InputError, match=r"'weights' has shape \(778, 15\)"):
        load_mano(tmp_path, "right")
    broken = dict(standin.build_standin_model())
    broken["kintree_table"] = broken["kintree_table"][:, ::-1].copy()
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(pickle.dumps(broken, protocol=2))
    with pytest.raises(InputError, match="kintree_table"):
        load_mano(tmp_path, "right")
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(pickle.dumps([1, 2], protocol=2))
    with pytest.raises(InputError, match="list"):
        load_mano(tmp_path, "right")


def test_unsafe_model_file_is_refused(tmp_path):
    import os

    class Evil:
        def __reduce__(self):
            return os.system, ("true",)

    (tmp_path / "MANO_RIGHT.pkl").write_bytes(pickle.dumps({"v_template": Evil()}, protocol=2))
    with pytest.raises(UnsafePickleError, match="system"):
        load_mano(tmp_path)


def test_resolve_given_root(tmp_path, mano_root):
    assert resolve_mano_root(mano_root) == mano_root
    official_layout = tmp_path / "mano_v1_2"
    standin.write_standin(official_layout / "models")
    assert resolve_mano_root(official_layout) == official_layout / "models"
    with pytest.raises(InputError, match="neither"):
        resolve_mano_root(tmp_path / "mano_v1_2" / "..")
    with pytest.raises(InputError, match="not found"):
        resolve_mano_root(tmp_path / "nothing")
    with pytest.raises(InputError, match="not a file"):
        resolve_mano_root(official_layout / "models" / "MANO_RIGHT.pkl")


def test_resolve_none_generates_the_standin_once_even_when_racing(tmp_path, monkeypatch, mano_root):
    monkeypatch.setenv("HOPREP_CACHE", str(tmp_path / "cache"))
    target = standin_cache_dir()
    assert f"v{standin.STANDIN_VERSION}" in str(target) and "mano_standin" in str(target)
    results, errors = [], []

    def resolve():
        try:
            results.append(resolve_mano_root(None))
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=resolve) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and results == [target] * 3
    assert sorted(p.name for p in target.parent.iterdir()) == [target.name]   # no leftovers
    assert (target / "MANO_RIGHT.pkl").read_bytes() == (mano_root / "MANO_RIGHT.pkl").read_bytes()
