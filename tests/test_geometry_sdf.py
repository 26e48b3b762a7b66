"""Tests of hoprep.geometry.sdf: exact distances against brute force, signs against shapes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.errors import InputError
from hoprep.geometry._triangle import EDGE, FACE, VERTEX, closest_point_on_triangles
from hoprep.geometry.sdf import (
    CAPPED,
    HYBRID,
    PSEUDONORMAL,
    WINDING_NUMBER,
    MeshDistance,
    contains,
    signed_distance,
    winding_number,
)


def _segment_dist2(p, s, e):
    """(N, F) squared distance from points (N, 3) to segments s, e (F, 3)."""
    se = e - s
    t = np.einsum("nfk,fk->nf", p[:, None] - s[None], se) / np.maximum((se * se).sum(1), 1e-300)
    q = s[None] + np.clip(t, 0, 1)[..., None] * se[None]
    return ((p[:, None] - q) ** 2).sum(-1)


def brute_force_distance(vertices, faces, points):
    """Unsigned distance by a different method: plane projection if inside, else edges."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    area2 = np.linalg.norm(n, axis=1)
    unit = n / np.maximum(area2, 1e-300)[:, None]
    h = np.einsum("nfk,fk->nf", points[:, None] - a[None], unit)
    proj = points[:, None] - h[..., None] * unit[None]
    # barycentric signs by sub-triangle orientation against the face normal
    inside = np.ones(h.shape, bool)
    for s, e in [(a, b), (b, c), (c, a)]:
        side = np.einsum("nfk,fk->nf", np.cross(e - s, proj - s[None]), n)
        inside &= side >= 0
    inside &= area2 > 0
    d2 = np.where(inside, h ** 2, np.inf)
    for s, e in [(a, b), (b, c), (c, a)]:
        d2 = np.minimum(d2, _segment_dist2(points, s, e))
    return np.sqrt(d2.min(axis=1))


def _points_around(vertices, n, rng, spread=0.5):
    lo, hi = vertices.min(0), vertices.max(0)
    pad = spread * (hi - lo)
    return rng.uniform(lo - pad, hi + pad, (n, 3))


def _near_surface(vertices, faces, n, rng, sigma):
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 30)))
    return pts + rng.normal(0, sigma, pts.shape)


def _blob(subdiv=2, scale=0.05):
    s = trimesh.creation.icosphere(subdiv)
    d = s.vertices
    r = 1 + 0.25 * np.sin(3 * d[:, 0]) * np.cos(2 * d[:, 1]) + 0.1 * np.sin(5 * d[:, 2])
    return d * r[:, None] * scale + np.array([0.02, -0.1, 0.6]), s.faces


MESHES = {
    "blob_m": _blob(),
    "box": (trimesh.creation.box(extents=(0.2, 0.1, 0.3)).vertices,
            trimesh.creation.box(extents=(0.2, 0.1, 0.3)).faces),
    "torus": (trimesh.creation.torus(0.1, 0.03, major_sections=24, minor_sections=12).vertices,
              trimesh.creation.torus(0.1, 0.03, major_sections=24, minor_sections=12).faces),
}


@pytest.mark.parametrize("name", sorted(MESHES))
def test_distance_matches_brute_force(name):
    v, f = MESHES[name]
    rng = np.random.default_rng(0)
    pts = np.concatenate([_points_around(v, 150, rng),
                          _near_surface(v, f, 150, rng, 0.002),
                          v[rng.integers(len(v), size=10)]])  # exactly on vertices
    res = signed_distance(v, f, pts)
    ref = brute_force_distance(v, f, pts)
    # the requirement is 1e-6 m; metre-scale meshes give ~1e-9 (float32 choice of triangle)
    np.testing.assert_allclose(np.abs(res.distance), ref, rtol=0, atol=1e-8)
    # the closest point is on the reported face and at the reported distance
    np.testing.assert_allclose(np.linalg.norm(pts - res.closest_point, axis=1), ref, atol=1e-8)
    on_face = np.abs(np.einsum("ij,ij->i", res.closest_point - v[f[res.face, 0]],
                               np.cross(v[f[res.face, 1]] - v[f[res.face, 0]],
                                        v[f[res.face, 2]] - v[f[res.face, 0]])))
    assert on_face.max() < 1e-12
    assert res.face.dtype == np.int64 and res.distance.dtype == np.float64


