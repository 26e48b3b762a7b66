"""Tests of hoprep.geometry.checks: topology reports, cleaning, the double-sided test."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.errors import InputError
from hoprep.geometry.checks import check_mesh, clean_mesh, double_sided_test, sphere_views


def _open_cylinder(radius=0.3, height=1.5, sections=48):
    c = trimesh.creation.cylinder(radius, height, sections=sections)
    side = np.abs(c.triangles_center[:, 2]) < height / 2 - 1e-9
    return c.vertices, c.faces[side]


def test_closed_sphere_report():
    s = trimesh.creation.icosphere(2)
    r = check_mesh(s.vertices, s.faces)
    assert r.watertight and r.winding_consistent
    assert (r.boundary_edges, r.non_manifold_edges, r.holes, r.components) == (0, 0, 0, 1)
    assert (r.n_vertices, r.n_faces) == (162, 320)


def test_open_cylinder_has_two_holes_and_box_without_top_one():
    r = check_mesh(*_open_cylinder(sections=32))
    assert not r.watertight and r.holes == 2 and r.boundary_edges == 64
    box = trimesh.creation.box()
    r = check_mesh(box.vertices, box.faces[box.triangles_center[:, 2] < 0.49])
    assert r.holes == 1 and r.boundary_edges == 4


def test_non_manifold_and_inconsistent_winding_are_reported():
    s = trimesh.creation.icosphere(1)
    fin = np.array([[s.faces[0, 0], s.faces[0, 1], len(s.vertices)]])  # a third face on an edge
    v = np.concatenate([s.vertices, [[2.0, 2.0, 2.0]]])
    r = check_mesh(v, np.concatenate([s.faces, fin]))
    assert r.non_manifold_edges == 1 and not r.watertight
    f = s.faces.copy()
    f[0] = f[0, ::-1]
    r = check_mesh(s.vertices, f)
    assert r.watertight and not r.winding_consistent


def test_clean_mesh_merges_drops_and_reorients():
    s = trimesh.creation.icosphere(2)
    n_v = len(s.vertices)
    # split every face corner into its own vertex, flip a few faces, add junk
    v = s.vertices[s.faces.reshape(-1)]
    f = np.arange(len(v)).reshape(-1, 3)
    f[[3, 10, 50]] = f[[3, 10, 50]][:, ::-1]
    f = np.concatenate([f, f[4:8], [[0, 0, 1]]])
    v = np.concatenate([v, [[5.0, 5.0, 5.0]]])  # unreferenced
    before = check_mesh(v, f)
    assert not before.watertight and not before.winding_consistent
    out_v, out_f, r = clean_mesh(v, f)
    assert len(out_v) == n_v and len(out_f) == 320
    assert r.merged_vertices == len(s.faces) * 3 - n_v
    assert r.duplicate_faces == 4 and r.degenerate_faces == 1 and r.unreferenced_vertices == 1
    assert r.flipped_faces == 3
    assert r.watertight and r.winding_consistent
    assert trimesh.Trimesh(out_v, out_f, process=False).volume > 0


def test_flipped_duplicate_faces_count_as_duplicates():
    s = trimesh.creation.icosphere(2)
    f = np.concatenate([s.faces, s.faces[::10, ::-1]])  # double-sided triangles
    assert check_mesh(s.vertices, f).non_manifold_edges > 0
    _, out_f, r = clean_mesh(s.vertices, f)
    assert r.duplicate_faces == 32 and len(out_f) == 320
    assert r.watertight and r.winding_consistent


def test_clean_mesh_turns_an_inside_out_mesh_outward():
    s = trimesh.creation.icosphere(2)
    out_v, out_f, r = clean_mesh(s.vertices, s.faces[:, ::-1])
    assert r.flipped_faces == 320
    assert trimesh.Trimesh(out_v, out_f, process=False).volume > 0
    with pytest.raises(InputError, match="every face"):
        clean_mesh(s.vertices, np.array([[0, 0, 1], [1, 1, 2]]))


def test_sphere_views_are_on_the_sphere_and_spread():
    eyes = sphere_views(100, 1.1)
    np.testing.assert_allclose(np.linalg.norm(eyes, axis=1), 1.1)
    np.testing.assert_allclose(eyes.mean(axis=0), 0, atol=0.02)
    gaps = np.sort(np.linalg.norm(eyes[:, None] - eyes[None], axis=2), axis=1)[:, 1]
    assert gaps.min() > 0.5 * gaps.max()  # no two views bunch together


def test_double_sided_closed_sphere_passes():
    s = trimesh.creation.icosphere(3, radius=0.07)  # metres: normalised inside
    r = double_sided_test(s.vertices + [0.1, 0.2, 0.5], s.faces, n_views=40, resolution=48)
    assert r.passed and r.back_pixel_ratio == 0.0 and r.back_face_ratio == 0.0


def test_double_sided_half_flipped_sphere_fails():
    s = trimesh.creation.icosphere(3)
    f = s.faces.copy()
    f[::2] = f[::2, ::-1]
    r = double_sided_test(s.vertices, f, n_views=40, resolution=48)
    assert not r.passed
    assert abs(r.back_pixel_ratio - 0.5) < 0.03 and abs(r.back_face_ratio - 0.5) < 0.03


def test_double_sided_open_cylinder_reports_its_inside():
    v, f = _open_cylinder(radius=0.6, height=0.5)  # a wide ring: its inner wall shows often
    r = double_sided_test(v, f, n_views=60, resolution=48)
    assert not r.passed and r.back_pixel_ratio > 0.1
    # thresholds are options: a lenient limit passes the same mesh
    lenient = double_sided_test(v, f, n_views=60, resolution=48, max_back_pixel_ratio=0.9,
                                max_back_face_ratio=0.9)
    assert lenient.passed and lenient.back_pixel_ratio == r.back_pixel_ratio
    # closing both ends hides the inner wall completely
    c = trimesh.creation.cylinder(0.6, 0.5, sections=48)
    assert double_sided_test(c.vertices, c.faces, n_views=60, resolution=48).back_pixel_ratio == 0


@pytest.mark.parametrize("batch_rays, cached_rays", [(65_536, 1_000_000), (1_000, 1_000_000), (1_000, 0)])
def test_double_sided_batches_count_as_one_view_at_a_time(monkeypatch, batch_rays, cached_rays):
    """All views in few Embree calls (and the uncached path) give the ratios of a
    view-by-view count with the refined first hits."""
    from hoprep.geometry import checks
    from hoprep.geometry.raycast import RayScene

    monkeypatch.setattr(checks, "_BATCH_RAYS", batch_rays)
    monkeypatch.setattr(checks, "_CACHED_RAYS", cached_rays)
    checks._cached_views.cache_clear()
    s = trimesh.creation.icosphere(3)
    f = s.faces.copy()
    f[::3] = f[::3, ::-1]                      # a third of the faces flipped
    n_views, res = 30, 20
    scene = RayScene([(s.vertices, f)])
    front, back = np.zeros(len(f), int), np.zeros(len(f), int)
    for eye in sphere_views(n_views, 1.1):
        origins, directions, _ = checks._view_rays(eye, res)
        hits = scene.first_hit(origins, directions)
        side = scene.facing(hits, directions)
        front += np.bincount(hits.tri_id[side > 0], minlength=len(f))
        back += np.bincount(hits.tri_id[side < 0], minlength=len(f))
    seen = (front + back) > 0
    r = double_sided_test(s.vertices, f, n_views=n_views, resolution=res, normalize=False)
    checks._cached_views.cache_clear()
    assert r.back_pixel_ratio == back.sum() / (front.sum() + back.sum())
    assert r.back_face_ratio == (back[seen] > front[seen]).mean()
    assert 0.2 < r.back_pixel_ratio < 0.5


def test_check_mesh_counts_edges_as_the_unique_rows_do():
    """Boundary and non-manifold edge counts from the one-key edge sort, against the counts
    of np.unique over the (low, high) rows, on a random triangle soup."""
    from hoprep.geometry._topology import directed_edges

    rng = np.random.default_rng(3)
    faces = rng.integers(0, 40, (120, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    verts = rng.normal(size=(40, 3))
    _, count = np.unique(np.sort(directed_edges(faces), axis=1), axis=0, return_counts=True)
    report = check_mesh(verts, faces)
    assert report.boundary_edges == int((count == 1).sum())
    assert report.non_manifold_edges == int((count > 2).sum()) > 0


@pytest.mark.parametrize("shift, size", [((0.1, 0.2, 0.5), 0.3), ((0.0, 0.0, 0.0), 2.5), ((0.9, -0.8, 0.0), 0.3)])
def test_culled_views_cast_fewer_rays_and_count_the_same(monkeypatch, shift, size):
    """Only the rays over the mesh's box in each view plane are cast; the counts are those
    of every ray, for a small mesh off centre, one larger than the views, one at their edge."""
    from hoprep.geometry import checks
    from hoprep.geometry.raycast import RayScene

    s = trimesh.creation.icosphere(3)
    v, f = s.vertices * size + shift, s.faces.copy()
    f[::5] = f[::5, ::-1]                     # some faces seen from the back
    cast = []
    first_faces = RayScene.first_faces
    monkeypatch.setattr(RayScene, "first_faces",
                        lambda self, o, d: (cast.append(len(o)), first_faces(self, o, d))[1])
    every = checks.view_counts(v, f, 30, 24, normalize=False, cull=False)
    culled = checks.view_counts(v, f, 30, 24, normalize=False)
    assert np.array_equal(every[0], culled[0]) and np.array_equal(every[1], culled[1])
    assert every[1].sum() > 0
    n_all, n_culled = sum(cast[:len(cast) // 2]), sum(cast[len(cast) // 2:])
    assert n_all == 30 * 24 ** 2
    assert n_culled < n_all if size < 1 else n_culled == n_all


def test_count_components_is_the_connected_components_of_the_referenced_vertices():
    """The union-find count equals scipy's connected components over the face graph, with
    unreferenced vertices, repeated faces and degenerate ones."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from hoprep.geometry._topology import count_components

    rng = np.random.default_rng(3)
    for trial in range(40):
        n_vert = int(rng.integers(3, 200))
        faces = rng.integers(0, n_vert, (int(rng.integers(1, 120)), 3))
        rows, cols = np.repeat(faces[:, 0], 2), faces[:, 1:].reshape(-1)
        graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vert, n_vert))
        labels = connected_components(graph, directed=False)[1]
        assert count_components(faces, n_vert) == len(np.unique(labels[faces.reshape(-1)]))
    two = trimesh.creation.icosphere(1)
    faces = np.concatenate([two.faces, two.faces + len(two.vertices)])
    assert count_components(faces, 2 * len(two.vertices) + 5) == 2
