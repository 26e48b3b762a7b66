"""Exact closest triangles in float64: a bounding-volume hierarchy of oriented boxes that a
moved copy of the mesh reuses.

A closest-point query walks the nodes whose bound is nearer than the best triangle found so
far. With axis-aligned boxes (fcpw, libigl, Embree), a point far from a smooth surface meets
many near-tied leaves: a leaf's box is as far from the point as the nearest corner of the
box, up to a leaf's size closer than its triangles. Here every node is also bounded by a box
along its own axes, the first one the mean normal of its triangles: for the thin, nearly flat
groups of triangles that make up a surface that box is a thin slab, whose distance is within
the curvature of the surface of the triangles' own. The lower bound of a node is the larger
of its two box distances. On one core this answers in 0.49-1.01x the time of fcpw's query
on bench/bench_sdf.py's meshes, less the larger the mesh (docs/benchmarks.md).

The topology (which triangles each node holds) and the node axes depend only on the mesh's
shape. A copy of the mesh moved by a similarity transform (an object model in another pair)
reuses both: :func:`fit` recomputes every bound from the copy's own vertices, along the axes
turned by the transform's rotation and made orthonormal again (:func:`turn`), so the bounds
hold the copy's triangles, for a fraction of a build's cost.

Exactness: each point's closest triangle is the one with the least float64 squared distance
(the formulation of :mod:`hoprep.geometry._triangle`: the face interior by Cramer's rule,
else the nearest of the three clamped edges), ties to the lowest face index. Node bounds are
widened by :data:`_SLACK` of the mesh's extent, far more than their rounding, so that no
node holding a nearer triangle is skipped.

Points are answered in Morton order (one coherent walk after another), each starting from
the previous point's triangle as its first bound.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numba
import numpy as np

from hoprep.geometry._arrays import as_mesh, morton_order
from hoprep.geometry._triangle import closest_on_triangle

__all__ = ["TreeShape", "TriangleTree", "axes", "build", "carry", "fit", "query", "turn"]

#: Triangles per leaf.
_LEAF = 4
#: Node bounds are widened by this fraction of the mesh's largest coordinate (plus 1).
_SLACK = 1e-12
#: Nodes of at most this many triangles get their own extents from their triangles'
#: corners; larger ones from their children's bounds (:func:`fit`).
_EXACT_FIT = 256
#: Float64 columns of a node's row in :func:`fit`'s packed array: 0-5 its box, 6-11 its
#: extents along its axes, 12-20 its axes, then padding to 192 bytes (three cache lines).
NODE_WIDTH = 24
# Deepest stack a query can need: the tree's depth is at most ~log2(F / _LEAF) + 1 with
# median splits; 128 levels is far beyond any mesh that fits in memory.
_STACK = 128


@numba.njit(cache=True)
def build(tri: np.ndarray):
    """The hierarchy of ``tri`` ((F, 3, 3) float64: the corners of each triangle), F >= 1.

    Nodes split their triangles at the median of their centroids along the longest side of
    the centroids' box. Node 0 is the root; the children of an inner node ``i`` are
    ``left[i]`` and ``left[i] + 1`` (``left == -1``: a leaf, of at most :data:`_LEAF`
    triangles), and every node's triangles are one contiguous run of ``order``:
    ``order[first[i]:last[i]]``.

    Returns
    -------
    left, first, last : (N,) int64
    order : (F,) int64
    """
    n_tri = tri.shape[0]
    centroid = np.empty((n_tri, 3))
    for t in range(n_tri):
        for k in range(3):
            lo = min(tri[t, 0, k], min(tri[t, 1, k], tri[t, 2, k]))
            hi = max(tri[t, 0, k], max(tri[t, 1, k], tri[t, 2, k]))
            centroid[t, k] = 0.5 * (lo + hi)
    order = np.arange(n_tri)
    cap = 2 * n_tri
    left = np.full(cap, -1, np.int64)
    first = np.zeros(cap, np.int64)
    last = np.zeros(cap, np.int64)
    stack = np.empty(_STACK, np.int64)
    stack[0] = 0
    sp, n_nodes = 1, 1
    last[0] = n_tri
    while sp > 0:
        sp -= 1
        node = stack[sp]
        b, e = first[node], last[node]
        if e - b <= _LEAF:
            continue
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for j in range(b, e):
            for k in range(3):
                c = centroid[order[j], k]
                lo[k] = min(lo[k], c)
                hi[k] = max(hi[k], c)
        axis = 0
        for k in (1, 2):
            if hi[k] - lo[k] > hi[axis] - lo[axis]:
                axis = k
        run = order[b:e]
        keys = np.empty(e - b)
        for j in range(e - b):
            keys[j] = centroid[run[j], axis]
        order[b:e] = run[np.argsort(keys, kind="mergesort")]
        mid = b + (e - b) // 2
        child = n_nodes
        n_nodes += 2
        left[node] = child
        first[child], last[child] = b, mid
        first[child + 1], last[child + 1] = mid, e
        stack[sp] = child
        stack[sp + 1] = child + 1
        sp += 2
    return left[:n_nodes].copy(), first[:n_nodes].copy(), last[:n_nodes].copy(), order


@numba.njit(cache=True)
def axes(tri_ordered: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """(N, 3, 3) orthonormal axes of each node (rows): the first along the area-weighted
    mean normal of its triangles (x where they cancel out), the other two across it.

    ``tri_ordered`` is ``tri[order]`` (the triangles in tree order)."""
    n_nodes = first.shape[0]
    n_tri = tri_ordered.shape[0]
    # prefix sums of the (unnormalised) face normals along the tree order: a node's sum is
    # one difference
    acc = np.zeros((n_tri + 1, 3))
    for j in range(n_tri):
        a = tri_ordered[j, 0]
        u = tri_ordered[j, 1] - a
        v = tri_ordered[j, 2] - a
        acc[j + 1, 0] = acc[j, 0] + u[1] * v[2] - u[2] * v[1]
        acc[j + 1, 1] = acc[j, 1] + u[2] * v[0] - u[0] * v[2]
        acc[j + 1, 2] = acc[j, 2] + u[0] * v[1] - u[1] * v[0]
    out = np.empty((n_nodes, 3, 3))
    for i in range(n_nodes):
        n = acc[last[i]] - acc[first[i]]
        _frame(n[0], n[1], n[2], out[i])
    return out


@numba.njit(cache=True)
def _frame(nx, ny, nz, out):
    """Rows of ``out`` (3, 3): a right-handed orthonormal frame whose first axis is along
    (nx, ny, nz) (x if that is zero or not finite)."""
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    if not (length > 0.0 and length < np.inf):
        nx, ny, nz, length = 1.0, 0.0, 0.0, 1.0
    nx, ny, nz = nx / length, ny / length, nz / length
    # the second axis across the first, from the coordinate axis least along it
    if abs(nx) <= abs(ny) and abs(nx) <= abs(nz):
        ux, uy, uz = 0.0, -nz, ny
    elif abs(ny) <= abs(nz):
        ux, uy, uz = nz, 0.0, -nx
    else:
        ux, uy, uz = -ny, nx, 0.0
    length = np.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / length, uy / length, uz / length
    out[0, 0], out[0, 1], out[0, 2] = nx, ny, nz
    out[1, 0], out[1, 1], out[1, 2] = ux, uy, uz
    out[2, 0], out[2, 1], out[2, 2] = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux


@numba.njit(cache=True)
def _ordered_triangles(vertices: np.ndarray, faces: np.ndarray, order: np.ndarray) -> np.ndarray:
    """(F, 3, 3): the corners of face ``order[j]`` in row ``j`` (``vertices[faces[order]]``)."""
    tri = np.empty((order.shape[0], 3, 3))
    for j in range(order.shape[0]):
        for c in range(3):
            v = faces[order[j], c]
            tri[j, c, 0], tri[j, c, 1], tri[j, c, 2] = vertices[v, 0], vertices[v, 1], vertices[v, 2]
    return tri


@numba.njit(cache=True)
def turn(node_axes: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The node axes of a copy of the mesh turned by ``rotation`` ((3, 3): new = rotation @
    old), made orthonormal again (Gram-Schmidt in float64: a float32 pose is orthonormal only
    to ~1e-7, and a bound along an axis longer than 1 would overstate the distance)."""
    n_nodes = node_axes.shape[0]
    out = np.empty((n_nodes, 3, 3))
    r = np.empty((3, 3))
    for i in range(n_nodes):
        for k in range(3):
            for c in range(3):
                r[k, c] = rotation[c, 0] * node_axes[i, k, 0] + rotation[c, 1] * node_axes[i, k, 1] \
                    + rotation[c, 2] * node_axes[i, k, 2]
        _frame(r[0, 0], r[0, 1], r[0, 2], out[i])
        # keep the turned second axis (the first's frame would pick another): project it
        # off the first and normalise, the third is their cross product
        ax = out[i, 0]
        dot = r[1, 0] * ax[0] + r[1, 1] * ax[1] + r[1, 2] * ax[2]
        ux, uy, uz = r[1, 0] - dot * ax[0], r[1, 1] - dot * ax[1], r[1, 2] - dot * ax[2]
        length = np.sqrt(ux * ux + uy * uy + uz * uz)
        if length > 0.5:
            ux, uy, uz = ux / length, uy / length, uz / length
            out[i, 1, 0], out[i, 1, 1], out[i, 1, 2] = ux, uy, uz
            out[i, 2, 0] = ax[1] * uz - ax[2] * uy
            out[i, 2, 1] = ax[2] * ux - ax[0] * uz
            out[i, 2, 2] = ax[0] * uy - ax[1] * ux
    return out