def _convex_inside(vertices, faces, pts):
    """Signed plane margin of a convex polyhedron: > 0 strictly inside."""
    a = vertices[faces[:, 0]]
    n = np.cross(vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return -np.einsum("nfk,fk->nf", pts[:, None] - a[None], n).max(axis=1)


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_sign_of_convex_shapes_is_exact(shape):
    mesh = (trimesh.creation.icosphere(3, radius=0.08) if shape == "sphere"
            else trimesh.creation.box(extents=(0.1, 0.2, 0.05)))
    rng = np.random.default_rng(1)
    pts = np.concatenate([_points_around(mesh.vertices, 2000, rng, 0.3),
                          _near_surface(mesh.vertices, mesh.faces, 2000, rng, 1e-4)])
    margin = _convex_inside(mesh.vertices, mesh.faces, pts)
    res = signed_distance(mesh.vertices, mesh.faces, pts)
    assert res.method == PSEUDONORMAL
    clear = np.abs(margin) > 1e-9
    np.testing.assert_array_equal(res.distance[clear] < 0, margin[clear] > 0)
    # for a convex shape the inside distance is the plane margin itself
    inside = margin > 0
    np.testing.assert_allclose(-res.distance[inside], margin[inside], atol=1e-12)


def test_sign_of_torus_matches_analytic_shape_away_from_surface():
    big_r, small_r = 0.1, 0.03
    torus = trimesh.creation.torus(big_r, small_r, major_sections=64, minor_sections=32)
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.15, 0.15, (5000, 3))
    level = np.sqrt((np.hypot(pts[:, 0], pts[:, 1]) - big_r) ** 2 + pts[:, 2] ** 2) - small_r
    res = signed_distance(torus.vertices, torus.faces, pts)
    away = np.abs(level) > 1e-3  # polygon chord error is below 2e-4 m here
    assert away.sum() > 4000
    np.testing.assert_array_equal(res.distance[away] < 0, level[away] < 0)


def _open_box():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    top = box.triangles_center[:, 2] > 0.49
    return box.vertices, box.faces[~top]


def _sphere_with_hole():
    s = trimesh.creation.icosphere(3, radius=1.0)
    keep = s.triangles_center[:, 2] < 0.9  # a cap of half-angle ~25 degrees removed
    return s.vertices, s.faces[keep]


def _sphere_with_flipped_duplicates():
    s = trimesh.creation.icosphere(3, radius=1.0)
    dup = s.faces[::7][:, ::-1]  # every 7th face doubled with the opposite orientation
    return s.vertices, np.concatenate([s.faces, dup])


@pytest.mark.parametrize("make, inside_fn, outside_fn, method", [
    (_open_box,
     lambda p: (np.abs(p[:, :2]).max(1) < 0.4) & (p[:, 2] > -0.4) & (p[:, 2] < 0.2),
     lambda p: np.abs(p).max(1) > 0.7, CAPPED),
    (_sphere_with_hole,
     lambda p: np.linalg.norm(p, axis=1) < 0.8,
     lambda p: np.linalg.norm(p, axis=1) > 1.2, CAPPED),
    (_sphere_with_flipped_duplicates,
     lambda p: np.linalg.norm(p, axis=1) < 0.9,
     lambda p: np.linalg.norm(p, axis=1) > 1.1, WINDING_NUMBER),
], ids=["open_box", "sphere_with_hole", "flipped_duplicates"])
def test_sign_of_non_watertight_meshes_uses_winding_number(make, inside_fn, outside_fn, method):
    # open meshes whose boundary loops close with fans sign through the capped mesh where
    # that is provably the winding number's side, and by the winding number elsewhere
    v, f = make()
    md = MeshDistance(v, f)
    assert not md.closed and md.sign_method == method
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.3, 1.3, (6000, 3))
    res = md.signed_distance(pts)
    assert res.method == method
    inside, outside = inside_fn(pts), outside_fn(pts)
    assert inside.sum() > 100 and outside.sum() > 1000
    assert (res.distance[inside] < 0).all()
    assert (res.distance[outside] > 0).all()
    # fcpw picks the triangle in float32: distances agree to float32 resolution of the scale
    sub = slice(0, 300)
    np.testing.assert_allclose(np.abs(res.distance[sub]), brute_force_distance(v, f, pts[sub]),
                               atol=1e-6)


def test_pseudonormal_and_winding_number_agree_on_closed_mesh():
    v, f = _blob()
    rng = np.random.default_rng(4)
    pts = _near_surface(v, f, 3000, rng, 0.01)
    pn = MeshDistance(v, f).signed_distance(pts)
    wn = MeshDistance(v, f, sign_method=WINDING_NUMBER).signed_distance(pts)
    away = np.abs(pn.distance) > 1e-4
    np.testing.assert_array_equal(pn.distance[away] < 0, wn.distance[away] < 0)


