"""Inside tests by the generalised winding number, exact and fast on closed meshes.

The generalised winding number ``w`` of a point (Jacobson et al. 2013) is the solid angle the
mesh subtends, over ``4 pi``; a point is inside where ``|w| >= 0.5``. For a *closed* mesh
(every undirected edge used as often in one direction as in the other: a 2-cycle, which
allows self-intersections, nested shells and non-manifold edges), ``w`` is an integer and
equals the signed number of times a ray from the point crosses the surface:

    w(q) = sum over the triangles the ray q + t (0, 0, 1), t > 0, crosses of sign(n_z)

(``n`` the face normal of the triangle's vertex order). :class:`InsideTest` computes that
count exactly, with a 2-D grid over the triangles' projections onto the xy plane, in a
compiled kernel (numba). A vertical ray through an edge or a vertex is assigned to exactly
one of the triangles around it by simulation of simplicity: the query is displaced by
``(eps, eps**2)`` in x and y, and every edge's orientation test is evaluated once in a
canonical vertex order, so the two triangles of an edge take complementary decisions.
Points exactly on the surface (``w = 1/2`` in theory) count as inside when the surface is
at or above them along z.

Meshes that are not closed (open predictions, ShapeNet objects with holes) go to libigl's
fast winding number (:class:`hoprep.geometry.sdf.FastWindingNumber`, its hierarchy built
once per mesh, on the first query), which approximates ``w`` away from 0 and 1 too. On
closed meshes the two agree except within libigl's approximation error of the surface
(docs/hoeval-score.md).

Speed (docs/benchmarks.md, ``bench/bench_hoeval_parts.py``): on a 100k-face marching-cubes mesh
and 20,000 points, building and querying take 10-11 ms where libigl's one-shot
fast winding number (``igl.fast_winding_number``, which rebuilds its tree at every call)
takes 74-80.
"""

from __future__ import annotations

import numba
import numpy as np

from hoprep.geometry._arrays import as_mesh, as_points, bounds
from hoprep.geometry.sdf import FastWindingNumber, _inside, winding_number

__all__ = ["InsideTest", "is_closed"]

# Grid cells per triangle at most (the grid side is sized from the triangles' extents).
_MAX_CELLS_PER_FACE = 4
# Grid entries (face, cell) per face at most, on average.
_MAX_ENTRIES_PER_FACE = 32
# From this many faces on, grid cells of a whole face extent instead of half of one.
_MANY_FACES = 10_000


@numba.njit(cache=True)
def _edge_balance_zero(faces: np.ndarray, n_vertices: int) -> bool:
    """True when every undirected edge is used equally often in both directions.

    The half-edges are bucketed by their lower vertex (a counting sort), each stored as
    ``2 * upper + (1 if it runs upwards)``; each vertex's edges are then balanced in a
    scratch array indexed by the upper vertex, cleared as it is read: no hash table, and
    linear in the number of edges.
    """
    n_faces = faces.shape[0]
    start = np.zeros(n_vertices + 1, dtype=np.int64)
    for f in range(n_faces):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            if a != b:  # a degenerate edge has no direction: it cannot unbalance w
                start[min(a, b) + 1] += 1
    for v in range(n_vertices):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    edge = np.empty(start[n_vertices], dtype=np.int64)
    for f in range(n_faces):
        for k in range(3):
            a, b = faces[f, k], faces[f, (k + 1) % 3]
            if a != b:
                lo = min(a, b)
                edge[fill[lo]] = 2 * max(a, b) + (1 if a < b else 0)
                fill[lo] += 1
    balance = np.zeros(n_vertices, dtype=np.int64)
    for v in range(n_vertices):
        s, e = start[v], start[v + 1]
        for i in range(s, e):
            balance[edge[i] >> 1] += 2 * (edge[i] & 1) - 1
        unbalanced = False
        for i in range(s, e):
            up = edge[i] >> 1
            unbalanced |= balance[up] != 0
            balance[up] = 0
        if unbalanced:
            return False
    return True


