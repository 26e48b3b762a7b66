"""Mesh topology for the sign test: welding, closedness, angle-weighted pseudo-normals."""

from __future__ import annotations

import numba
import numpy as np
import pymeshlab

from hoprep.geometry._arrays import face_normals


def weld_by_position(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at exactly the same position: ``(representative (U,), inverse (V,))``.

    Meshes read from OBJ/PLY often split vertices along UV or normal seams; for topology
    (is the surface closed?) such copies are the same vertex. ``vertices[representative]``
    are the welded vertices (the first of each group, in :func:`numpy.unique`'s order),
    ``inverse[faces]`` the welded faces (face order kept).
    """
    v = np.asarray(vertices)
    if not len(v):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # np.unique(axis=0)'s stable sort of the rows (its order and its equal rows, -0.0 equal
    # to 0.0), as a lexsort of the columns: several times faster than its sort of row records
    order = np.lexsort(v.T[::-1])
    rows = v[order]
    starts = np.empty(len(v), bool)
    starts[0] = True
    starts[1:] = (rows[1:] != rows[:-1]).any(axis=1)
    inverse = np.empty(len(v), np.int64)
    inverse[order] = np.cumsum(starts) - 1
    return order[starts], inverse


def directed_edges(faces: np.ndarray) -> np.ndarray:
    """(3F, 2) directed edges, row ``3 * f + k`` going from vertex k to vertex k + 1 of face f."""
    return np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)


def edge_twins(faces: np.ndarray) -> np.ndarray | None:
    """Twin of each directed edge if the mesh is closed and consistently oriented, else None.

    Closed and oriented: every edge has exactly two faces that traverse it in opposite
    directions (``faces`` welded, no repeated index in a face). That is the condition under
    which the angle-weighted pseudo-normal sign test is exact. The result maps row
    ``3 f + k`` of :func:`directed_edges` to the row of the same edge in the other face.
    """
    reverse = _reverse_edges(faces, int(faces.max()) + 1 if len(faces) else 0)
    if reverse is None or not reverse[1].all():
        return None  # an edge without its reverse: a boundary (or a flipped neighbour)
    return reverse[2]


def _reverse_edges(faces: np.ndarray, n_vert: int) -> tuple[np.ndarray, ...] | None:
    """For each directed edge of :func:`directed_edges` (rows ``3 f + k``): the edges, whether
    the mesh also uses it reversed, and the row of that reversed edge (meaningful where it
    does); None when a face repeats a vertex or a directed edge is used twice (non-manifold
    or inconsistently wound). ``n_vert`` exceeds every index in ``faces``."""
    if len(faces) == 0 or (faces[:, 0] == faces[:, 1]).any() or (faces[:, 1] == faces[:, 2]).any() \
            or (faces[:, 2] == faces[:, 0]).any():
        return None
    edges = directed_edges(faces)
    key = edges[:, 0] * n_vert + edges[:, 1]
    order = np.argsort(key)
    key_sorted = key[order]
    if (np.diff(key_sorted) == 0).any():
        return None
    reverse = edges[:, 1] * n_vert + edges[:, 0]
    pos = np.minimum(np.searchsorted(key_sorted, reverse), len(key_sorted) - 1)
    return edges, key_sorted[pos] == reverse, order[pos]


#: Most boundary loops an open mesh may have for its caps (:func:`cap_faces`): each loop
#: costs one distance bound per query point.
MAX_CAP_LOOPS = 64


def cap_faces(faces: np.ndarray, n_vert: int
              ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray] | None:
    """The loops of an open mesh's boundary and the fan faces that close each one.

    The mesh (``faces`` welded, ``n_vert`` welded vertices) qualifies when it is
    consistently oriented and edge-manifold but for its boundary (every directed edge used
    once), its boundary is at least one and at most :data:`MAX_CAP_LOOPS` simple loops (each
    boundary vertex starts and ends exactly one boundary edge), and the faces closing each
    loop with a fan from a new vertex (vertex ``n_vert + i`` for loop ``i``, at the loop's
    centroid: :func:`cap_centres`) make the mesh closed and consistently oriented.

    Returns
    -------
    (loops, caps, twins) or None
        ``loops``: one (n_i,) int64 array per loop, in the direction the mesh's faces use
        each boundary edge; ``caps``: (sum n_i, 3) int64 fan faces, oriented as the mesh;
        ``twins``: :func:`edge_twins` of the faces followed by the caps. None when the mesh
        does not qualify.
    """
    reverse = _reverse_edges(faces, n_vert)
    if reverse is None:
        return None
    edges, has_twin, _ = reverse
    boundary = edges[~has_twin]
    if len(boundary) == 0:
        return None   # closed
    succ = np.full(n_vert, -1, np.int64)
    succ[boundary[:, 0]] = boundary[:, 1]
    if len(np.unique(boundary[:, 0])) != len(boundary) or len(np.unique(boundary[:, 1])) != len(boundary):
        return None   # a boundary vertex on two loops (a pinch)
    loops, seen = [], np.zeros(n_vert, bool)
    for start in boundary[:, 0]:
        if seen[start]:
            continue
        loop = [start]
        seen[start] = True
        v = succ[start]
        while v != start:
            if v < 0 or seen[v] or len(loop) > len(boundary):
                return None
            loop.append(v)
            seen[v] = True
            v = succ[v]
        loops.append(np.array(loop, np.int64))
        if len(loops) > MAX_CAP_LOOPS:
            return None
    # the mesh uses u -> w on the boundary: the cap uses w -> u, then the centre
    caps = np.concatenate([np.stack([np.roll(loop, -1), loop, np.full(len(loop), n_vert + i)], axis=1)
                           for i, loop in enumerate(loops)])
    twins = edge_twins(np.concatenate([faces, caps]))
    return None if twins is None else (loops, caps, twins)


def cap_centres(vertices: np.ndarray, loops: list[np.ndarray]) -> np.ndarray:
    """(L, 3): the centroid of each loop's vertices (the fan centre of its cap)."""
    return np.array([vertices[loop].mean(axis=0) for loop in loops]).reshape(-1, 3)


def count_components(faces: np.ndarray, n_vert: int) -> int:
    """Number of connected components of faces sharing vertices (unreferenced ones ignored)."""
    faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    return int(_count_components(faces, int(n_vert))) if len(faces) else 0


@numba.njit(inline="always")
def _join(parent, a, b):
    """Union-find: join the sets of ``a`` and ``b``, the lower root becoming the root (every
    element's parent is at most itself: a set's root is its lowest element)."""
    while parent[a] != a:   # path halving
        parent[a] = parent[parent[a]]
        a = parent[a]
    while parent[b] != b:
        parent[b] = parent[parent[b]]
        b = parent[b]
    if a != b:
        parent[max(a, b)] = min(a, b)


@numba.njit(cache=True)
def _count_components(faces, n_vert):
    """Union-find over the vertices joined by each face; the roots among referenced ones."""
    parent = np.arange(n_vert)
    used = np.zeros(n_vert, np.bool_)
    for i in range(faces.shape[0]):
        _join(parent, faces[i, 0], faces[i, 1])
        _join(parent, faces[i, 0], faces[i, 2])
        used[faces[i, 0]] = used[faces[i, 1]] = used[faces[i, 2]] = True
    count = 0
    for v in range(n_vert):
        if used[v] and parent[v] == v:
            count += 1
    return count


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed surface; negative when its faces point inwards (the sum
    of ``a . (b x c) / 6`` over the faces, in face order, in one compiled pass)."""
    return float(_signed_volume(np.ascontiguousarray(vertices, dtype=np.float64),
                                np.ascontiguousarray(faces, dtype=np.int64)))


@numba.njit(cache=True)
def _signed_volume(v, f):
    total = 0.0
    for i in range(f.shape[0]):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        cx = v[b, 1] * v[c, 2] - v[b, 2] * v[c, 1]
        cy = v[b, 2] * v[c, 0] - v[b, 0] * v[c, 2]
        cz = v[b, 0] * v[c, 1] - v[b, 1] * v[c, 0]
        total += v[a, 0] * cx + v[a, 1] * cy + v[a, 2] * cz
    return total / 6.0


def pseudo_normals(vertices: np.ndarray, faces: np.ndarray, twins: np.ndarray
                   ) -> tuple[np.ndarray, ...]:
    """Angle-weighted pseudo-normals of a closed, oriented mesh (welded ``faces``).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
        Welded faces.
    twins : (3F,) int64
        From :func:`edge_twins`.

    Returns
    -------
    face_n : (F, 3) float64
        Unit face normals.
    edge_n : (F, 3, 3) float64
        ``edge_n[f, k]``: sum of the normals of the two faces sharing edge k of face f.
    vertex_n : (V, 3) float64
        Sum over incident faces of the face normal weighted by the corner angle.

    The corner angle between edge k (to corner k + 1) and edge k + 2 reversed (to corner
    k + 2) is ``arccos`` (numpy's, clipped to [-1, 1]) of their dot product (x, y, then z
    terms added in turn) over the product of their lengths; a vertex sums its corners
    k = 0, 1, 2 in turn, each in face order. The compiled passes give the bits of that
    formula written with numpy arrays (tested).
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    face_n, _ = face_normals(v, f)
    angle = np.arccos(np.clip(_corner_cosines(v, f), -1.0, 1.0))
    vertex_n = _angle_weighted_sums(f, angle, face_n, len(v))
    return face_n, _edge_sums(face_n, np.ascontiguousarray(twins, dtype=np.int64), len(f)), vertex_n


@numba.njit(cache=True)
def _edge_sums(face_n, twins, n_faces):
    """(F, 3, 3): per edge k of face f, its face's normal plus its twin's face's."""
    out = np.empty((n_faces, 3, 3))
    for i in range(n_faces):
        for k in range(3):
            g = twins[3 * i + k] // 3
            for d in range(3):
                out[i, k, d] = face_n[i, d] + face_n[g, d]
    return out


@numba.njit(cache=True)
def _corner_cosines(v, f):
    """(F, 3): the cosine of each face's corner angle, ``-(e_k . e_{k+2}) / (|e_k| |e_{k+2}|)``
    with ``e_k`` the edge from corner k to corner k + 1 (0 for a zero-length edge)."""
    n = f.shape[0]
    out = np.empty((n, 3))
    e = np.empty((3, 3))
    length = np.empty(3)
    for i in range(n):
        for k in range(3):
            a, b = f[i, k], f[i, (k + 1) % 3]
            for d in range(3):
                e[k, d] = v[b, d] - v[a, d]
            length[k] = np.sqrt(e[k, 0] * e[k, 0] + e[k, 1] * e[k, 1] + e[k, 2] * e[k, 2])
        for k in range(3):
            back = (k + 2) % 3
            dot = e[k, 0] * e[back, 0] + e[k, 1] * e[back, 1] + e[k, 2] * e[back, 2]
            out[i, k] = -dot / max(length[k] * length[back], 1e-300)
    return out


@numba.njit(cache=True)
def _angle_weighted_sums(f, angle, face_n, n_vert):
    """(V, 3): per vertex, corner k = 0, 1, 2 in turn, the sum in face order of the corner's
    angle times its face's normal (the order of three ``np.bincount`` sums added up)."""
    out = np.zeros((n_vert, 3))
    part = np.zeros((n_vert, 3))
    for k in range(3):
        part[:] = 0.0
        for i in range(f.shape[0]):
            u = f[i, k]
            for d in range(3):
                part[u, d] += angle[i, k] * face_n[i, d]
        for u in range(n_vert):
            for d in range(3):
                out[u, d] += part[u, d]
    return out


def feature_side(offset: np.ndarray, face: np.ndarray, region: np.ndarray, face_n: np.ndarray,
                 edge_n: np.ndarray, vertex_n: np.ndarray, faces: np.ndarray, flip: float
                 ) -> np.ndarray:
    """(N,) float64: the dot product of each offset with the pseudo-normal of its closest
    feature, times ``flip`` (+-1): positive where the point leaves the surface.

    ``offset`` (3, N): point minus closest point; ``face`` (N,) int64 and ``region`` (N,)
    int8: the closest face and which of its features (:mod:`hoprep.geometry._triangle`'s
    codes: face 0, vertex 1-3, edge 4-6); ``face_n``, ``edge_n``, ``vertex_n`` as
    :func:`pseudo_normals` returns them for the welded ``faces``. The sum is
    ``(o_x n_x + o_y n_y) + o_z n_z``, each normal read where the region says, so no
    per-feature table is made."""
    return _feature_side(np.ascontiguousarray(offset, dtype=np.float64),
                         np.ascontiguousarray(face, dtype=np.int64), np.ascontiguousarray(region),
                         face_n, edge_n, vertex_n, np.ascontiguousarray(faces, dtype=np.int64),
                         float(flip))


@numba.njit(cache=True)
def _feature_side(offset, face, region, face_n, edge_n, vertex_n, faces, flip):
    n = face.shape[0]
    out = np.empty(n)
    for i in range(n):
        f, r = face[i], region[i]
        if r == 0:
            nx, ny, nz = face_n[f, 0], face_n[f, 1], face_n[f, 2]
        elif r <= 3:
            v = faces[f, r - 1]
            nx, ny, nz = vertex_n[v, 0], vertex_n[v, 1], vertex_n[v, 2]
        else:
            nx, ny, nz = edge_n[f, r - 4, 0], edge_n[f, r - 4, 1], edge_n[f, r - 4, 2]
        out[i] = offset[0, i] * (flip * nx) + offset[1, i] * (flip * ny) + offset[2, i] * (flip * nz)
    return out


def suspect_faces(vertices: np.ndarray, faces: np.ndarray, welded: np.ndarray,
                  flip: float, winding, twins: np.ndarray | None = None) -> np.ndarray:
    """(F,) bool: faces near which the pseudo-normal sign of a closed mesh may be wrong:
    the :func:`flagged_faces` and their one-ring (faces sharing a welded vertex with one)."""
    return one_ring(flagged_faces(vertices, faces, welded, flip, winding, twins), welded)


def one_ring(flagged: np.ndarray, welded: np.ndarray) -> np.ndarray:
    """(F,) bool: ``flagged`` faces and every face sharing a (welded) vertex with one."""
    if not flagged.any():
        return flagged
    return flagged | corners_of(flagged, welded)[welded].any(axis=1)


def corners_of(flagged: np.ndarray, welded: np.ndarray) -> np.ndarray:
    """(U,) bool over the welded vertices: those of a ``flagged`` face."""
    corner = np.zeros(int(welded.max()) + 1, bool)
    corner[welded[flagged].reshape(-1)] = True
    return corner


def flagged_faces(vertices: np.ndarray, faces: np.ndarray, welded: np.ndarray,
                  flip: float, winding, twins: np.ndarray | None = None) -> np.ndarray:
    """(F,) bool: the faces of a closed mesh that cross another face or are buried inside
    another part: the pseudo-normal sign of a point is wrong only where its closest
    feature (face, edge or vertex) touches one of them.

    The pseudo-normal tells on which side of the *closest sheet* a point lies. That is the
    inside/outside answer only where the sheet is not itself inside another part of the mesh.
    Self-intersecting meshes (posed MANO hands often are) and nested or overlapping shells
    have such buried sheets. Flagged: faces that cross another face (pymeshlab), faces
    buried whole (non-zero winding number just outside them).
    ``winding`` evaluates the mesh's winding number at (N, 3) points (the caller's cached
    hierarchy, e.g. :meth:`MeshDistance.winding_number`, which its sign queries reuse).

    A face is buried or exposed with its whole *patch*: the faces connected to it across
    edges (``twins``, :func:`edge_twins` of ``welded``) without passing a crossing face.
    No other sheet crosses a patch, so the winding number just outside it is one value
    along it, and one probe per patch (its largest face's) answers for all of its faces.
    Without ``twins`` every face is its own patch.
    """
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces))
    ms.compute_selection_by_self_intersections_per_face()
    suspect = ms.current_mesh().face_selection_array().astype(bool)
    n_vert = int(welded.max()) + 1
    if count_components(welded, n_vert) > 1 or suspect.any():
        # Just outside an exposed face the winding number is 0; outside a face buried in k
        # other parts it is k. (On the face itself it is ill-defined.) The step is tiny so
        # that it does not cross another sheet; a sheet closer than that to another one can
        # be missed, a limit stated in docs/geometry.md.
        unit, area = face_normals(vertices, faces)
        patch, probed = _patches(suspect, twins, area)
        step = 1e-6 * np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))
        probe = vertices[faces[probed]].mean(axis=1) + (flip * step) * unit[probed]
        buried = np.abs(winding(probe)) >= 0.5
        suspect |= buried[patch]
    return suspect