def test_self_intersecting_closed_mesh_is_signed_as_the_union():
    a = trimesh.creation.icosphere(3, radius=1.0)
    b = trimesh.creation.icosphere(3, radius=0.7)
    centers = np.array([[0, 0, 0.0], [0.9, 0, 0]])
    v = np.concatenate([a.vertices + centers[0], b.vertices + centers[1]])
    f = np.concatenate([a.faces, b.faces + len(a.vertices)])
    md = MeshDistance(v, f)
    assert md.closed and md.sign_method == HYBRID
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1.3, 1.8, (4000, 3))
    level = np.minimum(np.linalg.norm(pts - centers[0], axis=1) - 1.0,
                       np.linalg.norm(pts - centers[1], axis=1) - 0.7)
    res = md.signed_distance(pts)
    away = np.abs(level) > 0.02  # polygon chord error of icosphere(3) is below 0.005
    np.testing.assert_array_equal(res.distance[away] < 0, level[away] < 0)
    # the points inside one sphere nearest the other's buried sheet are the hard case
    hard = away & (level < 0) & (np.linalg.norm(pts - centers[1], axis=1) > 0.7) \
        & (np.abs(np.linalg.norm(pts - centers[1], axis=1) - 0.7) < -level)
    assert hard.sum() > 20


@pytest.mark.parametrize("inner", ["crossing", "nested", "nested and crossing"])
def test_one_probe_per_patch_flags_the_faces_that_probing_every_face_flags(inner):
    from hoprep.geometry import _topology
    from hoprep.geometry.sdf import _welding

    outer = trimesh.creation.icosphere(3, radius=1.0)
    parts = [(outer.vertices, outer.faces)]
    if "crossing" in inner:
        b = trimesh.creation.icosphere(3, radius=0.7)
        parts.append((b.vertices + [0.9, 0, 0], b.faces))
    if "nested" in inner:
        c = trimesh.creation.icosphere(2, radius=0.3)
        parts.append((c.vertices + [-0.3, 0, 0], c.faces))
    v = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    f = np.concatenate([p[1] + o for p, o in zip(parts, offsets)])
    welding = _welding(v, f, None)
    md = MeshDistance(v, f, sign_method=WINDING_NUMBER)
    probes = []

    def winding(points):
        probes.append(len(points))
        return md.winding_number(points)
    every = _topology.suspect_faces(v, f, welding.faces, 1.0, winding)
    per_patch = _topology.suspect_faces(v, f, welding.faces, 1.0, winding, twins=welding.twins)
    assert probes[0] == len(f) and probes[1] < len(f) // 10
    np.testing.assert_array_equal(per_patch, every)
    if "nested" in inner:   # the inner shell is buried whole
        assert per_patch[-len(parts[-1][1]):].all()


