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