@numba.njit(cache=True)
def fit(tri_ordered: np.ndarray, node_axes: np.ndarray, left: np.ndarray, first: np.ndarray,
        last: np.ndarray):
    """Bounds of every node on these triangles (tree order), packed with the node axes in
    one row per node for :func:`query` (a node's data in three adjacent cache lines):
    ``(N, NODE_WIDTH)`` float64, columns 0-5 the axis-aligned box ``lo x, lo y, lo z, hi x,
    hi y, hi z``, 6-11 the extents along the node's axes in the same layout, both widened
    by :data:`_SLACK`, and 12-20 the node's axes (row by row).

    A node's box is its triangles' (a leaf's from their corners, an inner node's the union of
    its children's). Its extents along its own axes come from its triangles' corners when it
    holds at most :data:`_EXACT_FIT` triangles; a larger node takes the widest of its
    children's ranges along each axis, each child's the tighter of what its box and its own
    extents allow (a linear function's range over a box is one sum). Exact extents for every
    node would cost a pass over all triangles per level of the tree, most of the fit, and the
    queries did not measurably gain from the tighter bounds of the large nodes."""
    n_nodes = first.shape[0]
    nodes, scale = _boxes(tri_ordered, left, first, last)
    slack = _SLACK * scale
    box = nodes[:, 0:6]
    slab = nodes[:, 6:12]
    nodes[:, 12:21] = node_axes.reshape(n_nodes, 9)
    for i in range(n_nodes - 1, -1, -1):   # children come after their parent
        child = left[i]
        r = node_axes[i]
        if last[i] - first[i] <= _EXACT_FIT:   # every leaf too (at most _LEAF triangles)
            for k in range(3):
                lo, hi = np.inf, -np.inf
                for j in range(first[i], last[i]):
                    for c in range(3):
                        s = r[k, 0] * tri_ordered[j, c, 0] + r[k, 1] * tri_ordered[j, c, 1] \
                            + r[k, 2] * tri_ordered[j, c, 2]
                        lo, hi = min(lo, s), max(hi, s)
                slab[i, k], slab[i, 3 + k] = lo - slack, hi + slack
            continue
        for k in range(3):
            lo, hi = np.inf, -np.inf
            for ch in (child, child + 1):
                # the range of r[k] . x over the child's box (exact corners, no slack yet)
                box_lo = box_hi = 0.0
                for m in range(3):
                    a, b = r[k, m] * box[ch, m], r[k, m] * box[ch, 3 + m]
                    box_lo += min(a, b)
                    box_hi += max(a, b)
                # ... and over the child's own box (its extents along its axes)
                own_lo = own_hi = 0.0
                for m in range(3):
                    w = r[k, 0] * node_axes[ch, m, 0] + r[k, 1] * node_axes[ch, m, 1] \
                        + r[k, 2] * node_axes[ch, m, 2]
                    a, b = w * slab[ch, m], w * slab[ch, 3 + m]
                    own_lo += min(a, b)
                    own_hi += max(a, b)
                lo = min(lo, max(box_lo, own_lo))
                hi = max(hi, min(box_hi, own_hi))
            slab[i, k], slab[i, 3 + k] = lo - slack, hi + slack
    _widen_boxes(nodes, slack)
    return nodes


