"""The block k-d tree's nearest neighbours are exact: against scipy's cKDTree and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hoprep.geometry import _kdtree
from hoprep.geometry.nn import PointTree


def brute_force(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Squared distance from each query to its nearest point, by comparing all pairs."""
    diff = queries[:, None, :] - points[None, :, :]
    return ((diff[..., 0] ** 2 + diff[..., 1] ** 2) + diff[..., 2] ** 2).min(axis=1)


def surface_points(n: int, seed: int, center=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Points on a wavy torus-like surface (metres): dense in 2-D, thin in 3-D."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    r = 0.01 + 0.002 * np.sin(5 * u)
    return np.asarray(center) + np.c_[(0.04 + r * np.cos(v)) * np.cos(u),
                                      (0.04 + r * np.cos(v)) * np.sin(u), r * np.sin(v)]


def assert_exact(tree: PointTree, queries, sq: np.ndarray, idx: np.ndarray,
                 scale: float = 1.0, shift=(0.0, 0.0, 0.0)) -> None:
    """``idx`` are nearest points of the mapped tree, ``sq`` their squared distances."""
    q = queries.points if isinstance(queries, PointTree) else np.asarray(queries)
    mapped = tree.points * scale + np.asarray(shift)
    ref_d, ref_i = cKDTree(mapped).query(q, k=2)
    diff = mapped[idx] - q
    np.testing.assert_array_equal(sq, (diff[:, 0] ** 2 + diff[:, 1] ** 2) + diff[:, 2] ** 2)
    np.testing.assert_allclose(np.sqrt(sq), ref_d[:, 0], rtol=1e-12, atol=1e-15)
    # Indices agree wherever the nearest point is unique (random data: everywhere).
    unique = ref_d[:, 0] < ref_d[:, 1] if len(tree.points) > 1 else np.ones(len(q), bool)
    np.testing.assert_array_equal(idx[unique], ref_i[unique, 0])


@pytest.mark.parametrize("leaf_size", [1, 4, 16, 64])
def test_surface_to_surface_both_ways_matches_ckdtree(leaf_size):
    gt = PointTree(surface_points(6000, 0, (0.0, 0.0, 0.5)), leaf_size)
    pred = PointTree(surface_points(5000, 1, (0.003, -0.002, 0.501)), leaf_size)
    s, t = 1.07, np.array([0.002, 0.001, -0.03])
    sq, idx = pred.query(gt, s, t)                  # GT points -> mapped prediction
    assert_exact(pred, gt, sq, idx, s, t)
    sq, idx = gt.query_moved(pred, s, t)            # mapped prediction points -> GT
    moved = pred.points * s + t
    ref_d, ref_i = cKDTree(gt.points).query(moved)
    np.testing.assert_array_equal(idx, ref_i)
    np.testing.assert_allclose(np.sqrt(sq), ref_d, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("leaf_size", [1, 5, 16, 40, 200])
def test_query_blocks_cover_every_point_once_in_groups(leaf_size):
    tree = PointTree(surface_points(3000, 7), leaf_size)
    b_start, b_end, g_first = tree._blocks
    # Blocks tile [0, N) in order, each of 1 to _WIDTH points inside one leaf.
    assert b_start[0] == 0 and b_end[-1] == len(tree.points)
    np.testing.assert_array_equal(b_start[1:], b_end[:-1])
    assert np.all((b_end - b_start >= 1) & (b_end - b_start <= _kdtree._WIDTH))
    leaves = [(s, e) for s, e, c in zip(tree._start, tree._end, tree._left) if c < 0]
    assert all(any(s <= bs and be <= e for s, e in leaves) for bs, be in zip(b_start, b_end))
    # Groups hold whole blocks, in order, and at most _GROUP points unless a single leaf.
    assert g_first[0] == 0 and g_first[-1] == len(b_start) and np.all(np.diff(g_first) > 0)
    for g in range(len(g_first) - 1):
        size = b_end[g_first[g + 1] - 1] - b_start[g_first[g]]
        assert size <= max(_kdtree._GROUP, leaf_size)


def test_tree_order_queries_equal_input_order_queries():
    gt = PointTree(surface_points(4000, 4))
    pred = PointTree(surface_points(3500, 5) * 0.97)
    s, t = 1.02, np.array([0.001, -0.002, 0.0005])
    sq_t, found_t = pred.query_tree_order(gt, s, t)
    sq, idx = pred.query(gt, s, t)
    np.testing.assert_array_equal(sq[gt.order], sq_t)
    np.testing.assert_array_equal(idx[gt.order], pred.order[found_t])
    sq_t, found_t = gt.query_moved_tree_order(pred, s, t, np.zeros(len(pred.points), np.int64))
    sq, idx = gt.query_moved(pred, s, t)
    np.testing.assert_array_equal(sq[pred.order], sq_t)
    np.testing.assert_array_equal(idx[pred.order], gt.order[found_t])
    np.testing.assert_array_equal(gt.tree_points, gt.points[gt.order])


def test_warm_start_from_any_index_gives_the_same_answer():
    gt = PointTree(surface_points(4000, 2))
    pred = PointTree(surface_points(3000, 3) * 1.1)
    cold = pred.query(gt, 0.95, np.array([0.001, 0.0, 0.0]))
    rng = np.random.default_rng(4)
    for init in (cold[1], rng.integers(0, 3000, 4000), np.zeros(4000, dtype=np.int64)):
        warm = pred.query(gt, 0.95, np.array([0.001, 0.0, 0.0]), init=init)
        np.testing.assert_array_equal(warm[0], cold[0])
        np.testing.assert_array_equal(warm[1], cold[1])


def test_array_queries_equal_tree_queries():
    pts, q = surface_points(3000, 5), surface_points(2000, 6) + 0.001
    tree = PointTree(pts)
    a, b = tree.query(q), tree.query(PointTree(q))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert_exact(tree, q, *a)


@pytest.mark.parametrize("name", ["cube", "far", "on_points", "duplicates", "collinear",
                                  "single", "identical"])
def test_awkward_point_sets(name):
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1, 1, (500, 3))
    q = rng.uniform(-1, 1, (300, 3))
    if name == "far":                      # queries far outside: every leaf nearly as far
        q = q * 1e3 + 5e3
    elif name == "on_points":              # distance exactly 0
        q = pts[rng.permutation(500)[:300]]
    elif name == "duplicates":             # every point three times: ties everywhere
        pts = np.repeat(pts[:200], 3, axis=0)
    elif name == "collinear":              # zero extent in two dimensions
        pts = np.c_[rng.uniform(-1, 1, 500), np.zeros(500), np.zeros(500)]
    elif name == "single":
        pts = pts[:1]
    elif name == "identical":              # zero extent in every dimension
        pts = np.ones((100, 3))
    tree = PointTree(pts, leaf_size=8)
    sq, idx = tree.query(q)
    np.testing.assert_array_equal(sq, brute_force(pts, q))
    assert_exact(tree, q, sq, idx)


def test_depth_stays_bounded_on_geometrically_clustered_points():
    # Midpoint splits peel one point off per level here (x = 2**-k): the median fallback
    # bounds the depth, and the answers stay exact.
    x = 2.0 ** -np.arange(1, 1001, dtype=float)
    pts = np.c_[x, np.zeros_like(x), np.zeros_like(x)]
    tree = PointTree(pts, leaf_size=2)
    assert tree._depth <= _kdtree._MIDPOINT_DEPTH + math.ceil(math.log2(len(pts))) + 1
    q = np.c_[np.geomspace(1e-300, 1.0, 400), np.full(400, 1e-3), np.zeros(400)]
    sq, idx = tree.query(q)
    np.testing.assert_array_equal(sq, brute_force(pts, q))


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="finite"):
        PointTree(np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(ValueError, match="non-empty"):
        PointTree(np.zeros((0, 3)))
    tree = PointTree(np.eye(3))
    with pytest.raises(ValueError, match="scale"):
        tree.query(np.zeros((1, 3)), scale=0.0)
    with pytest.raises(ValueError, match="init"):
        tree.query(np.zeros((2, 3)), init=np.array([0, 3]))
    with pytest.raises(ValueError, match="finite"):
        tree.query(np.ones((1, 3)), scale=1e-320)   # (q - t) / s overflows
