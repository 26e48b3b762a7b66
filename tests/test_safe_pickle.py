"""Tests of hoprep.safe_pickle: data pickles load, code pickles are refused."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import scipy.sparse

from hoprep.errors import InputError, UnsafePickleError
from hoprep.safe_pickle import ChumpyStub, restricted_load, restricted_loads


class _RunsCommand:
    """Pickles into a call of os.system (what a malicious model file would do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class _CallsEval:
    def __reduce__(self):
        return eval, ("1 + 1",)


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_meta_like_dict_round_trips(protocol):
    # What an ObMan meta/*.pkl holds: arrays, numpy and Python scalars, strings, lists.
    meta = {"coords_3d": np.arange(63, dtype=np.float32).reshape(21, 3), "depth_min": 0.31,
            "hand_pose": [np.float64(0.5), 2, "right"], "obj_path": "/x/model.pkl",
            "flag": np.bool_(True), "side": ("right",), "ids": {1, 2}, "raw": b"\x00\xff"}
    back = restricted_loads(pickle.dumps(meta, protocol=protocol))
    assert back.keys() == meta.keys()
    np.testing.assert_array_equal(back["coords_3d"], meta["coords_3d"])
    assert back["coords_3d"].dtype == np.float32
    assert back["hand_pose"] == meta["hand_pose"] and back["ids"] == {1, 2}
    assert back["raw"] == b"\x00\xff" and back["flag"]


def test_sparse_matrix_loads():
    m = scipy.sparse.csc_matrix(np.array([[0.0, 1.0], [2.0, 0.0]]))
    back = restricted_loads(pickle.dumps({"J_regressor": m}, protocol=2))["J_regressor"]
    np.testing.assert_array_equal(back.toarray(), m.toarray())


def test_os_system_is_refused_and_not_run(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v": _RunsCommand(marker)}, protocol=2))
    with pytest.raises(UnsafePickleError) as err:
        restricted_load(path)
    assert "system" in str(err.value) and "evil.pkl" in str(err.value)
    assert not marker.exists()


def test_builtin_eval_is_refused():
    with pytest.raises(UnsafePickleError, match="eval"):
        restricted_loads(pickle.dumps(_CallsEval()))


def test_codec_other_than_text_is_refused():
    # _codecs.encode is allowed for Python-3 protocol-2 bytes, but only with text codecs.
    data = pickle.dumps(b"abc", protocol=2).replace(b"latin1", b"rot_13")
    assert b"rot_13" in data
    with pytest.raises(InputError):
        restricted_loads(data)


def test_chumpy_objects_become_stubs():
    from hoprep.mano.standin import as_chumpy_select

    obj = restricted_loads(_dumps(as_chumpy_select(np.ones((4, 3, 2)))))
    assert isinstance(obj, ChumpyStub) and obj.chumpy_name == "chumpy.reordering.Select"
    assert obj.state["a"].chumpy_name == "chumpy.ch.Ch"
    assert obj.state["a"].state["x"].shape == (4, 3, 4)
    assert tuple(obj.state["preferred_shape"]) == (4, 3, 2)


def _dumps(obj) -> bytes:
    import io

    from hoprep.mano.standin import _Py2Pickler

    buf = io.BytesIO()
    _Py2Pickler(buf, protocol=2).dump(obj)
    return buf.getvalue()


def test_missing_and_garbage_files_name_the_file(tmp_path):
    with pytest.raises(InputError, match="nothere.pkl"):
        restricted_load(tmp_path / "nothere.pkl")
    bad = tmp_path / "garbage.pkl"
    bad.write_bytes(b"this is not a pickle")
    with pytest.raises(InputError, match="garbage.pkl"):
        restricted_load(bad)


def test_open_file_object_is_accepted(tmp_path):
    path = tmp_path / "d.pkl"
    path.write_bytes(pickle.dumps({"a": np.zeros(3)}, protocol=2))
    with open(path, "rb") as f:
        assert restricted_load(f)["a"].shape == (3,)


def _doubling(levels: int, leaf) -> list:
    """A list holding one list twice, ``levels`` deep: ~20 bytes a level in a pickle (the
    memo refers back), ``2**levels`` copies of ``leaf`` once expanded."""
    x = leaf
    for _ in range(levels):
        x = [x, x]
    return x


@pytest.mark.parametrize("levels, why", [(22, "expands to more than"), (60, "more than 32 deep")])
def test_shared_reference_bomb_is_refused_before_conversion(tmp_path, levels, why):
    # np.asarray of the 22-level one builds 2**22 x 3 floats (minutes and GBs at 24 levels);
    # the 60-level one is the file of a few hundred bytes that would ask 2**60.
    path = tmp_path / "meta.pkl"
    path.write_bytes(pickle.dumps({"coords_3d": _doubling(levels, [0.0, 0.0, 0.0])}, protocol=2))
    assert path.stat().st_size < 1500
    with pytest.raises(UnsafePickleError, match=why) as err:
        restricted_load(path)
    assert str(err.value).startswith(f"{path}: ")


def test_shared_array_counts_its_size_each_time_it_is_reached():
    arr = np.zeros(1000)
    data = pickle.dumps({"x": _doubling(13, arr)}, protocol=2)  # 8192 references, 8M values
    with pytest.raises(UnsafePickleError, match="expands to more than"):
        restricted_loads(data)
    back = restricted_loads(pickle.dumps({"x": _doubling(8, arr)}, protocol=2))  # 256k values
    assert np.asarray(back["x"]).shape == (2,) * 8 + (1000,)


def test_container_that_holds_itself_is_refused():
    loop: list = [1.0]
    loop.append(loop)
    with pytest.raises(UnsafePickleError, match="list that contains itself"):
        restricted_loads(pickle.dumps({"verts_3d": loop}, protocol=2))


def test_real_size_files_load(mano_root):
    """The stand-in MANO model (the official files' arrays and sizes: posedirs 778x3x135,
    shapedirs a chumpy Select, a sparse J_regressor) and an ObMan-layout meta holding its
    arrays as lists of floats (778 x 3 vertices) load: they stay far inside the bounds."""
    from hoprep.safe_pickle import MAX_DEPTH, check_expansion

    model = restricted_load(mano_root / "MANO_RIGHT.pkl")
    assert model["posedirs"].shape == (778, 3, 135)
    assert 470_000 < check_expansion(model, 1 << 40) < 500_000
    rng = np.random.default_rng(0)
    meta = {"verts_3d": rng.normal(size=(778, 3)).tolist(), "coords_3d": rng.normal(size=(21, 3)).tolist(),
            "coords_2d": rng.normal(size=(21, 2)).tolist(), "pca_pose": rng.normal(size=45).tolist(),
            "affine_transform": np.eye(4).tolist(), "side": "right", "obj_path": "x/model.pkl",
            "class_id": "02876657", "sample_id": "abc", "hand_pose": [0.1] * 45}
    back = restricted_loads(pickle.dumps(meta, protocol=2))
    assert back == meta and check_expansion(back, 1 << 40) < 5000 and MAX_DEPTH >= 8
