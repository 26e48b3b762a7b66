"""The wrist cap (no slivers, right-facing in every pose), the part labels' segment order, and
the stand-in's chumpy objects under chumpy's own unpickling semantics."""

from __future__ import annotations

import copyreg
import io
import pickle

import numpy as np
import pytest
import scipy.sparse
import trimesh

from hoprep.mano import ManoLayer, boundary_loops, face_part_labels, load_mano, standin
from hoprep.mano.topology import _min_angles, close_loop

N_POSES = 500


@pytest.fixture(scope="module", params=["right", "left"])
def model(request, mano_root):
    return load_mano(mano_root, request.param)


def _cap_geometry(verts: np.ndarray, loop: np.ndarray, cap: np.ndarray):
    """Per pose: unit rim normal (B, 3) and cap face unit normals (B, 14, 3)."""
    rim = verts[:, loop[::-1]]   # closing order
    normal = np.cross(rim, np.roll(rim, -1, axis=1)).sum(axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    p = verts[:, cap]
    faces = np.cross(p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0])
    return normal, faces / np.linalg.norm(faces, axis=2, keepdims=True)


def test_wrist_cap_has_no_sliver_and_faces_out_in_random_poses(model):
    loop = boundary_loops(model.faces)[0]
    cap = model.faces_closed[len(model.faces):]
    assert len(cap) == 14 and set(cap.ravel()) == set(loop.tolist())
    rest = trimesh.Trimesh(model.v_template, model.faces_closed, process=False)
    assert rest.is_watertight and rest.is_winding_consistent and rest.euler_number == 2
    rng = np.random.default_rng(14)
    out = ManoLayer(model, flat_hand_mean=False)(rng.normal(scale=0.8, size=(N_POSES, 48)),
                                                 betas=rng.normal(size=(N_POSES, 10)))
    verts = out.vertices
    normal, cap_normals = _cap_geometry(verts, loop, cap)
    # The rim normal points out of the hand, and every cap face within 30 degrees of it.
    centroid = verts.mean(axis=1)
    assert (np.einsum("bi,bi->b", verts[:, loop].mean(axis=1) - centroid, normal) > 0).all()
    assert (np.einsum("bfi,bi->bf", cap_normals, normal) > np.cos(np.radians(30))).all()
    # No sliver in any pose (the former strip had a 3.5 degree angle).
    smallest = min(_min_angles(v, cap, n).min() for v, n in zip(verts, normal))
    assert smallest > 10.0
    # Outward: positive enclosed volume in every pose.
    p = verts[:, model.faces_closed]
    volume = np.einsum("bfi,bfi->b", p[:, :, 0], np.cross(p[:, :, 1], p[:, :, 2])) / 6.0
    assert (volume > 0).all()


def test_closing_a_subdivided_rectangle_avoids_the_strip_slivers():
    # A 3 x 5 rectangle with a vertex at every unit: the stand-in's wrist rim, flat.
    corners = [(0, 0), (5, 0), (5, 3), (0, 3)]
    ring = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1]):
        n = int(abs(x1 - x0) + abs(y1 - y0))
        ring += [(x0 + (x1 - x0) * t / n, y0 + (y1 - y0) * t / n) for t in range(n)]
    verts = np.array([(x, y, 0.0) for x, y in ring])
    # The mesh's boundary direction (so the cap faces +z), starting one vertex off a corner.
    loop = np.roll(np.arange(len(verts))[::-1], 1)
    up = np.array([0.0, 0.0, 1.0])
    best = close_loop(loop, verts)
    strip = close_loop(loop)
    assert len(best) == len(verts) - 2
    assert _min_angles(verts, best, up).min() > 18.0
    assert _min_angles(verts, strip, up).min() < 0   # the strip has a zero-area triangle
    area = np.cross(verts[best[:, 1]] - verts[best[:, 0]], verts[best[:, 2]] - verts[best[:, 0]])
    assert np.allclose(area[:, 2].sum() / 2.0, 15.0)   # tiles the rectangle exactly