@numba.njit(cache=True)
def _boxes(tri_ordered, left, first, last):
    """``(nodes, scale)``: :func:`fit`'s rows with the nodes' boxes in columns 0-5 (a leaf's
    from its corners, an inner node's the union of its children's; not yet widened) and
    zeros in 21-23, and the largest coordinate's magnitude, at least 1 (the bounds' slack is
    :data:`_SLACK` of it)."""
    n_nodes = first.shape[0]
    n_tri = tri_ordered.shape[0]
    scale = 1.0
    for j in range(n_tri):
        for c in range(3):
            for k in range(3):
                scale = max(scale, abs(tri_ordered[j, c, k]))
    nodes = np.empty((n_nodes, NODE_WIDTH))
    nodes[:, 21:] = 0.0
    for i in range(n_nodes - 1, -1, -1):   # children come after their parent
        child = left[i]
        if child < 0:
            for k in range(3):
                nodes[i, k], nodes[i, 3 + k] = np.inf, -np.inf
            for j in range(first[i], last[i]):
                for c in range(3):
                    for k in range(3):
                        x = tri_ordered[j, c, k]
                        nodes[i, k], nodes[i, 3 + k] = min(nodes[i, k], x), max(nodes[i, 3 + k], x)
        else:
            for k in range(3):
                nodes[i, k] = min(nodes[child, k], nodes[child + 1, k])
                nodes[i, 3 + k] = max(nodes[child, 3 + k], nodes[child + 1, 3 + k])
    return nodes, scale


