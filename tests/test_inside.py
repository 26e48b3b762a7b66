"""The exact winding-number inside test of hoeval (hoprep.geometry.inside) on analytic shapes."""

import igl
import numpy as np
import trimesh

from hoprep.geometry.inside import InsideTest, is_closed
from hoprep.geometry.sdf import contains


def _sphere(radius, center, subdivisions=3):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices) + center, np.asarray(mesh.faces, dtype=np.int64)


def test_sphere_inside_matches_the_analytic_ball_away_from_the_surface():
    v, f = _sphere(0.02, [0.01, -0.02, 0.5])
    q = np.random.default_rng(0).uniform(-0.03, 0.03, (20000, 3)) + [0.01, -0.02, 0.5]
    radius = np.linalg.norm(q - [0.01, -0.02, 0.5], axis=1)
    clear = np.abs(radius - 0.02) > 5e-4          # beyond the tessellation's deviation
    test = InsideTest(v, f)
    assert test.exact
    assert np.array_equal(test(q)[clear], radius[clear] < 0.02)
    assert set(np.unique(test.winding_number(q))) <= {0, 1}


def test_rays_through_edges_and_vertices_count_once():
    # A box's faces are split along diagonals: queries on a lattice through its vertices,
    # edges and diagonals project exactly onto them (the degenerate cases of ray crossing).
    mesh = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    ax = np.array([-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5])
    q = np.stack(np.meshgrid(ax, ax, [-2.0, -0.5, 0.0, 0.5, 2.0], indexing="ij"), -1)
    q = q.reshape(-1, 3)
    w = InsideTest(v, f).winding_number(q)
    strictly_in = np.all(np.abs(q) < 1.0, axis=1)
    strictly_out = np.any(np.abs(q) > 1.0, axis=1)
    assert np.all(w[strictly_in] == 1) and np.all(w[strictly_out] == 0)
    assert set(np.unique(w)) <= {0, 1}            # on the surface: either, never twice


def test_overlap_orientation_and_cavity():
    va, fa = _sphere(0.02, [0.0, 0.0, 0.0])
    vb, fb = _sphere(0.02, [0.025, 0.0, 0.0])
    both = InsideTest(np.vstack([va, vb]), np.vstack([fa, fb + len(va)]))
    assert both.exact
    pts = np.array([[0.0125, 0.0, 0.0], [-0.01, 0.0, 0.0], [0.06, 0.0, 0.0]])
    assert both.winding_number(pts).tolist() == [2, 1, 0]
    assert both(pts).tolist() == [True, True, False]
    # Inward-facing faces: w = -1, still inside (|w| >= 0.5).
    flipped = InsideTest(va, fa[:, ::-1])
    assert flipped.winding_number(pts[1:2]).tolist() == [-1] and flipped(pts[1:2]).all()
    # A hollow ball: an inner shell facing inwards leaves the cavity outside.
    vi, fi = _sphere(0.01, [0.0, 0.0, 0.0])
    hollow = InsideTest(np.vstack([va, vi]), np.vstack([fa, fi[:, ::-1] + len(va)]))
    assert hollow(np.array([[0.0, 0.0, 0.0], [0.015, 0.0, 0.0]])).tolist() == [False, True]


def test_agrees_with_the_exact_solid_angle_sum_on_a_self_intersecting_hand(mano_root):
    from hoprep.mano import ManoLayer, load_mano
    mano_model = load_mano(mano_root, "right")
    layer = ManoLayer(mano_model, use_pca=False)
    pose = np.random.default_rng(2).normal(0.0, 0.6, (1, 48))
    v = layer(pose).vertices[0]
    f = mano_model.faces_closed.astype(np.int64)
    q = np.random.default_rng(3).uniform(v.min(0) - 0.01, v.max(0) + 0.01, (3000, 3))
    exact = np.rint(igl.winding_number(v, f, q)).astype(int)
    test = InsideTest(v, f)
    assert test.exact and np.array_equal(test.winding_number(q), exact)


def test_open_meshes_go_to_libigl():
    v, f = _sphere(0.02, [0.0, 0.0, 0.0])
    assert is_closed(v, f)
    assert not is_closed(v, f[3:])
    # A seam of duplicated vertices is open too: the edges do not pair up by index.
    seam = np.vstack([v, v[:1]])
    f_seam = f.copy()
    f_seam[f_seam == 0] = np.where(np.arange(np.count_nonzero(f_seam == 0)) % 2, 0, len(v))
    assert not is_closed(seam, f_seam)
    test = InsideTest(v, f[3:])
    q = np.random.default_rng(4).uniform(-0.03, 0.03, (500, 3))
    assert not test.exact and np.array_equal(test(q), contains(v, f[3:], q))
    assert test(np.zeros((0, 3))).shape == (0,)


def test_flat_meshes_keep_a_small_grid():
    # A closed but flat mesh (two triangles back to back, in the xz plane): zero xy area.
    v = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.1]])
    f = np.array([[0, 1, 2], [0, 2, 1]])
    test = InsideTest(v, f)
    assert test.exact and test._grid[7] * test._grid[8] <= 4 * len(f) + 64
    assert not test(np.array([[0.02, 0.0, 0.02], [0.02, 0.01, 0.02]])).any()


def test_large_faces_among_small_ones_keep_the_grid_bounded():
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    vs, fs = _sphere(0.01, [0.05, 0.05, 0.0], subdivisions=4)     # 5,120 small faces
    v = np.vstack([box.vertices, vs])
    f = np.vstack([box.faces, fs + len(box.vertices)])
    test = InsideTest(v, f)
    assert test.exact and len(test._grid[1]) <= 32 * len(f)
    pts = np.array([[0.05, 0.05, 0.0], [-0.05, -0.05, 0.0], [0.15, 0.0, 0.0]])
    assert test.winding_number(pts).tolist() == [2, 1, 0]
