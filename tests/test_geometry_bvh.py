"""The exact closest-triangle tree (hoprep.geometry._bvh): against brute force, on moved
copies, in MeshDistance."""

import numpy as np
import pytest
import trimesh

from hoprep.errors import InputError
from hoprep.geometry import TriangleTree
from hoprep.geometry._triangle import TriangleTable
from hoprep.geometry.sdf import MeshDistance


def _brute_d2(vertices, faces, points):
    """(N, F) squared distances of every point to every face (the float64 step's formula)."""
    table = TriangleTable(np.asarray(vertices, float), np.asarray(faces, np.int64))
    out = np.empty((len(points), len(faces)))
    for i, p in enumerate(np.asarray(points, float)):
        offset = table.closest(np.repeat(p[:, None], len(faces), axis=1), np.arange(len(faces)))[2]
        out[i] = (offset ** 2).sum(axis=0)
    return out


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.fixture(scope="module")
def blob():
    """A bumpy closed surface (1,280 faces) and points near it, far from it and inside."""
    sphere = trimesh.creation.icosphere(3)
    v = np.asarray(sphere.vertices)
    v = v * (1 + 0.2 * np.sin(3 * v[:, :1]) * np.cos(2 * v[:, 1:2]))
    rng = np.random.default_rng(0)
    near = v[rng.integers(len(v), size=300)] + rng.normal(0, 0.05, (300, 3))
    far = rng.uniform(-4, 4, (200, 3))
    return v, np.asarray(sphere.faces), np.concatenate([near, far, 0.3 * far[:50] / 4])


def test_closest_faces_are_the_least_squared_distance(blob):
    v, f, pts = blob
    face = TriangleTree(v, f).closest_faces(pts)
    d2 = _brute_d2(v, f, pts)
    picked = d2[np.arange(len(pts)), face]
    np.testing.assert_allclose(picked, d2.min(axis=1), rtol=1e-14, atol=1e-15)


def test_triangle_soup_with_degenerate_and_far_apart_faces():
    rng = np.random.default_rng(3)
    v = rng.uniform(-1, 1, (90, 3))
    v[10] = v[11]                      # a zero-length edge
    v[20:23] = v[20] + [[0, 0, 0], [1e-3, 0, 0], [2e-3, 0, 0]]   # a zero-area sliver
    f = rng.permutation(90).reshape(30, 3)
    f[0] = (10, 11, 12)
    f[1] = (20, 21, 22)
    pts = rng.uniform(-2, 2, (400, 3))
    face = TriangleTree(v, f).closest_faces(pts)
    d2 = _brute_d2(v, f, pts)
    np.testing.assert_allclose(d2[np.arange(len(pts)), face], d2.min(axis=1), rtol=1e-14, atol=1e-15)


def test_ties_go_to_the_lowest_face_index():
    # integer coordinates: every squared distance below is exact, so the ties are exact
    box = trimesh.creation.box(extents=(2, 2, 2))
    v, f = np.round(box.vertices), np.asarray(box.faces)
    corner = np.array([2.0, 2.0, 2.0])             # nearest feature: vertex (1, 1, 1)
    at_corner = np.flatnonzero((v[f] == 1).all(axis=2).any(axis=1))
    assert len(at_corner) > 1
    assert TriangleTree(v, f).closest_faces([corner])[0] == at_corner.min()


def test_a_moved_copy_answers_as_its_own_tree(blob):
    v, f, pts = blob
    rot = _rotation(1)
    moved_v, moved_p = 0.37 * v @ rot.T + [0.2, -1.0, 3.0], 0.37 * pts @ rot.T + [0.2, -1.0, 3.0]
    tree = TriangleTree(v, f)
    d2 = _brute_d2(moved_v, f, moved_p).min(axis=1)
    for r in (rot, np.eye(3), _rotation(7)):   # the move's rotation, or any other: still exact
        face = tree.moved(moved_v, r).closest_faces(moved_p)
        picked = _brute_d2(moved_v, f, moved_p)[np.arange(len(pts)), face]
        np.testing.assert_allclose(picked, d2, rtol=1e-14, atol=1e-15)


def test_a_float32_pose_rotation_is_made_orthonormal(blob):
    v, f, pts = blob
    rot = _rotation(2).astype(np.float32) * np.float32(1 + 1e-3)   # not a rotation: axes 0.1% long
    moved_v, moved_p = v @ rot.T.astype(float), pts @ rot.T.astype(float)
    face = TriangleTree(v, f).moved(moved_v, rot).closest_faces(moved_p)
    d2 = _brute_d2(moved_v, f, moved_p)
    np.testing.assert_allclose(d2[np.arange(len(pts)), face], d2.min(axis=1), rtol=1e-14, atol=1e-15)