@numba.njit(cache=True)
def _widen_boxes(nodes, slack):
    """Widen every box (columns 0-5) by ``slack`` on each side."""
    for i in range(nodes.shape[0]):
        for k in range(3):
            nodes[i, k] -= slack
            nodes[i, 3 + k] += slack


@numba.njit(cache=True)
def carry(tri_ordered: np.ndarray, node_axes: np.ndarray, extents: np.ndarray, left: np.ndarray,
          first: np.ndarray, last: np.ndarray, w: np.ndarray, b: np.ndarray, sigma: float,
          widen: float):
    """:func:`fit`'s rows for a copy of a mesh under an affine map, its extents carried over.

    ``tri_ordered`` are the copy's triangles (tree order); ``node_axes`` and ``extents``
    ((N, 6), :func:`fit`'s columns 6-11) the original's. The copy's points are ``M x + b``
    for the original's ``x``, each within ``widen`` (the largest departure, plus rounding);
    ``w`` is ``sigma M^-1``, ``sigma`` at most the least singular value of ``M``. A node's
    axes become the rows of ``A w`` (``A`` its orthonormal axes): their matrix has norm at
    most 1, so the sum of the squared gaps along them still bounds the squared distance; its
    extents become ``sigma * extents + (A w) b``, widened by ``widen``. The boxes come from
    the copy's triangles, as :func:`fit` makes them."""
    nodes, scale = _boxes(tri_ordered, left, first, last)
    slack = _SLACK * scale
    for i in range(first.shape[0]):
        for k in range(3):
            g0 = node_axes[i, k, 0] * w[0, 0] + node_axes[i, k, 1] * w[1, 0] + node_axes[i, k, 2] * w[2, 0]
            g1 = node_axes[i, k, 0] * w[0, 1] + node_axes[i, k, 1] * w[1, 1] + node_axes[i, k, 2] * w[2, 1]
            g2 = node_axes[i, k, 0] * w[0, 2] + node_axes[i, k, 1] * w[1, 2] + node_axes[i, k, 2] * w[2, 2]
            nodes[i, 12 + 3 * k], nodes[i, 13 + 3 * k], nodes[i, 14 + 3 * k] = g0, g1, g2
            shift = g0 * b[0] + g1 * b[1] + g2 * b[2]
            lo, hi = sigma * extents[i, k], sigma * extents[i, 3 + k]
            # rounding of these sums, far below the slack of their magnitudes
            pad = widen + _SLACK * (scale + abs(shift) + max(abs(lo), abs(hi)))
            nodes[i, 6 + k], nodes[i, 9 + k] = lo + shift - pad, hi + shift + pad
    _widen_boxes(nodes, slack)
    return nodes


