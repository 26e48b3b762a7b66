"""Tests of hoprep.geometry.sampling and hoprep.geometry.normalize."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.errors import InputError
from hoprep.geometry.normalize import apply, distance_to_metres, invert, normalization
from hoprep.geometry.sampling import sample_surface, sdf_sample_points
from hoprep.seeding import rng_for


def _two_squares():
    """A unit square (area 1, z = 0) and a 2x2 square (area 4, z = 1), two triangles each."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                  [0, 0, 1], [2, 0, 1], [2, 2, 1], [0, 2, 1.0]])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return v, f


def test_sample_surface_is_area_weighted_and_on_the_faces():
    v, f = _two_squares()
    pts, face = sample_surface(v, f, 20000, np.random.default_rng(0))
    assert pts.shape == (20000, 3) and face.shape == (20000,) and face.dtype == np.int64
    share_big = (face >= 2).mean()
    assert abs(share_big - 0.8) < 0.015  # areas 1 : 4
    np.testing.assert_array_equal(pts[:, 2], np.where(face >= 2, 1.0, 0.0))
    small = pts[face < 2]
    # uniform inside the unit square: mean 0.5, variance 1/12 per axis
    np.testing.assert_allclose(small[:, :2].mean(0), 0.5, atol=0.01)
    np.testing.assert_allclose(small[:, :2].var(0), 1 / 12, atol=0.005)
    # each point lies in its triangle: face 0 is below the diagonal (x >= y)
    assert (small[face[face < 2] == 0][:, 0] >= small[face[face < 2] == 0][:, 1] - 1e-12).all()


def test_sample_surface_points_are_on_a_sphere_and_uniform_over_it():
    s = trimesh.creation.icosphere(4, radius=0.05)
    pts, face = sample_surface(s.vertices, s.faces, 30000, rng_for(0, "test"))
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 0.05 + 1e-12 and r.min() > 0.049
    np.testing.assert_allclose(pts.mean(0), 0, atol=5e-4)
    # reproducible from the same generator seed
    again, _ = sample_surface(s.vertices, s.faces, 30000, rng_for(0, "test"))
    np.testing.assert_array_equal(pts, again)


def test_zero_area_faces_are_never_chosen_and_bad_input_is_rejected():
    v, f = _two_squares()
    f = np.concatenate([f, [[0, 0, 1]]])  # degenerate
    _, face = sample_surface(v, f, 5000, np.random.default_rng(1))
    assert (face != 4).all()
    with pytest.raises(InputError, match="area"):
        sample_surface(v, np.array([[0, 0, 1]]), 10, np.random.default_rng(0))
    with pytest.raises(InputError, match="non-negative"):
        sample_surface(v, f, -1, np.random.default_rng(0))


def test_sample_surface_makes_trimesh_draws_and_face_normals_are_np_cross():
    from hoprep.geometry import face_normals
    mesh = trimesh.creation.icosphere(3)
    v = mesh.vertices * [0.05, 0.03, 0.02] + [0.0, 0.1, 0.5]
    f = np.r_[mesh.faces, [[0, 0, 1]], [[2, 3, 3]]]            # two degenerate faces
    unit, area = face_normals(v, f)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.sqrt(cross[:, 0] ** 2 + cross[:, 1] ** 2 + cross[:, 2] ** 2)
    np.testing.assert_array_equal(area, 0.5 * norm)
    np.testing.assert_array_equal(unit[:-2], cross[:-2] / norm[:-2, None])
    np.testing.assert_array_equal(unit[-2:], 0.0)
    with pytest.raises(InputError, match="outside"):
        face_normals(v, f + len(v))
    # The same faces as trimesh's sampler from the same generator (the draws are searched
    # in sorted order inside), and the same points to rounding.
    points, face = sample_surface(v, f, 5000, np.random.default_rng(3))
    ref_points, ref_face = trimesh.sample.sample_surface(
        trimesh.Trimesh(v, f, process=False), 5000, seed=np.random.default_rng(3))
    np.testing.assert_array_equal(face, ref_face)
    np.testing.assert_allclose(points, ref_points, rtol=0, atol=1e-15)


