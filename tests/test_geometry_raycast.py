"""Tests of hoprep.geometry.raycast against analytic boxes and a brute-force ray tracer."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.errors import InputError
from hoprep.geometry.raycast import RayScene


def _box(center=(0.0, 0.0, 0.0), size=1.0):
    box = trimesh.creation.box(extents=(size, size, size))
    return box.vertices + np.asarray(center), box.faces


def _brute_first_hit(vertices, faces, origins, directions):
    """Moller-Trumbore against every triangle in float64: (tri (N,), t (N,))."""
    tri = vertices[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(directions[:, None], e2[None])
    det = np.einsum("ftk,tk->ft", p, e1)
    s = origins[:, None] - tri[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.einsum("ftk,ftk->ft", s, p) / det
        q = np.cross(s, e1[None])
        v = np.einsum("ftk,fk->ft", q, directions) / det
        t = np.einsum("ftk,tk->ft", q, e2) / det
    ok = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(ok, t, np.inf)
    best = t.argmin(axis=1)
    tbest = t[np.arange(len(t)), best]
    return np.where(np.isfinite(tbest), best, -1), tbest


def test_box_hits_have_exact_float64_distance():
    v, f = _box()
    rng = np.random.default_rng(0)
    n = 500
    orig = np.column_stack([rng.uniform(-0.4, 0.4, (n, 2)), np.full(n, -5.0)])
    dirs = np.tile([0.0, 0.0, 1.0], (n, 1))
    hits = RayScene([(v, f)]).first_hit(orig, dirs)
    assert (hits.mesh_id == 0).all()
    assert hits.mesh_id.dtype == np.int32 and hits.tri_id.dtype == np.int32
    np.testing.assert_allclose(hits.t, 4.5, rtol=0, atol=1e-12)
    # the hit triangles lie on the z = -0.5 face
    assert np.allclose(v[f[hits.tri_id]][:, :, 2], -0.5)


def test_several_meshes_nearest_wins_and_misses_are_flagged():
    scene = RayScene([_box((0, 0, 0)), _box((0, 0, 3)), _box((5, 0, 0))])
    orig = np.array([[0, 0, -5.0], [0, 0, 10.0], [5, 0, -5.0], [20, 20, 20.0]])
    dirs = np.array([[0, 0, 1.0], [0, 0, -1.0], [0, 0, 1.0], [0, 0, 1.0]])
    mesh_id, tri_id, t = scene.first_hit(orig, dirs)
    np.testing.assert_array_equal(mesh_id, [0, 1, 2, -1])
    assert tri_id[3] == -1 and np.isinf(t[3])
    np.testing.assert_allclose(t[:3], [4.5, 6.5, 4.5], atol=1e-12)


def test_matches_brute_force_on_random_rays():
    sphere = trimesh.creation.icosphere(2, radius=0.1)
    v, f = sphere.vertices, sphere.faces
    rng = np.random.default_rng(1)
    n = 400
    orig = rng.normal(size=(n, 3))
    orig = 0.3 * orig / np.linalg.norm(orig, axis=1, keepdims=True)
    target = rng.uniform(-0.12, 0.12, (n, 3))
    dirs = target - orig
    hits = RayScene([(v, f)]).first_hit(orig, dirs)
    tri, t = _brute_first_hit(v, f, orig, dirs)
    # float32 inside Embree may flip rays that graze an edge; all others must agree exactly
    agree = (hits.tri_id == tri)
    assert agree.mean() > 0.99
    assert ((hits.mesh_id >= 0) == (tri >= 0)).mean() > 0.99
    both = agree & (tri >= 0)
    np.testing.assert_allclose(hits.t[both], t[both], rtol=1e-10)


def test_facing_tells_front_from_back_and_hit_points():
    scene = RayScene([_box()])
    orig = np.array([[0.1, 0.1, -5.0], [0.1, 0.1, 0.0], [9, 9, 9.0]])
    dirs = np.array([[0, 0, 1.0], [0, 0, 1.0], [1, 0, 0.0]])
    hits = scene.first_hit(orig, dirs)
    np.testing.assert_array_equal(scene.facing(hits, dirs), [1, -1, 0])
    pts = scene.hit_points(orig, dirs, hits)
    np.testing.assert_allclose(pts[:2], [[0.1, 0.1, -0.5], [0.1, 0.1, 0.5]], atol=1e-12)
    assert np.isnan(pts[2]).all()


def test_scene_is_reusable_and_empty_batches_work():
    scene = RayScene([_box()])
    first = scene.first_hit([[0, 0, -2.0]], [[0, 0, 1.0]])
    again = scene.first_hit([[0, 0, -2.0]], [[0, 0, 1.0]])
    np.testing.assert_array_equal(first.t, again.t)
    empty = scene.first_hit(np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty.t.shape == (0,)


@pytest.mark.parametrize("meshes, problem", [
    ([], "at least one mesh"),
    ([(np.zeros((3, 2)), np.array([[0, 1, 2]]))], "shape"),
    ([(np.zeros((3, 3)), np.array([[0, 1, 3]]))], "outside"),
    ([(np.zeros((3, 3)), np.zeros((0, 3), int))], "no faces"),
])
def test_bad_meshes_are_rejected(meshes, problem):
    with pytest.raises(InputError, match=problem):
        RayScene(meshes)


def test_bad_rays_are_rejected():
    scene = RayScene([_box()])
    with pytest.raises(InputError, match="zero"):
        scene.first_hit([[0, 0, 0.0]], [[0, 0, 0.0]])
    with pytest.raises(InputError, match="differ"):
        scene.first_hit([[0, 0, 0.0]], [[0, 0, 1.0], [0, 1, 0.0]])
    with pytest.raises(InputError, match="NaN"):
        scene.first_hit([[np.nan, 0, 0.0]], [[0, 0, 1.0]])


def test_first_faces_are_first_hit_triangles_and_take_only_float32_rays():
    s = trimesh.creation.icosphere(3)
    scene = RayScene([(s.vertices, s.faces)])
    rng = np.random.default_rng(3)
    origins = rng.normal(size=(2000, 3)) * 2.0
    directions = rng.normal(size=(2000, 3))
    faces = scene.first_faces(origins.astype(np.float32), directions.astype(np.float32))
    np.testing.assert_array_equal(faces, scene.first_hit(origins, directions, refine=False).tri_id)
    assert (faces == -1).any() and (faces >= 0).any()
    with pytest.raises(InputError, match="float32"):
        scene.first_faces(origins, directions.astype(np.float32))
    with pytest.raises(InputError, match="one mesh"):
        RayScene([(s.vertices, s.faces), _box((3, 0, 0))]).first_faces(
            origins.astype(np.float32), directions.astype(np.float32))