def is_closed(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when the mesh is a closed 2-cycle (its winding number is an exact integer).

    Every undirected edge must be traversed as often from one end as from the other: a
    closed, consistently oriented surface, possibly self-intersecting, non-manifold or in
    several shells. Vertex positions are not welded: a seam of duplicated vertices is open.
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return False
    return bool(_edge_balance_zero(faces, len(vertices)))


@numba.njit(cache=True)
def _face_boxes(v: np.ndarray, faces: np.ndarray):
    """(F, 4) float64 ``x_min, x_max, y_min, y_max`` of each face's projection, and the mean
    over faces of the larger side of that box."""
    boxes = np.empty((faces.shape[0], 4))
    total = 0.0
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        boxes[f, 0] = min(v[a, 0], v[b, 0], v[c, 0])
        boxes[f, 1] = max(v[a, 0], v[b, 0], v[c, 0])
        boxes[f, 2] = min(v[a, 1], v[b, 1], v[c, 1])
        boxes[f, 3] = max(v[a, 1], v[b, 1], v[c, 1])
        total += max(boxes[f, 1] - boxes[f, 0], boxes[f, 3] - boxes[f, 2])
    return boxes, total / max(faces.shape[0], 1)


@numba.njit(cache=True)
def _face_cells(boxes: np.ndarray, lo_x: float, lo_y: float, cell: float,
                nx: int, ny: int):
    """(F, 4) int64 cell ranges ``i0, i1, j0, j1`` of each face's xy bounding box, and the
    number of (face, cell) entries they make."""
    n_faces = boxes.shape[0]
    ranges = np.empty((n_faces, 4), dtype=np.int64)
    entries = 0
    for f in range(n_faces):
        ranges[f, 0] = min(max(int(np.floor((boxes[f, 0] - lo_x) / cell)), 0), nx - 1)
        ranges[f, 1] = min(max(int(np.floor((boxes[f, 1] - lo_x) / cell)), 0), nx - 1)
        ranges[f, 2] = min(max(int(np.floor((boxes[f, 2] - lo_y) / cell)), 0), ny - 1)
        ranges[f, 3] = min(max(int(np.floor((boxes[f, 3] - lo_y) / cell)), 0), ny - 1)
        entries += (ranges[f, 1] - ranges[f, 0] + 1) * (ranges[f, 3] - ranges[f, 2] + 1)
    return ranges, entries


@numba.njit(cache=True)
def _build_grid(faces: np.ndarray, ranges: np.ndarray, nx: int, ny: int):
    """Bucket each face into the xy cells its projected bounding box touches (CSR)."""
    n_faces = faces.shape[0]
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    for f in range(n_faces):
        for i in range(ranges[f, 0], ranges[f, 1] + 1):
            for j in range(ranges[f, 2], ranges[f, 3] + 1):
                counts[i * ny + j + 1] += 1
    for c in range(nx * ny):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    members = np.empty(counts[-1], dtype=np.int64)
    for f in range(n_faces):
        for i in range(ranges[f, 0], ranges[f, 1] + 1):
            for j in range(ranges[f, 2], ranges[f, 3] + 1):
                members[fill[i * ny + j]] = f
                fill[i * ny + j] += 1
    return counts, members


@numba.njit(cache=True, inline="always")
def _edge_side(v: np.ndarray, i: int, j: int, qx: float, qy: float):
    """Orientation of q against the directed edge i -> j in xy: (value, nonzero sign).

    Evaluated in the canonical order (smaller vertex index first) and negated for the other
    direction, so both faces of an edge see bitwise opposite values. The sign of a zero is
    that of q moved by (eps, eps^2): the sign of -dy, or of dx when the edge is parallel to x.
    """
    a, b, flip = (i, j, 1.0) if i < j else (j, i, -1.0)
    dx = v[b, 0] - v[a, 0]
    dy = v[b, 1] - v[a, 1]
    side = dx * (qy - v[a, 1]) - dy * (qx - v[a, 0])
    tie = -dy if dy != 0.0 else dx
    sign = (1.0 if side > 0.0 else -1.0) if side != 0.0 else (1.0 if tie > 0.0 else -1.0)
    return flip * side, flip * sign


@numba.njit(cache=True)
def _crossings(v: np.ndarray, faces: np.ndarray, boxes: np.ndarray, counts: np.ndarray,
               members: np.ndarray, lo_x: float, lo_y: float, hi_x: float, hi_y: float,
               cell: float, nx: int, ny: int, q: np.ndarray) -> np.ndarray:
    """Signed crossings of the +z ray from each query point (the exact winding number).

    A face whose projected box does not hold q (strictly outside it: q moved by
    ``(eps, eps**2)`` is then outside too) is skipped before the edge tests.
    """
    out = np.zeros(q.shape[0], dtype=np.int64)
    for p in range(q.shape[0]):
        qx, qy, qz = q[p, 0], q[p, 1], q[p, 2]
        if qx < lo_x or qx > hi_x or qy < lo_y or qy > hi_y:
            continue
        i = min(max(int(np.floor((qx - lo_x) / cell)), 0), nx - 1)
        j = min(max(int(np.floor((qy - lo_y) / cell)), 0), ny - 1)
        c = i * ny + j
        w = 0
        for m in range(counts[c], counts[c + 1]):
            f = members[m]
            if (qx < boxes[f, 0]) | (qx > boxes[f, 1]) | (qy < boxes[f, 2]) | (qy > boxes[f, 3]):
                continue  # (one branch for the four tests)
            a, b, d = faces[f, 0], faces[f, 1], faces[f, 2]
            if a == b or b == d or d == a:
                continue
            e_ab, s_ab = _edge_side(v, a, b, qx, qy)
            e_bc, s_bc = _edge_side(v, b, d, qx, qy)
            if s_ab != s_bc:
                continue  # q is outside the face's projection
            e_ca, s_ca = _edge_side(v, d, a, qx, qy)
            if s_bc != s_ca:
                continue
            # Height of the face over q: barycentric weights are the opposite edge tests
            # (all of the face's orientation sign s_ab, or zero).
            above = e_bc * (v[a, 2] - qz) + e_ca * (v[b, 2] - qz) + e_ab * (v[d, 2] - qz)
            if above * s_ab >= 0.0:
                w += 1 if s_ab > 0 else -1
        out[p] = w
    return out


class InsideTest:
    """Reusable inside test of one mesh: ``|generalised winding number| >= 0.5``.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int

    Attributes
    ----------
    exact : bool
        True for a closed mesh (:func:`is_closed`): the winding number is the exact signed
        crossing count. False: libigl's fast winding number (:class:`FastWindingNumber`,
        built on the first call and kept).

    Examples
    --------
    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])   # outward tetrahedron
    >>> test = InsideTest(v, f)
    >>> test.exact, test(np.array([[0.1, 0.1, 0.1], [1.0, 1.0, 1.0]])).tolist()
    (True, [True, False])
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.exact = is_closed(self.vertices, self.faces)
        self._fast = None  # the open mesh's FastWindingNumber, built on the first query
        if self.exact:
            self._grid = self._make_grid()

    def _make_grid(self):
        v, f = self.vertices, self.faces
        lo, hi = (b[:2] for b in bounds(v))
        boxes, extent = _face_boxes(v, f)
        area = float(np.prod(np.maximum(hi - lo, 1e-12)))
        # Cells about half a face's projected extent (measured: fewest tests per query),
        # a whole one on meshes of many faces (where the finer grid's build costs more
        # than it saves on the ~20k IoU queries), and no more than a few cells per face.
        per_extent = 0.5 if len(f) < _MANY_FACES else 1.0
        cell = max(per_extent * extent, np.sqrt(area / (_MAX_CELLS_PER_FACE * len(f))), 1e-12)
        # A box flat in x or y (a planar or vertical mesh) has area ~0: cap the cells anyway.
        cell = max(cell, float(np.max(hi - lo)) / (_MAX_CELLS_PER_FACE * len(f) + 64))
        while True:
            nx, ny = (int(n) for n in np.maximum(np.ceil((hi - lo) / cell), 1))
            ranges, entries = _face_cells(boxes, lo[0], lo[1], cell, nx, ny)
            # Large faces among many small ones would fill many cells each: coarsen then.
            if entries <= _MAX_ENTRIES_PER_FACE * len(f) or nx * ny == 1:
                break
            cell *= 2.0
        counts, members = _build_grid(f, ranges, nx, ny)
        return boxes, counts, members, float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]), \
            cell, nx, ny

    def winding_number(self, points: np.ndarray) -> np.ndarray:
        """(N,) int64 exact winding numbers (closed meshes only)."""
        if not self.exact:
            raise ValueError("the exact winding number needs a closed mesh")
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        return _crossings(self.vertices, self.faces, *self._grid, pts)

    def winding(self, points: np.ndarray, exact_open: bool = False) -> np.ndarray:
        """(N,) float64 generalised winding numbers: exact integers on a closed mesh; on an open
        one libigl's fast winding number, or with ``exact_open`` the exact sum of every
        triangle's solid angle (libigl's ``winding_number``, O(N F))."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if self.exact:
            return self.winding_number(pts).astype(np.float64)
        if len(pts) == 0:
            return np.zeros(0)
        if exact_open:
            return winding_number(self.vertices, self.faces, pts, exact=True)
        if self._fast is None:
            self._fast = FastWindingNumber(*as_mesh(self.vertices, self.faces))
        return self._fast(as_points(pts))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: inside (``|w| >= 0.5``)."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(0, dtype=bool)
        if self.exact:
            return self.winding_number(pts) != 0
        return _inside(self.winding(pts))