def test_a_mapped_copy_answers_exactly_whatever_the_map(blob):
    """TriangleTree.mapped carries the extents through the map: exact for the copy's own map
    (a float32 pose and a float32 copy of the original, as an object model's pairs), for a
    wrong map (the departure widens the bounds) and for a singular one (refit instead)."""
    v, f, pts = blob
    shape = TriangleTree(v.astype(np.float32).astype(float), f).shape
    rot = _rotation(3).astype(np.float32).astype(float)          # orthonormal to ~1e-7 only
    linear, offset = 0.42 * rot, np.array([0.3, -0.2, 0.1])
    copy_v, copy_p = v @ linear.T + offset, pts @ linear.T + offset  # from the float64 vertices
    d2 = _brute_d2(copy_v, f, copy_p)
    best = d2.min(axis=1)
    for m, b in ((linear, offset), (np.eye(3), np.zeros(3)), (0.42 * _rotation(8), offset),
                 (np.zeros((3, 3)), offset)):
        tree = TriangleTree.mapped(shape, copy_v, m, b)
        face = tree.closest_faces(copy_p)
        np.testing.assert_allclose(d2[np.arange(len(pts)), face], best, rtol=1e-14, atol=1e-15)
    # the copy's map: every node's carried extents hold its triangles along its axes, whose
    # matrix has norm at most 1 (the squared gaps along them sum to at most the distance)
    tree = TriangleTree.mapped(shape, copy_v, linear, offset)
    tri, nodes = tree._triangles, tree._nodes
    for i in range(len(shape.left)):
        axes = nodes[i, 12:21].reshape(3, 3)
        assert np.linalg.norm(axes, 2) <= 1.0
        along = tri[shape.first[i]:shape.last[i]].reshape(-1, 3) @ axes.T
        assert (along >= nodes[i, 6:9]).all() and (along <= nodes[i, 9:12]).all(), i
    # the extents of the nodes fit from their corners (up to 256 triangles) are a refit's,
    # to the departure (float32 rounding)
    refit = TriangleTree.on(shape, copy_v, rot)._nodes
    small = shape.last - shape.first <= 256
    width = lambda n: n[small, 9:12] - n[small, 6:9]
    assert np.abs(width(nodes) - width(refit)).max() < 1e-6


def test_the_walks_closest_points_are_the_triangle_tables_bit_for_bit():
    """TriangleTree.closest: the faces of closest_faces, and the closest points, regions and
    offsets TriangleTable gives for them, on a soup with a zero-length edge and a sliver."""
    rng = np.random.default_rng(11)
    v = rng.uniform(-1, 1, (120, 3))
    v[10] = v[11]
    v[20:23] = v[20] + [[0, 0, 0], [1e-3, 0, 0], [2e-3, 0, 0]]
    f = rng.permutation(120).reshape(40, 3)
    f[0], f[1] = (10, 11, 12), (20, 21, 22)
    pts = np.concatenate([rng.uniform(-2, 2, (500, 3)), v[f[:2]].mean(axis=1)])
    tree = TriangleTree(v, f)
    face, closest, region, offset = tree.closest(pts)
    assert np.array_equal(face, tree.closest_faces(pts))
    ref_closest, ref_region, ref_offset = TriangleTable(v, f).closest(np.ascontiguousarray(pts.T), face)
    assert np.array_equal(closest.view(np.uint64), ref_closest.view(np.uint64))
    assert np.array_equal(offset.view(np.uint64), ref_offset.view(np.uint64))
    assert np.array_equal(region, ref_region) and set(np.unique(region)) > {0}
    empty = tree.closest(np.zeros((0, 3)))
    assert empty[0].shape == (0,) and empty[1].shape == (3, 0)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="F >= 1"):
        TriangleTree(np.zeros((3, 3)), np.zeros((0, 3), int))
    tree = TriangleTree(np.eye(3), [[0, 1, 2]])
    with pytest.raises(ValueError, match="rotation"):
        tree.moved(np.eye(3), np.eye(2))
    assert tree.closest_faces(np.zeros((0, 3))).shape == (0,)
    box = trimesh.creation.box()
    with pytest.raises(InputError, match="closest_triangles has 1 faces"):
        MeshDistance(box.vertices, box.faces, closest_triangles=tree)


def test_mesh_distance_with_the_tree_is_the_exact_box_distance():
    box = trimesh.creation.box(extents=(2, 2, 2))
    rng = np.random.default_rng(5)
    pts = rng.uniform(-3, 3, (2000, 3))
    exact = np.linalg.norm(np.maximum(np.abs(pts) - 1, 0), axis=1)
    inside = (np.abs(pts) < 1).all(axis=1)
    exact[inside] = -(1 - np.abs(pts[inside])).min(axis=1)
    with_tree = MeshDistance(box.vertices, box.faces,
                             closest_triangles=TriangleTree(box.vertices, box.faces))
    res = with_tree.signed_distance(pts)
    np.testing.assert_allclose(res.distance, exact, atol=1e-14)
    plain = MeshDistance(box.vertices, box.faces).signed_distance(pts)
    assert np.abs(plain.distance - res.distance).max() < 1e-7
    assert res.method == plain.method == "pseudonormal"


