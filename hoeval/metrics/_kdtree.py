"""Exact 3-D nearest neighbours between two point sets: a k-d tree queried block by block.

Both sides of a Chamfer match are dense samples of surfaces, and the query points are
themselves a tree's point set. So the queries are taken a leaf at a time (a *block* of up
to ``leaf_size`` neighbouring points), and the work a single-query search repeats for each
point is done once per block:

1. an upper bound ``u_i`` on each query's nearest distance: the distance to a known target
   point (warm start: the previous ICP iteration's match; cold: the nearest target point of
   the block's box centre, by an ordinary search), and ``U = max_i u_i``;
2. one traversal of the target tree collects the target leaves whose box lies within ``U``
   of the block's box, sorted by that box-to-box distance;
3. each query scans those leaves in that order, skipping a leaf whose box is farther than
   its best distance so far and stopping at the first leaf whose box-to-box distance is.

The result is exact: a target point nearer to query ``i`` than ``u_i <= U`` lies in a leaf
whose box is within ``U`` of the query, hence of the block's box, so it is among the
candidates, and a leaf is only skipped when every point in it is at least as far as the
best already found. Ties (equal squared distances) keep the first point met.

Measured on the ICP's own query sets (docs/benchmarks.md, ``bench/bench_nn.py``): about
2-2.5x faster than pykdtree's single-query search on one thread, and 3-5x faster than
scipy's cKDTree.

Trees split at the middle of the widest side of the node's box (sliding midpoint, as
pykdtree does), which adapts to surfaces; below ``_MIDPOINT_DEPTH`` levels they split at
the median index, so the depth stays bounded on any input. Node boxes are the tight boxes
of their points, so correctness does not depend on where a split falls.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["build", "leaf_blocks", "nearest_blocks", "match"]

# Deeper than this, nodes split at the median index (bounded depth on pathological inputs).
_MIDPOINT_DEPTH = 40
# Candidate lists longer than this are sorted by argsort rather than by insertion.
_INSERTION_SORT_MAX = 32


@numba.njit(cache=True)
def _box_of(pts, s, e, lo, hi, node):
    """Tight box of ``pts[s:e]`` into ``lo[node], hi[node]``."""
    for d in range(3):
        mn, mx = np.inf, -np.inf
        for i in range(s, e):
            mn = min(mn, pts[i, d])
            mx = max(mx, pts[i, d])
        lo[node, d], hi[node, d] = mn, mx


@numba.njit(cache=True)
def build(points: np.ndarray, leaf_size: int):
    """A k-d tree on ``(N, 3)`` finite float64 points, ``N >= 1``.

    Returns
    -------
    tree_points : (N, 3) float64
        The points in tree order (each node's points are contiguous).
    order : (N,) int64
        ``tree_points[k] == points[order[k]]``.
    lo, hi : (K, 3) float64
        Tight bounding box of each node's points.
    start, end : (K,) int64
        Each node's range in tree order.
    left : (K,) int64
        Index of the first child (the second is ``left + 1``), -1 for a leaf.
    depth : int
        The largest node depth (the root has depth 0).
    """
    n = points.shape[0]
    pts = points.copy()
    order = np.arange(n)
    max_nodes = 2 * n + 1
    lo = np.empty((max_nodes, 3))
    hi = np.empty((max_nodes, 3))
    start = np.empty(max_nodes, dtype=np.int64)
    end = np.empty(max_nodes, dtype=np.int64)
    left = np.full(max_nodes, -1, dtype=np.int64)
    level = np.zeros(max_nodes, dtype=np.int64)
    todo = np.empty(max_nodes, dtype=np.int64)
    n_nodes, n_todo, depth = 1, 1, 0
    start[0], end[0], todo[0] = 0, n, 0
    _box_of(pts, 0, n, lo, hi, 0)
    while n_todo > 0:
        n_todo -= 1
        node = todo[n_todo]
        s, e = start[node], end[node]
        depth = max(depth, level[node])
        if e - s <= leaf_size:
            continue
        d = 0
        for k in range(1, 3):
            if hi[node, k] - lo[node, k] > hi[node, d] - lo[node, d]:
                d = k
        child = n_nodes
        n_nodes += 2
        m = s
        if level[node] < _MIDPOINT_DEPTH:
            # Partition (coordinates below mid first), collecting both children's boxes.
            mid = 0.5 * (lo[node, d] + hi[node, d])
            for c in range(3):
                lo[child, c] = lo[child + 1, c] = np.inf
                hi[child, c] = hi[child + 1, c] = -np.inf
            i, j = s, e - 1
            while i <= j:
                side = child if pts[i, d] < mid else child + 1
                for c in range(3):
                    lo[side, c] = min(lo[side, c], pts[i, c])
                    hi[side, c] = max(hi[side, c], pts[i, c])
                if side == child:
                    i += 1
                else:
                    for c in range(3):
                        pts[i, c], pts[j, c] = pts[j, c], pts[i, c]
                    order[i], order[j] = order[j], order[i]
                    j -= 1
            m = i
        if m == s or m == e:  # deep, or all coordinates equal along d: split at the median
            rank = np.argsort(pts[s:e, d], kind="mergesort")
            block, block_order = pts[s:e][rank], order[s:e][rank]
            pts[s:e], order[s:e] = block, block_order
            m = (s + e) // 2
            _box_of(pts, s, m, lo, hi, child)
            _box_of(pts, m, e, lo, hi, child + 1)
        start[child], end[child] = s, m
        start[child + 1], end[child + 1] = m, e
        left[node] = child
        level[child] = level[child + 1] = level[node] + 1
        todo[n_todo] = child + 1
        todo[n_todo + 1] = child
        n_todo += 2
    return (pts, order, lo[:n_nodes].copy(), hi[:n_nodes].copy(), start[:n_nodes].copy(),
            end[:n_nodes].copy(), left[:n_nodes].copy(), depth)


@numba.njit(cache=True)
def leaf_blocks(start: np.ndarray, end: np.ndarray, left: np.ndarray):
    """The tree-order ranges ``(block_start, block_end)`` of the leaves, in tree order."""
    count = 0
    for k in range(left.shape[0]):
        if left[k] < 0:
            count += 1
    b_start = np.empty(count, dtype=np.int64)
    b_end = np.empty(count, dtype=np.int64)
    count = 0
    for k in range(left.shape[0]):
        if left[k] < 0:
            b_start[count], b_end[count] = start[k], end[k]
            count += 1
    order = np.argsort(b_start)
    return b_start[order], b_end[order]


@numba.njit(inline="always")
def _box_sq(q0, q1, q2, lo, hi, k):
    """Squared distance from a point to node ``k``'s box."""
    v0 = max(lo[k, 0] - q0, q0 - hi[k, 0], 0.0)
    v1 = max(lo[k, 1] - q1, q1 - hi[k, 1], 0.0)
    v2 = max(lo[k, 2] - q2, q2 - hi[k, 2], 0.0)
    return v0 * v0 + v1 * v1 + v2 * v2


@numba.njit(inline="always")
def _scan_leaf(pts, s, e, q0, q1, q2, best, best_i):
    for t in range(s, e):
        a, b, c = pts[t, 0] - q0, pts[t, 1] - q1, pts[t, 2] - q2
        dd = a * a + b * b + c * c
        if dd < best:
            best, best_i = dd, t
    return best, best_i


@numba.njit(cache=True)
def _nearest_one(pts, lo, hi, start, end, left, q0, q1, q2, stack, stack_d):
    """Index (tree order) of the nearest point to one query: depth-first, nearer child first."""
    best, best_i, sp, node = np.inf, -1, 0, 0
    nd = _box_sq(q0, q1, q2, lo, hi, 0)
    while True:
        if nd < best:
            child = left[node]
            if child < 0:
                best, best_i = _scan_leaf(pts, start[node], end[node], q0, q1, q2, best, best_i)
            else:
                dl = _box_sq(q0, q1, q2, lo, hi, child)
                dr = _box_sq(q0, q1, q2, lo, hi, child + 1)
                near, far, nd, fd = (child, child + 1, dl, dr) if dl <= dr else (
                    child + 1, child, dr, dl)
                stack[sp], stack_d[sp] = far, fd
                sp += 1
                node = near
                continue
        if sp == 0:
            return best_i
        sp -= 1
        node, nd = stack[sp], stack_d[sp]


@numba.njit(cache=True)
def nearest_blocks(pts, lo, hi, start, end, left, depth, queries, b_start, b_end, init):
    """Exact nearest target point of every query, block by block.

    Parameters
    ----------
    pts, lo, hi, start, end, left, depth
        The target tree (:func:`build`).
    queries : (M, 3) float64
        Finite query points in the target's frame, ordered so that each block
        ``queries[b_start[b]:b_end[b]]`` is spatially compact (a leaf of their own tree).
    b_start, b_end : (B,) int64
        The blocks.
    init : (M,) int64
        A target point (tree order) per query to bound its distance with, or -1 for all
        queries of a block (then the block's centre is searched for one).

    Returns
    -------
    sq : (M,) float64
        Squared distance to the nearest target point.
    index : (M,) int64
        Its index in tree order.
    """
    m = queries.shape[0]
    sq = np.empty(m)
    index = np.empty(m, dtype=np.int64)
    stack = np.empty(depth + 2, dtype=np.int64)
    stack_d = np.empty(depth + 2)
    cand = np.empty(left.shape[0], dtype=np.int64)
    cand_d = np.empty(left.shape[0])
    for b in range(b_start.shape[0]):
        s, e = b_start[b], b_end[b]
        l0 = l1 = l2 = np.inf
        h0 = h1 = h2 = -np.inf
        for i in range(s, e):
            l0, h0 = min(l0, queries[i, 0]), max(h0, queries[i, 0])
            l1, h1 = min(l1, queries[i, 1]), max(h1, queries[i, 1])
            l2, h2 = min(l2, queries[i, 2]), max(h2, queries[i, 2])
        seed = -1
        if init[s] < 0:
            seed = _nearest_one(pts, lo, hi, start, end, left, 0.5 * (l0 + h0),
                                0.5 * (l1 + h1), 0.5 * (l2 + h2), stack, stack_d)
        bound = 0.0
        for i in range(s, e):
            j = init[i] if seed < 0 else seed
            a, c, d = pts[j, 0] - queries[i, 0], pts[j, 1] - queries[i, 1], pts[j, 2] - queries[i, 2]
            sq[i], index[i] = a * a + c * c + d * d, j
            bound = max(bound, sq[i])
        # Target leaves whose box is within sqrt(bound) of the block's box.
        n_cand, sp, node = 0, 0, 0
        while True:
            v0 = max(lo[node, 0] - h0, l0 - hi[node, 0], 0.0)
            v1 = max(lo[node, 1] - h1, l1 - hi[node, 1], 0.0)
            v2 = max(lo[node, 2] - h2, l2 - hi[node, 2], 0.0)
            dd = v0 * v0 + v1 * v1 + v2 * v2
            if dd <= bound:
                child = left[node]
                if child >= 0:
                    stack[sp] = child + 1
                    sp += 1
                    node = child
                    continue
                cand[n_cand], cand_d[n_cand] = node, dd
                n_cand += 1
            if sp == 0:
                break
            sp -= 1
            node = stack[sp]
        if n_cand <= _INSERTION_SORT_MAX:
            for k in range(1, n_cand):
                node, dd, t = cand[k], cand_d[k], k
                while t > 0 and cand_d[t - 1] > dd:
                    cand[t], cand_d[t] = cand[t - 1], cand_d[t - 1]
                    t -= 1
                cand[t], cand_d[t] = node, dd
        else:
            rank = np.argsort(cand_d[:n_cand], kind="mergesort")
            cand[:n_cand], cand_d[:n_cand] = cand[:n_cand][rank], cand_d[:n_cand][rank]
        for i in range(s, e):
            q0, q1, q2 = queries[i, 0], queries[i, 1], queries[i, 2]
            best, best_i = sq[i], index[i]
            for k in range(n_cand):
                if cand_d[k] >= best:
                    break
                node = cand[k]
                if _box_sq(q0, q1, q2, lo, hi, node) < best:
                    best, best_i = _scan_leaf(pts, start[node], end[node], q0, q1, q2,
                                              best, best_i)
            sq[i], index[i] = best, best_i
    return sq, index


@numba.njit(cache=True)
def match(pts, order, rank, lo, hi, start, end, left, depth, q_pts, q_order, b_start, b_end,
          mul, add, div, tree_scale, tree_shift, q_scale, q_shift, init):
    """:func:`nearest_blocks` between two trees, with the frames of both applied inside.

    The queries (``q_pts``: the query tree's points in its tree order) are searched at
    ``(q * mul + add) / div`` in the target's frame; each answer's squared distance is
    reported as ``|(p * tree_scale + tree_shift) - (q * q_scale + q_shift)|^2`` (the squares
    of x, y and z summed in that order). ``init``: a target index (input order) per query
    (input order), or an empty array for none.

    Returns
    -------
    sq : (M,) float64
        Reported squared distances, in the queries' input order.
    index : (M,) int64
        Index of the nearest target point in the target's input order.
    """
    m = q_pts.shape[0]
    queries = np.empty((m, 3))
    for k in range(m):
        for c in range(3):
            queries[k, c] = (q_pts[k, c] * mul + add[c]) / div
    seeds = np.full(m, -1, dtype=np.int64)
    if init.shape[0] == m:
        for k in range(m):
            seeds[k] = rank[init[q_order[k]]]
    _, found = nearest_blocks(pts, lo, hi, start, end, left, depth, queries, b_start, b_end,
                              seeds)
    sq = np.empty(m)
    index = np.empty(m, dtype=np.int64)
    for k in range(m):
        j, i = found[k], q_order[k]
        index[i] = order[j]
        d = 0.0
        for c in range(3):
            v = (pts[j, c] * tree_scale + tree_shift[c]) - (q_pts[k, c] * q_scale + q_shift[c])
            d += v * v
        sq[i] = d
    return sq, index
