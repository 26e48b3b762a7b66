"""Exact 3-D nearest neighbours between two point sets: a k-d tree queried block by block.

Both sides of a Chamfer match are dense samples of surfaces, and the query points are
themselves a tree's point set. So the queries are taken a leaf at a time (a *block* of up
to ``_WIDTH`` neighbouring points), and blocks that share a node of at most ``_GROUP``
points form a *group*; the work a single-query search repeats for each point is done once
per group or block:

1. an upper bound ``u_i`` on each query's nearest distance: the distance to a known target
   point (warm start: the previous ICP iteration's match; cold: the nearest point of the
   target leaf that the block's centre descends to);
2. one traversal of the target tree per group collects the target leaves whose box lies
   within the group's largest ``u_i`` of the group's box;
3. each block keeps those within its own largest bound ``U`` of its box;
4. the block's queries scan those leaves together: for each target point, one pass over
   the (padded, fixed-width) block updates every query's best, which the compiler turns
   into vector instructions. A leaf is skipped when its box-to-box distance is at least
   every query's best so far, or when each query's own distance to its box is.

The result is exact: a target point nearer to query ``i`` than ``u_i <= U`` lies in a leaf
whose box is within ``U`` of the query, hence of the block's (and the group's) box, so it
is among the candidates, and a leaf is only skipped when every point in it is at least as
far as each query's best already found. Ties (equal squared distances) keep the first
point met.

Measured on the ICP's own query sets (docs/benchmarks.md, ``bench/bench_nn.py``).

Trees split at the middle of the widest side of the node's box (sliding midpoint, as
pykdtree does), which adapts to surfaces; below ``_MIDPOINT_DEPTH`` levels they split at
the median index, so the depth stays bounded on any input. Node boxes are the tight boxes
of their points, so correctness does not depend on where a split falls.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["build", "query_blocks", "match"]

# Deeper than this, nodes split at the median index (bounded depth on pathological inputs).
_MIDPOINT_DEPTH = 40
# Queries answered together, one vector pass per target point (16 measured best).
_WIDTH = 16
# Queries sharing one traversal of the target tree (a node of at most this many points).
_GROUP = 128


@numba.njit(cache=True)
def _box_of(pts, s, e, lo, hi, node):
    """Tight box of ``pts[s:e]`` into ``lo[node], hi[node]`` (one pass, no branches)."""
    l0 = l1 = l2 = np.inf
    h0 = h1 = h2 = -np.inf
    for i in range(s, e):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        l0, h0, l1, h1 = min(l0, x), max(h0, x), min(l1, y), max(h1, y)
        l2, h2 = min(l2, z), max(h2, z)
    lo[node, 0], lo[node, 1], lo[node, 2] = l0, l1, l2
    hi[node, 0], hi[node, 1], hi[node, 2] = h0, h1, h2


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
            mid = 0.5 * (lo[node, d] + hi[node, d])
            # Partition (coordinates below mid first) by always swapping and advancing
            # the boundary on the condition: no branch to mispredict.
            m = s
            for i in range(s, e):
                below = pts[i, d] < mid
                x0, x1, x2, o = pts[i, 0], pts[i, 1], pts[i, 2], order[i]
                pts[i, 0], pts[i, 1], pts[i, 2], order[i] = (pts[m, 0], pts[m, 1], pts[m, 2],
                                                             order[m])
                pts[m, 0], pts[m, 1], pts[m, 2], order[m] = x0, x1, x2, o
                m += below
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
def query_blocks(start: np.ndarray, end: np.ndarray, left: np.ndarray):
    """The query blocks and groups of a tree, in tree order.

    A block is a leaf's range, cut into pieces of at most ``_WIDTH`` points; a group is the
    range of a node of at most ``_GROUP`` points (or a leaf) whose parent is larger, and
    holds whole blocks.

    Returns
    -------
    b_start, b_end : (B,) int64
        Each block's range in tree order, ascending.
    g_first : (G + 1,) int64
        Group ``g`` holds blocks ``g_first[g]:g_first[g + 1]``.
    """
    n_nodes = left.shape[0]
    n = end[0] - start[0]
    b_start = np.empty(n, dtype=np.int64)
    b_end = np.empty(n, dtype=np.int64)
    g_first = np.empty(n_nodes + 1, dtype=np.int64)
    stack = np.empty(n_nodes, dtype=np.int64)
    inner = np.empty(n_nodes, dtype=np.int64)
    n_b = n_g = 0
    sp, stack[0] = 1, 0
    while sp > 0:  # depth first, left child first: the ranges come in tree order
        sp -= 1
        node = stack[sp]
        if end[node] - start[node] > _GROUP and left[node] >= 0:
            stack[sp], stack[sp + 1] = left[node] + 1, left[node]
            sp += 2
            continue
        g_first[n_g] = n_b
        n_g += 1
        ip, inner[0] = 1, node
        while ip > 0:
            ip -= 1
            k = inner[ip]
            if left[k] >= 0:
                inner[ip], inner[ip + 1] = left[k] + 1, left[k]
                ip += 2
                continue
            for s in range(start[k], end[k], _WIDTH):
                b_start[n_b], b_end[n_b] = s, min(s + _WIDTH, end[k])
                n_b += 1
    g_first[n_g] = n_b
    return b_start[:n_b].copy(), b_end[:n_b].copy(), g_first[:n_g + 1].copy()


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


@numba.njit(inline="always")
def _moved(q_pts, i, mul, add, div):
    """Query ``i`` in the target's frame: ``(q * mul + add) / div``."""
    return ((q_pts[i, 0] * mul + add[0]) / div, (q_pts[i, 1] * mul + add[1]) / div,
            (q_pts[i, 2] * mul + add[2]) / div)