@numba.njit(cache=True)
def _departure(original: np.ndarray, m: np.ndarray, b: np.ndarray, vertices: np.ndarray) -> float:
    """The largest distance from a vertex of the copy to its original mapped by ``m @ x + b``."""
    worst = 0.0
    for i in range(original.shape[0]):
        d2 = 0.0
        for k in range(3):
            e = m[k, 0] * original[i, 0] + m[k, 1] * original[i, 1] + m[k, 2] * original[i, 2] \
                + b[k] - vertices[i, k]
            d2 += e * e
        if d2 > worst:
            worst = d2
        elif not d2 == d2:
            return np.nan
    return np.sqrt(worst)


@numba.njit(inline="always")
def _tri_d2(px, py, pz, tri, j):
    """Squared distance from (px, py, pz) to triangle ``tri[j]`` (float64; degenerate
    triangles need no special case)."""
    ax, ay, az = tri[j, 0, 0], tri[j, 0, 1], tri[j, 0, 2]
    bx, by, bz = tri[j, 1, 0] - ax, tri[j, 1, 1] - ay, tri[j, 1, 2] - az
    cx, cy, cz = tri[j, 2, 0] - ax, tri[j, 2, 1] - ay, tri[j, 2, 2] - az
    wx, wy, wz = px - ax, py - ay, pz - az
    d00 = bx * bx + by * by + bz * bz
    d01 = bx * cx + by * cy + bz * cz
    d11 = cx * cx + cy * cy + cz * cz
    d20 = wx * bx + wy * by + wz * bz
    d21 = wx * cx + wy * cy + wz * cz
    v = d11 * d20 - d01 * d21
    w = d00 * d21 - d01 * d20
    u = (d00 * d11 - d01 * d01) - v - w
    if v > 0.0 and w > 0.0 and u > 0.0:   # the projection is inside: the plane's distance
        nx, ny, nz = by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx
        h = wx * nx + wy * ny + wz * nz
        return h * h / (nx * nx + ny * ny + nz * nz)
    best = _seg_d2(wx, wy, wz, bx, by, bz, d00, d20)
    best = min(best, _seg_d2(wx, wy, wz, cx, cy, cz, d11, d21))
    ex, ey, ez = cx - bx, cy - by, cz - bz
    qx, qy, qz = wx - bx, wy - by, wz - bz
    return min(best, _seg_d2(qx, qy, qz, ex, ey, ez, ex * ex + ey * ey + ez * ez,
                             qx * ex + qy * ey + qz * ez))


@numba.njit(inline="always")
def _seg_d2(wx, wy, wz, ex, ey, ez, ee, we):
    """Squared distance from offset w (point minus segment start) to the segment along e."""
    t = 0.0
    if ee > 0.0:
        t = min(max(we / ee, 0.0), 1.0)
    dx, dy, dz = wx - t * ex, wy - t * ey, wz - t * ez
    return dx * dx + dy * dy + dz * dz


@numba.njit(inline="always")
def _bound(px, py, pz, nodes, i):
    """Squared lower bound of the distance from the point to node ``i``'s triangles: the
    larger of its box's and its slab's (the box along the node's axes) squared distance."""
    g0 = max(max(nodes[i, 0] - px, px - nodes[i, 3]), 0.0)
    g1 = max(max(nodes[i, 1] - py, py - nodes[i, 4]), 0.0)
    g2 = max(max(nodes[i, 2] - pz, pz - nodes[i, 5]), 0.0)
    s0 = nodes[i, 12] * px + nodes[i, 13] * py + nodes[i, 14] * pz
    s1 = nodes[i, 15] * px + nodes[i, 16] * py + nodes[i, 17] * pz
    s2 = nodes[i, 18] * px + nodes[i, 19] * py + nodes[i, 20] * pz
    h0 = max(max(nodes[i, 6] - s0, s0 - nodes[i, 9]), 0.0)
    h1 = max(max(nodes[i, 7] - s1, s1 - nodes[i, 10]), 0.0)
    h2 = max(max(nodes[i, 8] - s2, s2 - nodes[i, 11]), 0.0)
    return max(g0 * g0 + g1 * g1 + g2 * g2, h0 * h0 + h1 * h1 + h2 * h2)