def test_every_node_bound_holds_its_triangles():
    # inner nodes above _EXACT_FIT triangles take their extents from their children's bounds
    sphere = trimesh.creation.icosphere(5)                     # 20,480 faces: 10 levels
    rot = _rotation(4)
    v = np.asarray(sphere.vertices) * [1.0, 0.6, 0.3] @ rot.T
    tree = TriangleTree(np.asarray(sphere.vertices), sphere.faces).moved(v, rot)
    shape, tri = tree.shape, tree._triangles
    box, slab, axes = tree._nodes[:, 0:6], tree._nodes[:, 6:12], tree._nodes[:, 12:21]
    np.testing.assert_array_equal(axes.reshape(-1, 3, 3), shape.axes)
    big = 0
    for i in range(len(shape.left)):
        corners = tri[shape.first[i]:shape.last[i]].reshape(-1, 3)
        assert (corners >= box[i, :3]).all() and (corners <= box[i, 3:]).all()
        along = corners @ shape.axes[i].T
        assert (along >= slab[i, :3]).all() and (along <= slab[i, 3:]).all(), i
        big += shape.last[i] - shape.first[i] > 256
    assert big > 10


def test_the_visiting_order_changes_no_answer(blob):
    v, f, pts = blob
    tree = TriangleTree(v, f)
    shuffled = np.random.default_rng(5).permutation(len(pts))
    np.testing.assert_array_equal(tree.closest_faces(pts, visit=shuffled), tree.closest_faces(pts))
    with pytest.raises(ValueError, match="visit"):
        tree.closest_faces(pts, visit=shuffled[:-1])


def _lowest_touching_by_hand(v, f, face, region):
    """The tie rule written out: the face, or the lowest face sharing the closest vertex or
    the closest edge (by vertex positions, so independent of any welding)."""
    out = []
    for g, r in zip(face, region):
        if r == 0:
            out.append(g)
            continue
        corners = [f[g][r - 1]] if r <= 3 else [f[g][r - 4], f[g][(r - 3) % 3]]
        touching = [h for h in range(len(f)) if all(
            (v[f[h]] == v[c]).all(axis=1).any() for c in corners)]
        out.append(min(touching))
    return np.array(out)


@pytest.mark.parametrize("backend", ["fcpw", "tree"])
def test_a_closest_vertex_or_edge_gives_the_lowest_touching_face(backend):
    # points outside a box near its corners and edges: the closest feature is a vertex or an
    # edge shared by several equally near faces, and fcpw and the tree pick among them by
    # rounding; the reported face follows the stated rule instead
    box = trimesh.creation.box(extents=(2, 2, 2))
    v, f = np.asarray(box.vertices, float), np.asarray(box.faces)
    rng = np.random.default_rng(2)
    pts = np.concatenate([np.sign(rng.normal(size=(60, 3))) * (1 + rng.uniform(0.1, 1, (60, 3))),
                          np.c_[rng.uniform(-0.9, 0.9, 40), 1 + rng.uniform(0.1, 1, (40, 2))],
                          rng.uniform(-3, 3, (100, 3))])
    tree = TriangleTree(v, f) if backend == "tree" else None
    result = MeshDistance(v, f, closest_triangles=tree).signed_distance(pts)
    region = TriangleTable(v, f).closest(np.ascontiguousarray(pts.T), result.face)[1]
    assert (region[:100] != 0).all()   # the corner and edge points do meet a vertex or an edge
    np.testing.assert_array_equal(result.face, _lowest_touching_by_hand(v, f, result.face, region))
    d2 = _brute_d2(v, f, pts)
    np.testing.assert_allclose(d2[np.arange(len(pts)), result.face], d2.min(axis=1), rtol=1e-12, atol=1e-14)


def test_the_tie_rule_makes_both_backends_agree_on_a_posed_hand(mano_root):
    from hoprep.mano import ManoLayer, load_mano

    model = load_mano(mano_root, "right")
    rng = np.random.default_rng(4)
    v = ManoLayer(model, use_pca=False)(rng.normal(0.0, 0.3, (1, 48))).vertices[0]
    f = model.faces_closed.astype(np.int64)
    pts = v[rng.integers(len(v), size=2000)] + rng.normal(0, 0.02, (2000, 3))
    fcpw_face = MeshDistance(v, f).signed_distance(pts).face
    tree_face = MeshDistance(v, f, closest_triangles=TriangleTree(v, f)).signed_distance(pts).face
    region = TriangleTable(v, f).closest(np.ascontiguousarray(pts.T), tree_face)[1]
    assert (region != 0).sum() > 500   # most points off the hand meet a vertex or an edge
    # the backends pick different faces among tied ones; the rule leaves only rounding-level
    # near-ties (fcpw's float32 pick) to differ
    d2 = _brute_d2(v, f, pts)
    differ = np.flatnonzero(fcpw_face != tree_face)
    assert len(differ) <= 0.01 * len(pts)
    gap = np.sqrt(d2[differ, fcpw_face[differ]]) - np.sqrt(d2[differ, tree_face[differ]])
    assert np.abs(gap).max(initial=0) <= 1e-7