def test_fine_labels_number_segments_from_the_tip(model):
    labels = face_part_labels(model)[: len(model.faces)]
    centres = model.v_template[model.faces].mean(axis=1)
    for code, tip in zip(range(1, 6), model.tip_vertex_ids):
        dist = np.linalg.norm(centres - model.v_template[tip], axis=1)
        means = [dist[labels[:, 1] == 3 * (code - 1) + seg + 1].mean() for seg in range(3)]
        assert means[0] < means[1] < means[2]   # segment 0 distal ... 2 proximal
        # The face nearest the fingertip carries the tip segment.
        assert labels[np.argmin(dist), 1] == 3 * (code - 1) + 1
        assert labels[np.argmin(dist), 0] == code


class _Ch:
    """Minimal chumpy ``Ch`` with chumpy's pickling semantics: ``__new__`` creates the
    bookkeeping, ``__setstate__`` replaces the whole ``__dict__`` with the state and then sets
    each differentiable term again (which needs ``_dirty_vars``)."""

    dterms = ("x",)
    terms = ()

    def __new__(cls, *args, **kwargs):
        obj = object.__new__(cls)
        for name, value in (("_dirty_vars", set()), ("_itr", None), ("_depends_on_deps", {})):
            object.__setattr__(obj, name, value)
        return obj

    def __setstate__(self, state):
        state["_parents"], state["_cache"] = {}, {"r": None}
        object.__setattr__(self, "__dict__", state)
        for name in set(self.dterms) & set(state):
            setattr(self, name, state[name])

    def __setattr__(self, name, value):
        if name in self.dterms or name in self.terms:
            self._dirty_vars.add(name)
            for deps in self._depends_on_deps.values():
                deps["out_of_date"] = True
        object.__setattr__(self, name, value)

    @property
    def r(self):
        return self.x


class _Select(_Ch):
    dterms = ("a",)
    terms = ("idxs", "preferred_shape")

    @property
    def r(self):
        return self.a.r.ravel()[self.idxs].reshape(self.preferred_shape)


class _ChumpyUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) == ("scipy.sparse.csc", "csc_matrix"):
            return scipy.sparse.csc_matrix
        if (module, name) == ("chumpy.ch", "Ch"):
            return _Ch
        if (module, name) == ("chumpy.reordering", "Select"):
            return _Select
        return super().find_class(module, name)


def _chumpy_load(data: bytes):
    return _ChumpyUnpickler(io.BytesIO(data), encoding="latin1").load()


class _XOnlyPickler(standin._Py2Pickler):
    """The former stand-in writer: the Ch state held only ``x``."""

    def reducer_override(self, obj):
        if isinstance(obj, standin._ChumpyCh):
            return copyreg.__newobj__, (standin._ChumpyCh,), {"x": obj.x}
        return super().reducer_override(obj)


def test_standin_pickle_round_trips_through_chumpy_semantics(tmp_path, mano_root):
    for side in ("right", "left"):
        data = standin.standin_pickle_bytes(side)
        shapedirs = _chumpy_load(data)["shapedirs"]
        assert isinstance(shapedirs, _Select) and isinstance(shapedirs.a, _Ch)
        np.testing.assert_array_equal(shapedirs.r, load_mano(mano_root, side).shapedirs)
    # The former form fails exactly as chumpy failed on it; our loader reads both forms.
    model = dict(standin.build_standin_model())
    model["shapedirs"] = standin.as_chumpy_select(model["shapedirs"])
    buf = io.BytesIO()
    _XOnlyPickler(buf, protocol=2).dump(model)
    with pytest.raises(AttributeError, match="_dirty_vars"):
        _chumpy_load(buf.getvalue())
    (tmp_path / "MANO_RIGHT.pkl").write_bytes(buf.getvalue())
    np.testing.assert_array_equal(load_mano(tmp_path).shapedirs, load_mano(mano_root).shapedirs)