@numba.njit(cache=True, error_model="numpy")
def query(points: np.ndarray, visit: np.ndarray, tri_ordered: np.ndarray, order: np.ndarray,
          nodes: np.ndarray, left: np.ndarray, first: np.ndarray, last: np.ndarray,
          closest: np.ndarray, offset: np.ndarray, region: np.ndarray) -> np.ndarray:
    """(N,) int64: the face (an index of ``order``'s values) closest to each point.

    ``points`` (N, 3) float64, answered in the order ``visit`` (a permutation of N). Where
    ``region`` has N entries (zeros), each point's closest point on that face, the point's
    offset from it (both (3, N)) and its region code are written too, as
    :class:`~hoprep.geometry._triangle.TriangleTable` computes them (the same operations
    on the same corners); pass (3, 0), (3, 0) and (0,) arrays for the faces alone.

    A walk goes straight down to the nearer child of each inner node while that child's bound
    is within the best distance so far, leaving the farther child on the stack if it is
    within it too; at a leaf, or where neither child is, it goes on from the last stacked node
    still within the best distance. The answer is the least (distance, face) whatever the
    order of the walk, since a node is left out only when its bound exceeds the best."""
    n = points.shape[0]
    with_closest = region.shape[0] == n and n > 0
    out = np.empty(n, np.int64)
    stack = np.empty(_STACK, np.int64)
    stack_d = np.empty(_STACK)
    prev = 0
    for q in range(n):
        i = visit[q]
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best_j = prev
        best = _tri_d2(px, py, pz, tri_ordered, prev)
        if not best < np.inf:   # a triangle with a non-finite corner cannot be the start
            best = np.inf
        node, sp = 0, 0
        while True:
            child = left[node]
            if child < 0:
                for j in range(first[node], last[node]):
                    d = _tri_d2(px, py, pz, tri_ordered, j)
                    if d < best or (d == best and order[j] < order[best_j]):
                        best, best_j = d, j
            else:
                d_a = _bound(px, py, pz, nodes, child)
                d_b = _bound(px, py, pz, nodes, child + 1)
                near, far, d_near, d_far = child, child + 1, d_a, d_b
                if d_b < d_a:
                    near, far, d_near, d_far = child + 1, child, d_b, d_a
                if d_near <= best:
                    if d_far <= best:
                        stack[sp], stack_d[sp] = far, d_far
                        sp += 1
                    node = near
                    continue
            node = -1
            while sp > 0:
                sp -= 1
                if stack_d[sp] <= best:
                    node = stack[sp]
                    break
            if node < 0:
                break
        out[i] = order[best_j]
        prev = best_j
        if with_closest:
            closest_on_triangle(px, py, pz, tri_ordered[best_j, 0, 0], tri_ordered[best_j, 0, 1],
                                tri_ordered[best_j, 0, 2], tri_ordered[best_j, 1, 0],
                                tri_ordered[best_j, 1, 1], tri_ordered[best_j, 1, 2],
                                tri_ordered[best_j, 2, 0], tri_ordered[best_j, 2, 1],
                                tri_ordered[best_j, 2, 2], closest, offset, region, i)
    return out