@pytest.mark.parametrize("seed", range(4))
def test_patches_are_the_components_between_crossing_faces_probed_at_their_largest(seed):
    """The union-find patches equal scipy's connected components of the faces joined across
    edges where neither face crosses (numbered alike), each probed at its largest face, the
    lowest-numbered of equal ones."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from hoprep.geometry import _topology
    from hoprep.geometry.sdf import _welding

    rng = np.random.default_rng(seed)
    parts = [trimesh.creation.icosphere(2, radius=r) for r in (1.0, 0.6, 0.3)]
    v = np.concatenate([p.vertices + rng.normal(0, 0.3, 3) for p in parts])
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    f = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    twins = _welding(v, f, None).twins
    crossing = rng.random(len(f)) < 0.1
    area = np.round(rng.random(len(f)), 1)   # ties among equal areas
    patch, probed = _topology._patches(crossing, twins, area)
    face, other = np.repeat(np.arange(len(f)), 3), twins // 3
    keep = ~crossing[face] & ~crossing[other]
    graph = coo_matrix((np.ones(int(keep.sum())), (face[keep], other[keep])), shape=(len(f),) * 2)
    n, labels = connected_components(graph, directed=False)
    np.testing.assert_array_equal(patch, labels)
    by_size = np.lexsort((-area, labels))
    np.testing.assert_array_equal(probed, by_size[np.flatnonzero(np.r_[True, np.diff(labels[by_size]) != 0])])
    assert len(probed) == n > crossing.sum()


def test_only_points_whose_closest_feature_touches_a_flagged_face_take_the_winding_number():
    import igl

    a = trimesh.creation.icosphere(3, radius=1.0)
    b = trimesh.creation.icosphere(3, radius=0.7)
    v = np.concatenate([a.vertices, b.vertices + [0.9, 0, 0]])
    f = np.concatenate([a.faces, b.faces + len(a.vertices)])
    md = MeshDistance(v, f)
    rng = np.random.default_rng(8)
    pts = _near_surface(v, f, 6000, rng, 0.05)
    asked = []
    contains = md.contains
    md.contains = lambda p: (asked.append(len(p)), contains(p))[1]
    res = md.signed_distance(pts)
    exact = np.abs(igl.winding_number(v, f, pts)) >= 0.5
    away = np.abs(res.distance) > 1e-9
    np.testing.assert_array_equal(res.distance[away] < 0, exact[away])
    # the one-ring rule (every face sharing a vertex with a flagged one) sends more points
    flagged, md._flagged = md._flagged, None
    assert flagged.sum() < md.suspect.sum()
    np.testing.assert_array_equal(md.signed_distance(pts).distance, res.distance)
    assert 0 < asked[0] < asked[1]


def test_inverted_and_split_vertex_closed_meshes_keep_inside_negative():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    # one vertex copy per face corner, as in many OBJ files: welding restores closedness
    split_v = box.vertices[box.faces.reshape(-1)]
    split_f = np.arange(len(split_v)).reshape(-1, 3)
    pts = np.array([[0, 0, 0.2], [0, 0, 0.9], [0.49, 0.49, 0.49], [0.6, 0.6, 0.6]])
    expected = [-0.3, 0.4, -0.01, np.sqrt(3) * 0.1]
    for v, f in [(split_v, split_f), (box.vertices, box.faces[:, ::-1])]:
        md = MeshDistance(v, f)
        assert md.closed and md.sign_method == PSEUDONORMAL
        np.testing.assert_allclose(md.signed_distance(pts).distance, expected, atol=1e-12)


def test_degenerate_triangles_are_handled():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0.0]])
    f = np.array([[0, 1, 2], [0, 1, 3]])  # the first face is a zero-area sliver
    pts = np.array([[1.5, -0.5, 0.0], [0.2, 0.2, 0.3], [3.0, 0.0, 0.0]])
    md = MeshDistance(v, f)
    d, _, _ = md.closest(pts)
    np.testing.assert_allclose(d, brute_force_distance(v, f, pts), atol=1e-12)
    np.testing.assert_allclose(d, [0.5, 0.3, 1.0], atol=1e-12)


def test_closest_point_regions():
    a, b, c = np.array([0, 0, 0.0]), np.array([1, 0, 0.0]), np.array([0, 1, 0.0])
    pts = np.array([[0.2, 0.2, 1.0], [-1, -1, 0.0], [2, -0.1, 0.0], [-0.1, 2, 0.0],
                    [0.5, -1, 0.0], [1, 1, 0.0], [-1, 0.5, 0.0]])
    tri = [np.tile(x, (len(pts), 1)) for x in (a, b, c)]
    closest, region = closest_point_on_triangles(pts, *tri)
    np.testing.assert_array_equal(region, [FACE, VERTEX[0], VERTEX[1], VERTEX[2],
                                           EDGE[0], EDGE[1], EDGE[2]])
    np.testing.assert_allclose(closest, [[0.2, 0.2, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0],
                                         [0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0]], atol=1e-15)


def _random_and_degenerate_triangles(rng, n):
    """Corners a, b, c (n, 3) and points (n, 3); the first 300 triangles are slivers: 100
    collinear ones, 100 with a repeated corner, 100 points."""
    a, b, c = (rng.normal(size=(n, 3)) for _ in range(3))
    b[:100] = a[:100] + 0.5 * (c[:100] - a[:100])
    b[100:200] = a[100:200]
    b[200:300] = c[200:300] = a[200:300]
    return a, b, c, rng.normal(scale=2.0, size=(n, 3))


def test_closest_point_on_random_and_degenerate_triangles():
    n = 3000
    a, b, c, pts = _random_and_degenerate_triangles(np.random.default_rng(11), n)
    closest, region = closest_point_on_triangles(pts, a, b, c)
    ref = np.array([brute_force_distance(np.stack([a[i], b[i], c[i]]), np.array([[0, 1, 2]]),
                                         pts[i:i + 1])[0] for i in range(n)])
    np.testing.assert_allclose(np.linalg.norm(pts - closest, axis=1), ref, rtol=0, atol=1e-12)
    # the region names the feature holding the closest point
    corners = np.stack([a, b, c], axis=1)
    for k in range(3):
        at = region == VERTEX[k]
        np.testing.assert_allclose(closest[at], corners[at, k], rtol=0, atol=1e-14)
        on = region == EDGE[k]
        s, e = corners[on, k], corners[on, (k + 1) % 3]
        # on the segment from s to e, strictly between its ends
        cross = np.linalg.norm(np.cross(closest[on] - s, e - s), axis=1)
        assert cross.max() < 1e-12 * max(1.0, np.abs(e - s).max())
        assert (np.linalg.norm(closest[on] - s, axis=1) > 0).all()
        assert (np.linalg.norm(closest[on] - e, axis=1) > 0).all()
    assert {FACE, *VERTEX, *EDGE} <= set(region[300:].tolist())
    assert not (region[:300] == FACE).any()  # no interior to a zero-area triangle


def test_compiled_triangle_table_gives_the_array_formulation_bit_for_bit():
    from hoprep.geometry._triangle import TriangleTable, _closest_rel, _edge_dots

    rng = np.random.default_rng(13)
    n = 4000
    a, b, c, pts = _random_and_degenerate_triangles(rng, n)
    pts[300:600] = a[300:600]                            # exactly on a corner
    pts[600:900] = 0.5 * (a[600:900] + b[600:900])       # on an edge
    verts = np.stack([a, b, c], axis=1).reshape(-1, 3)
    faces = np.arange(3 * n).reshape(-1, 3)
    shuffled = rng.permutation(n)                        # faces looked up out of order
    closest_t, region, offset = TriangleTable(verts, faces).closest(
        np.ascontiguousarray(pts[shuffled].T), shuffled)
    ref_closest, ref_region = closest_point_on_triangles(pts, a, b, c)
    t = [np.ascontiguousarray(x.T) for x in (b - a, c - a, c - b, pts - a)]
    rel, _ = _closest_rel(t[3], t[0], t[1], _edge_dots(t[0], t[1], t[2]))
    np.testing.assert_array_equal(closest_t.T, ref_closest[shuffled])
    np.testing.assert_array_equal(region, ref_region[shuffled])
    np.testing.assert_array_equal(offset.T, (t[3] - rel).T[shuffled])
    assert {FACE, *VERTEX, *EDGE} <= set(region.tolist())


def test_cached_winding_number_matches_the_one_shot_call():
    v, f = _blob()
    pts = _points_around(v, 400, np.random.default_rng(12))
    md = MeshDistance(v, f, sign_method=WINDING_NUMBER)
    first, again = md.winding_number(pts), md.winding_number(pts[::-1])
    np.testing.assert_array_equal(first, winding_number(v, f, pts))
    np.testing.assert_array_equal(again, first[::-1])
    assert md.closed is None  # the forced winding-number sign skips the topology


def test_winding_number_and_contains():
    s = trimesh.creation.icosphere(3, radius=1.0)
    rng = np.random.default_rng(5)
    pts = rng.uniform(-1.5, 1.5, (500, 3))
    r = np.linalg.norm(pts, axis=1)
    away = np.abs(r - 1) > 0.02
    fast = winding_number(s.vertices, s.faces, pts)
    exact = winding_number(s.vertices, s.faces, pts, exact=True)
    np.testing.assert_allclose(exact[away], (r[away] < 1).astype(float), atol=1e-6)
    np.testing.assert_allclose(fast[away], exact[away], atol=1e-2)
    np.testing.assert_array_equal(contains(s.vertices, s.faces, pts)[away], r[away] < 1)
    md = MeshDistance(s.vertices, s.faces)
    np.testing.assert_array_equal(md.contains(pts), contains(s.vertices, s.faces, pts))
    # orientation flip does not change what is inside
    np.testing.assert_array_equal(contains(s.vertices, s.faces[:, ::-1], pts)[away], r[away] < 1)


def test_reuse_and_empty_queries():
    v, f = _blob()
    md = MeshDistance(v, f)
    pts = _points_around(v, 50, np.random.default_rng(6))
    np.testing.assert_array_equal(md.signed_distance(pts).distance,
                                  md.signed_distance(pts).distance)
    assert md.signed_distance(np.zeros((0, 3))).distance.shape == (0,)
    assert md.contains(np.zeros((0, 3))).shape == (0,)


def test_bad_input_is_rejected():
    v, f = _open_box()
    with pytest.raises(InputError, match="closed"):
        MeshDistance(v, f, sign_method=PSEUDONORMAL)
    with pytest.raises(InputError, match="sign_method"):
        MeshDistance(v, f, sign_method="vote")
    with pytest.raises(InputError, match="points"):
        signed_distance(v, f, np.zeros((4, 2)))


def test_result_does_not_depend_on_point_order_or_batching():
    # queries are reordered along a Morton curve inside, and processed in chunks of 8,192
    # points (10,000 points: two chunks; 2,500: one); results must come back in place
    v, f = _blob()
    rng = np.random.default_rng(8)
    pts = _near_surface(v, f, 10000, rng, 0.005)
    perm = rng.permutation(len(pts))
    md = MeshDistance(v, f)
    a, b = md.signed_distance(pts), md.signed_distance(pts[perm])
    np.testing.assert_array_equal(a.distance[perm], b.distance)
    np.testing.assert_array_equal(a.face[perm], b.face)
    np.testing.assert_array_equal(a.closest_point[perm], b.closest_point)
    pieces = [md.signed_distance(part) for part in np.array_split(pts, 4)]
    np.testing.assert_allclose(np.concatenate([p.distance for p in pieces]), a.distance,
                               rtol=0, atol=1e-12)


def test_mesh_far_from_origin_keeps_float64_accuracy():
    # fcpw is float32; centring on the mesh keeps the choice of triangle accurate
    v, f = _blob()
    far = v + np.array([120.0, -80.0, 300.0])
    rng = np.random.default_rng(9)
    pts = _near_surface(far, f, 300, rng, 0.003)
    res = signed_distance(far, f, pts)
    np.testing.assert_allclose(np.abs(res.distance), brute_force_distance(far, f, pts),
                               atol=1e-6)
    near = signed_distance(v, f, pts - np.array([120.0, -80.0, 300.0]))
    np.testing.assert_array_equal(res.distance < 0, near.distance < 0)


@pytest.mark.parametrize("sign_method", ["auto", "winding-number"])
def test_few_queries_build_gives_the_same_distances(sign_method):
    # the other BVH split and the per-query triangle table change the speed, not the answer
    v, f = _blob(subdiv=3)
    rng = np.random.default_rng(10)
    pts = np.concatenate([_near_surface(v, f, 300, rng, 0.004), v[:20]])
    full = MeshDistance(v, f, sign_method).signed_distance(pts)
    light = MeshDistance(v, f, sign_method, few_queries=True).signed_distance(pts)
    np.testing.assert_array_equal(light.distance, full.distance)
    # a point nearest to a shared vertex or edge may get another of its faces (same point,
    # up to the rounding of that face's arithmetic)
    np.testing.assert_allclose(light.closest_point, full.closest_point, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.abs(light.distance), brute_force_distance(v, f, pts),
                               rtol=0, atol=1e-8)


def test_cached_welding_is_reused_only_when_it_welds_the_vertices_exactly():
    # seam-split sphere (one vertex copy per face corner), posed by a similarity transform:
    # a structure built with the first pose's welding gives bit-identical answers
    sphere = trimesh.creation.icosphere(subdivisions=3)
    split_v = sphere.vertices[sphere.faces.reshape(-1)]
    split_f = np.arange(len(split_v)).reshape(-1, 3)
    first = MeshDistance(split_v, split_f)
    assert first.closed and len(first.topology.representative) == len(sphere.vertices)
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    posed = split_v @ rot.T * 0.37 + [0.1, -0.2, 0.05]
    pts = np.random.default_rng(3).normal(size=(2000, 3)) * 0.4
    fresh = MeshDistance(posed, split_f)
    cached = MeshDistance(posed, split_f, topology=first.topology)
    assert cached.topology is first.topology
    a, b = fresh.signed_distance(pts), cached.signed_distance(pts)
    assert np.array_equal(a.distance, b.distance) and np.array_equal(a.face, b.face)
    # one seam copy moved apart: the welding no longer holds, so it is recomputed (and the
    # mesh, now open there, takes the winding-number sign as a fresh build does)
    torn = posed.copy()
    torn[0] += 1e-3
    rebuilt = MeshDistance(torn, split_f, topology=first.topology)
    assert rebuilt.topology is not first.topology
    assert rebuilt.closed is MeshDistance(torn, split_f).closed is False
    # two vertices brought together: the cached welding would miss the merge
    merged_v = sphere.vertices.copy()
    merged_v[1] = merged_v[0]
    base = MeshDistance(sphere.vertices, sphere.faces)
    assert MeshDistance(merged_v, sphere.faces, topology=base.topology).topology is not base.topology


def test_winding_guess_decides_only_away_from_the_threshold():
    # an open sphere (a few faces removed): every point takes the winding-number sign
    sphere = trimesh.creation.icosphere(subdivisions=3)
    faces = np.delete(sphere.faces, [0, 1, 2, 40], axis=0)
    pts = np.random.default_rng(4).normal(size=(3000, 3)) * 0.7
    own = MeshDistance(sphere.vertices, faces)
    assert own.sign_method == WINDING_NUMBER
    expected = own.signed_distance(pts).distance
    # the same model in another pose, its hierarchy queried with the points mapped there
    rot = trimesh.transformations.rotation_matrix(1.1, [0, 1, 1])[:3, :3]
    other = MeshDistance(sphere.vertices @ rot.T * 2.0, faces)
    guessed = MeshDistance(sphere.vertices, faces,
                           winding_guess=lambda p: other.winding_number(p @ rot.T * 2.0))
    assert np.array_equal(guessed.signed_distance(pts).distance, expected)
    assert guessed._winding is None   # no point near the threshold: the own hierarchy never built
    # a guess at the threshold everywhere defers to the mesh's own winding number ...
    unsure = MeshDistance(sphere.vertices, faces, winding_guess=lambda p: np.full(len(p), 0.5 + 0.2))
    assert np.array_equal(unsure.signed_distance(pts).distance, expected)
    # ... and a confident one is taken as it is (so the margin is what keeps answers equal)
    wrong = MeshDistance(sphere.vertices, faces, winding_guess=lambda p: np.ones(len(p)))
    assert (wrong.signed_distance(pts).distance <= 0).all()


def test_pseudo_normals_equal_the_per_corner_formula_bit_for_bit():
    from hoprep.geometry import _topology
    from hoprep.geometry._arrays import face_normals

    v, f = _blob()
    w = _topology.weld_by_position(v)
    faces = w[1][f]
    twins = _topology.edge_twins(faces)
    verts = v[w[0]]
    face_n, edge_n, vertex_n = _topology.pseudo_normals(verts, faces, twins)
    # the formula written out corner by corner
    unit, _ = face_normals(verts, faces)
    tri = verts[faces]
    ref = np.zeros_like(verts)
    for k in range(3):
        e1 = tri[:, (k + 1) % 3] - tri[:, k]
        e2 = tri[:, (k + 2) % 3] - tri[:, k]
        dot = (e1[:, 0] * e2[:, 0] + e1[:, 1] * e2[:, 1]) + e1[:, 2] * e2[:, 2]
        cos = dot / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
        weighted = np.arccos(np.clip(cos, -1.0, 1.0))[:, None] * unit
        for axis in range(3):
            ref[:, axis] += np.bincount(faces[:, k], weighted[:, axis], len(verts))
    assert np.array_equal(vertex_n.view(np.uint64), ref.view(np.uint64))
    assert np.array_equal(face_n, unit)
    face_of = np.repeat(np.arange(len(faces)), 3)
    assert np.array_equal(edge_n.reshape(-1, 3), unit[face_of] + unit[face_of[twins]])
    # the sign test's feature normals: face (0), vertex k (1 + k), edge k (4 + k) of a face,
    # the offsets' dot products summed x, y, then z
    rng = np.random.default_rng(5)
    face = rng.integers(0, len(faces), 700)
    region = rng.integers(0, 7, 700).astype(np.int8)
    offset = rng.normal(size=(3, 700))
    normal = np.stack([face_n[face], vertex_n[faces[face, 0]], vertex_n[faces[face, 1]],
                       vertex_n[faces[face, 2]], edge_n[face, 0], edge_n[face, 1],
                       edge_n[face, 2]])[region, np.arange(700)]
    for flip in (1.0, -1.0):
        ref = (offset[0] * (flip * normal[:, 0]) + offset[1] * (flip * normal[:, 1])) \
            + offset[2] * (flip * normal[:, 2])
        side = _topology.feature_side(offset, face, region, face_n, edge_n, vertex_n, faces, flip)
        assert np.array_equal(side.view(np.uint64), ref.view(np.uint64))


def test_large_winding_number_batches_keep_their_values_and_order():
    from hoprep.geometry.sdf import FastWindingNumber

    v, f = _blob()
    pts = _points_around(v, 9000, np.random.default_rng(3))
    fwn = FastWindingNumber(v, f)
    np.testing.assert_array_equal(fwn(pts), winding_number(v, f, pts))
    coarse = fwn(pts, accuracy=1.5)
    assert np.abs(coarse - fwn(pts)).max() < 0.05


def _sphere_with_small_holes(seed=0):
    """A bumpy sphere (5,120 faces) with vertices split along a seam and three faces removed."""
    s = trimesh.creation.icosphere(4, radius=1.0)
    v = np.asarray(s.vertices) * (1 + 0.1 * np.sin(4 * np.asarray(s.vertices)[:, :1]))
    f = np.asarray(s.faces)
    side = v[f].mean(axis=1)[:, 0] > 0
    used = np.unique(f[side])
    copy = np.full(len(v), -1)
    copy[used] = len(v) + np.arange(len(used))
    f = f.copy()
    f[side] = copy[f[side]]
    v = np.concatenate([v, v[used]])
    drop = np.random.default_rng(seed).choice(len(f), 3, replace=False)
    return v, np.delete(f, drop, axis=0)


def test_capped_sign_is_the_exact_winding_number_side():
    import igl

    v, f = _sphere_with_small_holes()
    md = MeshDistance(v, f)
    assert md.sign_method == CAPPED and len(md.topology.loops) == 3
    rng = np.random.default_rng(1)
    near = v[rng.integers(len(v), size=3000)] + rng.normal(0, 0.05, (3000, 3))
    pts = np.concatenate([near, rng.uniform(-1.5, 1.5, (2000, 3))])
    res = md.signed_distance(pts)
    exact = np.abs(igl.winding_number(v, f, pts)) >= 0.5
    np.testing.assert_array_equal(res.distance < 0, exact)
    forced = MeshDistance(v, f, sign_method="winding-number").signed_distance(pts)
    np.testing.assert_array_equal(np.abs(res.distance), np.abs(forced.distance))
    # the caps decide almost everywhere; the winding number only near the holes
    certain = md._cap_certain(pts, np.abs(res.distance))
    assert certain.mean() > 0.95
    hole_centres = md._caps[0]
    assert not md._cap_certain(hole_centres, np.zeros(len(hole_centres))).any()


def test_a_large_opening_leaves_its_points_to_the_winding_number():
    # a hemisphere bowl: the cap of its rim is as large as the bowl, so no point near the
    # bowl is certain, and the signs are the winding number's
    import igl

    s = trimesh.creation.icosphere(3, radius=1.0)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)[s.triangles_center[:, 2] < 0]
    md = MeshDistance(v, f)
    assert md.sign_method == CAPPED
    pts = np.random.default_rng(2).uniform(-1.2, 1.2, (3000, 3))
    res = md.signed_distance(pts)
    assert md._cap_certain(pts, np.abs(res.distance)).mean() < 0.05
    np.testing.assert_array_equal(res.distance < 0, np.abs(igl.winding_number(v, f, pts)) >= 0.5)


def test_a_pinched_or_non_manifold_boundary_is_not_capped():
    from hoprep.geometry._topology import cap_faces

    s = trimesh.creation.icosphere(2, radius=1.0)
    f = np.asarray(s.faces)
    # two holes sharing one vertex: that vertex starts two boundary edges
    shared = f[0, 0]
    touching = np.flatnonzero((f == shared).any(axis=1))
    pinched = np.delete(f, touching[[0, 3]], axis=0)
    assert cap_faces(pinched, len(s.vertices)) is None
    assert cap_faces(np.concatenate([f[1:], f[1:2]]), len(s.vertices)) is None   # a face twice
    assert cap_faces(f, len(s.vertices)) is None                                # closed


def test_weld_by_position_is_numpy_unique_of_the_rows():
    """The lexsort weld gives np.unique(axis=0)'s representatives and inverse, with repeated
    rows, zeros of both signs (equal, as numpy compares them) and one row."""
    from hoprep.geometry import _topology

    rng = np.random.default_rng(7)
    for n in (1, 7, 3000):
        rows = rng.normal(size=(n, 3)).round(1)
        rows[rng.random((n, 3)) < 0.3] = 0.0
        rows[(rng.random((n, 3)) < 0.5) & (rows == 0)] = -0.0
        v = rows[rng.integers(0, n, 2 * n)]
        _, rep, inv = np.unique(v, axis=0, return_index=True, return_inverse=True)
        got_rep, got_inv = _topology.weld_by_position(v)
        assert np.array_equal(got_rep, rep) and np.array_equal(got_inv, inv.reshape(-1))