def test_face_draws_equal_searchsorted_on_skewed_areas_and_at_the_ends():
    from hoprep.geometry.sampling import _inverse_cdf
    rng = np.random.default_rng(11)
    for n_faces in (1, 2, 7, 1000):
        for _ in range(10):
            area = rng.random(n_faces) ** 6                 # a few faces hold most of the area
            area[rng.random(n_faces) < 0.3] = 0.0           # and many have none
            area[0] += 1e-3
            cumulative = np.cumsum(area)
            total = cumulative[-1]
            draws = np.concatenate([rng.random(5000) * total, cumulative,
                                    [0.0, total, np.nextafter(total, 0.0)]])
            expected = np.minimum(np.searchsorted(cumulative, draws, side="right"), n_faces - 1)
            np.testing.assert_array_equal(_inverse_cdf(cumulative, draws), expected)


def test_sdf_sample_points_follow_the_recipe():
    s = trimesh.creation.icosphere(4, radius=0.5)
    pts, src = sdf_sample_points(s.vertices, s.faces, np.random.default_rng(2))
    assert pts.shape == (20000, 3) and src.shape == (20000,)
    assert (src[:18800] >= 0).all() and (src[18800:] == -1).all()
    np.testing.assert_array_equal(src[:9400], src[9400:18800])
    uniform = pts[18800:]
    assert np.abs(uniform).max() <= 1.0 and np.abs(uniform).max() > 0.95
    # the perturbation of each copy is isotropic Gaussian with the given VARIANCE
    radial1 = np.linalg.norm(pts[:9400], axis=1) - 0.5
    radial2 = np.linalg.norm(pts[9400:18800], axis=1) - 0.5
    np.testing.assert_allclose(radial1.var(), 0.005, rtol=0.06)
    np.testing.assert_allclose(radial2.var(), 0.0005, rtol=0.06)


def test_sdf_sample_points_options():
    v, f = _two_squares()
    pts, src = sdf_sample_points(v, f, np.random.default_rng(3), n_total=100, n_uniform=10,
                                 bound=2.0, var1=0.0, var2=0.0)
    assert pts.shape == (100, 3) and (src == -1).sum() == 10
    np.testing.assert_array_equal(pts[:45], pts[45:90])  # no noise: both copies equal
    pts, src = sdf_sample_points(v, f, np.random.default_rng(3), n_total=101)
    assert len(pts) == 101 and (src >= 0).sum() == 94  # 47/50 of 101 rounded to even
    with pytest.raises(InputError, match="even"):
        sdf_sample_points(v, f, np.random.default_rng(3), n_total=100, n_uniform=11)


def test_normalization_maps_pair_into_unit_ball_and_inverts():
    rng = np.random.default_rng(4)
    hand = rng.normal(0, 0.04, (778, 3)) + [0.1, 0.0, 0.5]
    obj = rng.normal(0, 0.03, (500, 3)) + [0.15, 0.05, 0.55]
    offset, scale = normalization(hand, obj)
    assert offset.dtype == np.float32 and offset.shape == (3,)
    assert scale.dtype == np.float32 and scale.shape == (1,)
    allv = np.concatenate([hand, obj])
    # the true centre of the joint box (no z-from-y defect)
    np.testing.assert_allclose(-offset, (allv.min(0) + allv.max(0)) / 2, rtol=1e-6)
    norm = apply(allv, offset, scale)
    np.testing.assert_allclose(np.linalg.norm(norm, axis=1).max(), 1 / 1.03, rtol=1e-6)
    np.testing.assert_allclose(invert(norm, offset, scale), allv, atol=1e-12)
    np.testing.assert_allclose(distance_to_metres([0.5], scale), 0.5 / float(scale[0]), rtol=1e-12)


def test_normalization_rejects_bad_input():
    with pytest.raises(InputError, match="coincide"):
        normalization([[1, 1, 1.0]], [[1, 1, 1.0]])
    with pytest.raises(InputError, match="buffer"):
        normalization([[0, 0, 0.0]], [[1, 1, 1.0]], buffer=0)
    with pytest.raises(InputError, match="scale"):
        apply([[0, 0, 0.0]], [0, 0, 0], [0.0])


def test_bounds_equal_numpy_column_min_and_max():
    from hoprep.geometry import bounds
    rng = np.random.default_rng(4)
    for pts in (rng.normal(size=(1000, 3)), rng.normal(size=(1, 3)), rng.normal(size=(7, 2)),
                np.ones((5, 3))):
        lo, hi = bounds(pts)
        np.testing.assert_array_equal(lo, pts.min(axis=0))
        np.testing.assert_array_equal(hi, pts.max(axis=0))
    with pytest.raises(InputError):
        bounds(np.zeros((0, 3)))