@dataclass(frozen=True)
class TreeShape:
    """What a :class:`TriangleTree` keeps of a mesh's shape: its faces, the hierarchy (which
    triangles each node holds, :func:`build`) and the node axes (:func:`axes`); for a shape
    made by :meth:`of`, also the vertices it was made on and every node's extents along its
    axes there. A moved copy of the mesh (same faces) shares it: :meth:`TriangleTree.on`,
    :meth:`TriangleTree.mapped`. 5.8 MB at 55k faces without the faces
    (bench/bench_pipeline.py's per-model line)."""

    faces: np.ndarray   # (F, 3) int64
    left: np.ndarray    # (N,) int64
    first: np.ndarray   # (N,) int64
    last: np.ndarray    # (N,) int64
    order: np.ndarray   # (F,) int64
    axes: np.ndarray    # (N, 3, 3) float64
    vertices: np.ndarray | None = None   # (V, 3) float64, those the extents were taken on
    extents: np.ndarray | None = None    # (N, 6) float64: fit's columns 6-11 on them

    @classmethod
    def of(cls, vertices, faces) -> "TreeShape":
        """The shape of the mesh ``vertices`` ((V, 3) float), ``faces`` ((F, 3) int, F >= 1)."""
        return cls._made(vertices, faces)[0]

    @classmethod
    def _made(cls, vertices, faces) -> tuple["TreeShape", np.ndarray, np.ndarray]:
        """:meth:`of`, with the triangles in tree order and :func:`fit`'s rows on them (a
        tree of these vertices needs no second fit)."""
        vertices, faces = _mesh(vertices, faces)
        tri = np.ascontiguousarray(vertices[faces])
        left, first, last, order = build(tri)
        tri_ordered = np.ascontiguousarray(tri[order])
        node_axes = axes(tri_ordered, first, last)
        nodes = fit(tri_ordered, node_axes, left, first, last)
        shape = cls(faces, left, first, last, order, node_axes, vertices, nodes[:, 6:12].copy())
        return shape, tri_ordered, nodes

    def turned(self, rotation) -> "TreeShape":
        """The shape of a copy turned by ``rotation`` ((3, 3): a direction ``d`` becomes
        ``rotation @ d``): the node axes turned and made orthonormal (:func:`turn`), without
        the original's vertices and extents."""
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.isfinite(rotation).all():
            raise ValueError(f"rotation must be a finite (3, 3) array, got shape {rotation.shape}")
        return dataclasses.replace(self, axes=turn(self.axes, rotation), vertices=None, extents=None)