def _patches(crossing: np.ndarray, twins: np.ndarray | None, area: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """The patch of each face ((F,) int64, 0..P-1) and the face probed for each patch
    ((P,) int64, its largest): faces joined across edges (``twins``) where neither face is
    ``crossing``; a crossing face (flagged anyway) is a patch of its own."""
    n = len(crossing)
    if twins is None:
        return np.arange(n), np.arange(n)
    return _patch_labels(np.ascontiguousarray(crossing, dtype=np.bool_),
                         np.ascontiguousarray(twins, dtype=np.int64),
                         np.ascontiguousarray(area, dtype=np.float64))


@numba.njit(cache=True)
def _patch_labels(crossing, twins, area):
    """:func:`_patches` by union-find: patches numbered in the order of their lowest face,
    each probed at its largest face (the lowest-numbered of equal ones)."""
    n = crossing.shape[0]
    parent = np.arange(n)
    for f in range(n):
        if crossing[f]:
            continue
        for k in range(3):
            g = twins[3 * f + k] // 3
            if not crossing[g]:
                _join(parent, f, g)
    patch = np.empty(n, np.int64)
    probed = np.empty(n, np.int64)
    n_patches = 0
    for f in range(n):   # a root is the lowest face of its patch: it comes first
        r = f
        while parent[r] != r:
            r = parent[r]
        if r == f:
            patch[f] = n_patches
            probed[n_patches] = f
            n_patches += 1
        else:
            patch[f] = patch[r]
            if area[f] > area[probed[patch[f]]]:
                probed[patch[f]] = f
    return patch, probed[:n_patches].copy()