@numba.njit(cache=True)
def match(pts, lo, hi, start, end, left, depth, q_pts, b_start, b_end, g_first,
          mul, add, div, tree_scale, tree_shift, q_scale, q_shift, init):
    """Exact nearest target point of every query, a group and a block at a time.

    Parameters
    ----------
    pts, lo, hi, start, end, left, depth
        The target tree (:func:`build`).
    q_pts : (M, 3) float64
        The query tree's points in its tree order.
    b_start, b_end, g_first
        Its blocks and groups (:func:`query_blocks`).
    mul, add, div
        The queries are searched at ``(q * mul + add) / div`` in the target's frame.
    tree_scale, tree_shift, q_scale, q_shift
        Each answer's squared distance is reported as
        ``|(p * tree_scale + tree_shift) - (q * q_scale + q_shift)|^2`` (the squares of x, y
        and z summed in that order).
    init : (M,) int64 or (0,) int64
        A target point (tree order) per query bounding its distance (a warm start), or an
        empty array: each block's queries are then bounded by one point near its centre.

    Returns
    -------
    sq : (M,) float64
        Reported squared distances, per query in the query tree's order.
    found : (M,) int64
        The nearest target point of each query, in the target's tree order.
    """
    m = q_pts.shape[0]
    sq = np.empty(m)
    found = np.empty(m, dtype=np.int64)
    cold = init.shape[0] != m
    first = np.empty(m, dtype=np.int64)   # the point bounding each query's search
    bound_sq = np.empty(m)
    stack = np.empty(depth + 2, dtype=np.int64)
    g_cand = np.empty(left.shape[0], dtype=np.int64)
    gl0, gl1, gl2 = np.empty(left.shape[0]), np.empty(left.shape[0]), np.empty(left.shape[0])
    gh0, gh1, gh2 = np.empty(left.shape[0]), np.empty(left.shape[0]), np.empty(left.shape[0])
    cand = np.empty(left.shape[0], dtype=np.int64)
    cand_d = np.empty(left.shape[0])
    qx, qy, qz = np.empty(_WIDTH), np.empty(_WIDTH), np.empty(_WIDTH)
    best = np.empty(_WIDTH)
    best_i = np.empty(_WIDTH, dtype=np.int64)
    for g in range(g_first.shape[0] - 1):
        b0, b1 = g_first[g], g_first[g + 1]
        if cold:  # a target point near each block's centre: the nearest in its leaf
            for b in range(b0, b1):
                l0 = l1 = l2 = np.inf
                h0 = h1 = h2 = -np.inf
                for i in range(b_start[b], b_end[b]):
                    x, y, z = _moved(q_pts, i, mul, add, div)
                    l0, h0, l1, h1 = min(l0, x), max(h0, x), min(l1, y), max(h1, y)
                    l2, h2 = min(l2, z), max(h2, z)
                c0, c1, c2 = 0.5 * (l0 + h0), 0.5 * (l1 + h1), 0.5 * (l2 + h2)
                node = 0
                while left[node] >= 0:
                    child = left[node]
                    dl = _box_sq(c0, c1, c2, lo, hi, child)
                    dr = _box_sq(c0, c1, c2, lo, hi, child + 1)
                    node = child if dl <= dr else child + 1
                _, seed = _scan_leaf(pts, start[node], end[node], c0, c1, c2, np.inf,
                                     start[node])
                for i in range(b_start[b], b_end[b]):
                    first[i] = seed
        else:
            for i in range(b_start[b0], b_end[b1 - 1]):
                first[i] = init[i]
        # One traversal for the group: the target leaves within its largest bound.
        l0 = l1 = l2 = np.inf
        h0 = h1 = h2 = -np.inf
        g_bound = 0.0
        for i in range(b_start[b0], b_end[b1 - 1]):
            x, y, z = _moved(q_pts, i, mul, add, div)
            l0, h0, l1, h1 = min(l0, x), max(h0, x), min(l1, y), max(h1, y)
            l2, h2 = min(l2, z), max(h2, z)
            j = first[i]
            a, c, d = pts[j, 0] - x, pts[j, 1] - y, pts[j, 2] - z
            bound_sq[i] = a * a + c * c + d * d
            g_bound = max(g_bound, bound_sq[i])
        n_g, sp, node = 0, 0, 0
        while True:
            v0 = max(lo[node, 0] - h0, l0 - hi[node, 0], 0.0)
            v1 = max(lo[node, 1] - h1, l1 - hi[node, 1], 0.0)
            v2 = max(lo[node, 2] - h2, l2 - hi[node, 2], 0.0)
            if v0 * v0 + v1 * v1 + v2 * v2 <= g_bound:
                child = left[node]
                if child >= 0:
                    stack[sp] = child + 1
                    sp += 1
                    node = child
                    continue
                g_cand[n_g] = node
                gl0[n_g], gl1[n_g], gl2[n_g] = lo[node, 0], lo[node, 1], lo[node, 2]
                gh0[n_g], gh1[n_g], gh2[n_g] = hi[node, 0], hi[node, 1], hi[node, 2]
                n_g += 1
            if sp == 0:
                break
            sp -= 1
            node = stack[sp]
        for b in range(b0, b1):
            s, n = b_start[b], b_end[b] - b_start[b]
            l0 = l1 = l2 = np.inf
            h0 = h1 = h2 = -np.inf
            bound = 0.0
            for i in range(_WIDTH):  # a full-width block: unused lanes never match
                if i < n:
                    x, y, z = _moved(q_pts, s + i, mul, add, div)
                    l0, h0, l1, h1 = min(l0, x), max(h0, x), min(l1, y), max(h1, y)
                    l2, h2 = min(l2, z), max(h2, z)
                    qx[i], qy[i], qz[i] = x, y, z
                    best[i], best_i[i] = bound_sq[s + i], first[s + i]
                    bound = max(bound, best[i])
                else:
                    qx[i] = qy[i] = qz[i] = np.nan
                    best[i], best_i[i] = -1.0, 0
            # The group's leaves within this block's bound (kept without a branch).
            n_cand = 0
            for k in range(n_g):
                v0 = max(gl0[k] - h0, l0 - gh0[k], 0.0)
                v1 = max(gl1[k] - h1, l1 - gh1[k], 0.0)
                v2 = max(gl2[k] - h2, l2 - gh2[k], 0.0)
                dd = v0 * v0 + v1 * v1 + v2 * v2
                cand[n_cand], cand_d[n_cand] = g_cand[k], dd
                n_cand += dd <= bound
            # Every query against every point of each leaf (one vector pass per point),
            # but for leaves farther than every query's best, or than each one's own.
            for k in range(n_cand):
                worst = 0.0
                for i in range(_WIDTH):
                    worst = max(worst, best[i])
                if cand_d[k] >= worst:
                    continue
                node = cand[k]
                a0, a1, a2 = lo[node, 0], lo[node, 1], lo[node, 2]
                c0, c1, c2 = hi[node, 0], hi[node, 1], hi[node, 2]
                needed = 0
                for i in range(_WIDTH):  # lanes this leaf could improve
                    v0 = max(a0 - qx[i], qx[i] - c0, 0.0)
                    v1 = max(a1 - qy[i], qy[i] - c1, 0.0)
                    v2 = max(a2 - qz[i], qz[i] - c2, 0.0)
                    needed += v0 * v0 + v1 * v1 + v2 * v2 < best[i]
                if needed == 0:
                    continue
                for t in range(start[node], end[node]):
                    px, py, pz = pts[t, 0], pts[t, 1], pts[t, 2]
                    for i in range(_WIDTH):
                        a, c, d = px - qx[i], py - qy[i], pz - qz[i]
                        dd = a * a + c * c + d * d
                        nearer = dd < best[i]
                        best[i] = dd if nearer else best[i]
                        best_i[i] = t if nearer else best_i[i]
            for i in range(n):
                j, k = best_i[i], s + i
                found[k] = j
                d = 0.0
                for c in range(3):
                    v = ((pts[j, c] * tree_scale + tree_shift[c])
                         - (q_pts[k, c] * q_scale + q_shift[c]))
                    d += v * v
                sq[k] = d
    return sq, found