def _mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~hoprep.geometry._arrays.as_mesh`'s checks, with an empty mesh a ValueError."""
    if np.shape(faces)[:1] == (0,):
        raise ValueError(f"TriangleTree needs (F, 3) faces with F >= 1, got {np.shape(faces)}")
    return as_mesh(vertices, faces, "TriangleTree")


class TriangleTree:
    """Exact closest-triangle queries on one triangle mesh, for many points.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int, F >= 1
        Indices into ``vertices``.

    The hierarchy is built on these vertices; a copy of the mesh moved by a similarity
    transform (same faces) reuses it for a fraction of a build: :meth:`moved`, or
    :meth:`on` with a kept :attr:`shape`.

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(2, 2, 2))
    >>> tree = TriangleTree(box.vertices, box.faces)
    >>> face = tree.closest_faces([[0.0, 0.0, 3.0]])
    >>> bool(box.face_normals[face[0]][2] == 1.0)
    True
    """

    def __init__(self, vertices, faces):
        #: The faces, hierarchy and node axes (shared by moved copies).
        self.shape, self._triangles, self._nodes = TreeShape._made(vertices, faces)

    @classmethod
    def on(cls, shape: TreeShape, vertices, rotation=None) -> "TriangleTree":
        """The tree of ``shape``'s faces on ``vertices``, a moved copy of its mesh.

        Parameters
        ----------
        shape : TreeShape
            Of the mesh before the move (:attr:`shape` of its tree, or :meth:`TreeShape.of`).
        vertices : (V, 3) float
            The copy's vertices (same faces).
        rotation : (3, 3) float or None
            The rotation of the move (a direction ``d`` of the mesh is ``rotation @ d`` in
            the copy; None: not turned). It only orients the node boxes: the bounds are
            recomputed from ``vertices``, so the answers are exact whatever it is, and as
            fast as a new build's when it is the move's (any scale and translation).
        """
        tree = cls.__new__(cls)
        tree._fit(shape if rotation is None else shape.turned(rotation), vertices)
        return tree

    @classmethod
    def mapped(cls, shape: TreeShape, vertices, linear, offset) -> "TriangleTree":
        """The tree of ``shape``'s faces on ``vertices``, a copy of its mesh under the affine
        map ``x -> linear @ x + offset`` of :attr:`TreeShape.vertices`.

        The node boxes come from ``vertices``; each node's extents along its axes are carried
        over through the map (:func:`carry`) and widened by the largest distance of a vertex
        from its mapped original, so that the bounds hold the copy's triangles whatever the
        map: the answers are exact, and as fast as :meth:`on`'s when the map is the copy's
        (a similarity up to rounding, e.g. a float32 pose), for a fraction of its time.
        A shape without vertices or extents (:meth:`TreeShape.turned`), or a map that is not
        finite and invertible, takes :meth:`on` instead.

        Parameters
        ----------
        shape : TreeShape
            Made by :meth:`TreeShape.of`.
        vertices : (V, 3) float
            The copy's vertices (same faces, same rows as ``shape.vertices``).
        linear : (3, 3) float
        offset : (3,) float
        """
        verts, _ = _mesh(vertices, shape.faces)
        m = np.asarray(linear, dtype=np.float64)
        b = np.asarray(offset, dtype=np.float64).reshape(-1)
        if shape.extents is None or shape.vertices is None or m.shape != (3, 3) or b.shape != (3,) \
                or verts.shape != shape.vertices.shape:
            return cls.on(shape, verts)
        least = np.linalg.svd(m, compute_uv=False)[-1] if np.isfinite(m).all() else 0.0
        if not (np.isfinite(b).all() and least > 1e-12 * max(1.0, float(np.abs(m).max()))):
            return cls.on(shape, verts)
        sigma = least * (1.0 - 1e-9)   # below the least singular value, rounding included
        departure = _departure(shape.vertices, m, b, verts)
        if not np.isfinite(departure):
            return cls.on(shape, verts)
        tree = cls.__new__(cls)
        tree.shape = shape
        tree._triangles = _ordered_triangles(verts, shape.faces, shape.order)
        tree._nodes = carry(tree._triangles, shape.axes, shape.extents, shape.left, shape.first,
                            shape.last, np.ascontiguousarray(sigma * np.linalg.inv(m)), b, sigma,
                            departure * (1.0 + 1e-9))
        return tree

    def moved(self, vertices, rotation) -> "TriangleTree":
        """:meth:`on` this tree's shape: the tree of the copy with ``vertices``."""
        return TriangleTree.on(self.shape, vertices, rotation)

    def _fit(self, shape: TreeShape, vertices) -> None:
        vertices, _ = _mesh(vertices, shape.faces)
        #: The faces, hierarchy and node axes (shared by moved copies).
        self.shape = shape
        self._triangles = _ordered_triangles(vertices, shape.faces, shape.order)
        self._nodes = fit(self._triangles, shape.axes, shape.left, shape.first, shape.last)

    @property
    def n_faces(self) -> int:
        return len(self.shape.faces)

    def closest_faces(self, points, visit=None) -> np.ndarray:
        """(N,) int64: the index of the face nearest to each of ``points`` ((N, 3) float).

        Exact in float64 (the least squared distance over all faces; ties to the lowest
        index). ``visit`` is the order in which to answer the points (a permutation of N;
        default their Morton order, :func:`~hoprep.geometry.morton_order`): a caller
        querying one point set against several meshes sorts it once. Only the speed
        depends on it."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(0, np.int64)
        return self._query(pts, visit, np.empty((3, 0)), np.empty((3, 0)), np.zeros(0, np.int8))

    def closest(self, points, visit=None) -> tuple[np.ndarray, ...]:
        """The nearest face to each of ``points`` ((N, 3) float) and the closest point on it.

        Returns ``(face (N,) int64, closest (3, N), region (N,) int8, offset (3, N))``: the
        face as :meth:`closest_faces` finds it, then what
        :meth:`~hoprep.geometry._triangle.TriangleTable.closest` gives for it (the same
        operations on the same corners, bit for bit), in the same pass."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(pts)
        closest, offset, region = np.empty((3, n)), np.empty((3, n)), np.zeros(n, np.int8)
        if n == 0:
            return np.zeros(0, np.int64), closest, region, offset
        face = self._query(pts, visit, closest, offset, region)
        return face, closest, region, offset

    def _query(self, pts, visit, closest, offset, region) -> np.ndarray:
        if visit is None:
            visit = morton_order(np.ascontiguousarray(pts.T))
        elif np.shape(visit) != (len(pts),):
            raise ValueError(f"visit must be ({len(pts)},), got {np.shape(visit)}")
        sh = self.shape
        return query(pts, np.asarray(visit, dtype=np.int64), self._triangles, sh.order, self._nodes,
                     sh.left, sh.first, sh.last, closest, offset, region)
