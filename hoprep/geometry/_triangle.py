"""Exact closest point on triangles, vectorised over rows, in float64.

A point whose projection falls strictly inside its triangle (all three barycentric
numerators positive, Cramer's rule) has its closest point there, in the face region. Any
other point has its closest point on the boundary: the nearest of the three edges,
each a clamped segment projection, and a clamp at an end means a vertex region. This is
the Voronoi-region classification of C. Ericson, *Real-Time Collision Detection*, section
5.1.5, written as three segment tests instead of the region cascade (fewer array passes,
and degenerate zero-area triangles need no special case). The region is returned too: the
sign test needs the closest *feature*.

:func:`closest_point_on_triangles` writes the formulation as array expressions, component
by component ((3, N) rows); :class:`TriangleTable` runs the same operations in the same
order in one compiled pass per point (the same bits: tests/test_geometry_sdf.py compares
both), with no per-face tables to build.
"""

from __future__ import annotations

import numba
import numpy as np

# Region codes: the closest feature of triangle (a, b, c) = (v0, v1, v2).
FACE = 0
VERTEX = (1, 2, 3)   # vertex k -> code 1 + k
EDGE = (4, 5, 6)     # edge k (from vertex k to vertex k + 1 mod 3) -> code 4 + k


class TriangleTable:
    """Exact closest points on the faces of one mesh, for points each paired with a face.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)

    def closest(self, points_t: np.ndarray, face: np.ndarray) -> tuple[np.ndarray, ...]:
        """Closest point on triangle ``face[i]`` to point ``points_t[:, i]``.

        Parameters
        ----------
        points_t : (3, N) float64
            Query points, one row per coordinate.
        face : (N,) int64

        Returns
        -------
        closest_t : (3, N) float64
            The closest points, one row per coordinate.
        region : (N,) int8
        offset : (3, N) float64
            ``points - closest``, one row per coordinate (for the distance and the sign).
        """
        return _closest_on_faces(np.asarray(points_t, dtype=np.float64),
                                 np.asarray(face, dtype=np.int64), self.vertices, self.faces)


@numba.njit(cache=True, error_model="numpy")
def _closest_on_faces(points_t, face, vertices, faces):
    """:func:`closest_point_on_triangles`'s operations, in its order, point by point."""
    n = face.shape[0]
    closest = np.empty((3, n))
    offset = np.empty((3, n))
    region = np.zeros(n, np.int8)
    for i in range(n):
        f = face[i]
        ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
        closest_on_triangle(points_t[0, i], points_t[1, i], points_t[2, i],
                            vertices[ia, 0], vertices[ia, 1], vertices[ia, 2],
                            vertices[ib, 0], vertices[ib, 1], vertices[ib, 2],
                            vertices[ic, 0], vertices[ic, 1], vertices[ic, 2],
                            closest, offset, region, i)
    return closest, region, offset


@numba.njit(inline="always", error_model="numpy")
def closest_on_triangle(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2, closest, offset, region, i):
    """One point's closest point on triangle ``(a, b, c)``, written to column ``i`` of
    ``closest`` and ``offset`` ((3, N): the point minus it) and to ``region[i]`` (left as it
    is inside the face: callers start it at 0): :func:`closest_point_on_triangles`'s
    operations, in its order. Compiled callers need ``error_model="numpy"`` (a degenerate
    edge divides by zero, and the NaN is then clamped to 0)."""
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    ac0, ac1, ac2 = c0 - a0, c1 - a1, c2 - a2
    bc0, bc1, bc2 = c0 - b0, c1 - b1, c2 - b2
    abab = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    abac = ab0 * ac0 + ab1 * ac1 + ab2 * ac2
    acac = ac0 * ac0 + ac1 * ac1 + ac2 * ac2
    bcbc = bc0 * bc0 + bc1 * bc1 + bc2 * bc2
    denom = abab * acac - abac * abac
    inv = 1.0 / denom if denom > 0 else 0.0
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    wb = acac * d1 - abac * d2
    wc = abab * d2 - abac * d1
    if wb + wc < denom and wb > 0 and wc > 0:
        wb *= inv
        wc *= inv
    else:
        sq = ap0 * ap0 + ap1 * ap1 + ap2 * ap2
        d_bc = (d2 - abac) - (d1 - abab)
        t0, t1, t2 = d1 / abab, d_bc / bcbc, d2 / acac
        t0 = 0.0 if np.isnan(t0) else min(max(t0, 0.0), 1.0)
        t1 = 0.0 if np.isnan(t1) else min(max(t1, 0.0), 1.0)
        t2 = 0.0 if np.isnan(t2) else min(max(t2, 0.0), 1.0)
        q_ab = sq - t0 * (2.0 * d1 - t0 * abab)
        q_bc = (sq - 2.0 * d1 + abab) - t1 * (2.0 * d_bc - t1 * bcbc)
        q_ca = sq - t2 * (2.0 * d2 - t2 * acac)
        on_ca = q_ca < min(q_ab, q_bc)
        on_bc = q_bc < q_ab and not on_ca
        if on_ca:
            t, wb, wc, edge, start, end = t2, 0.0, t2, 6, 1, 3
        elif on_bc:
            t, wb, wc, edge, start, end = t1, 1.0 - t1, t1, 5, 2, 3
        else:
            t, wb, wc, edge, start, end = t0, t0, 0.0, 4, 1, 2
        region[i] = start if t == 0.0 else (end if t == 1.0 else edge)
    r0, r1, r2 = ab0 * wb + ac0 * wc, ab1 * wb + ac1 * wc, ab2 * wb + ac2 * wc
    closest[0, i], closest[1, i], closest[2, i] = a0 + r0, a1 + r1, a2 + r2
    offset[0, i], offset[1, i], offset[2, i] = ap0 - r0, ap1 - r1, ap2 - r2


def closest_point_on_triangles(p, a, b, c) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of each triangle ``(a[i], b[i], c[i])`` to ``p[i]``.

    Parameters
    ----------
    p, a, b, c : (N, 3) float64
        Query points and triangle corners.

    Returns
    -------
    closest : (N, 3) float64
        The closest point on each triangle.
    region : (N,) int8
        The closest feature: ``FACE`` (0), ``VERTEX[k]`` (1 + k), ``EDGE[k]`` (4 + k).
    """
    ab, ac, bc, ap = (np.ascontiguousarray(x.T) for x in (b - a, c - a, c - b, p - a))
    rel, region = _closest_rel(ap, ab, ac, _edge_dots(ab, ac, bc))
    return a + rel.T, region


def _edge_dots(ab: np.ndarray, ac: np.ndarray, bc: np.ndarray) -> np.ndarray:
    """(6, F) per-triangle constants: ab.ab, ab.ac, ac.ac, Cramer's denominator, bc.bc and
    the reciprocal of that denominator (0 for a degenerate triangle)."""
    abab, abac, acac = (ab * ab).sum(axis=0), (ab * ac).sum(axis=0), (ac * ac).sum(axis=0)
    denom = abab * acac - abac * abac
    inv = np.divide(1.0, denom, out=np.zeros_like(denom), where=denom > 0)
    return np.stack([abab, abac, acac, denom, (bc * bc).sum(axis=0), inv])


def _closest_rel(ap, ab, ac, dots):
    """Core of the region test; returns (closest - a as (3, N), region)."""
    abab, abac, acac, denom, _, inv_denom = dots
    # in-place arithmetic: fewer temporaries, so the arrays of a chunk stay in cache
    tmp = np.empty(len(ap[0]))
    d1 = ab[0] * ap[0]
    d1 += np.multiply(ab[1], ap[1], out=tmp)
    d1 += np.multiply(ab[2], ap[2], out=tmp)
    d2 = ac[0] * ap[0]
    d2 += np.multiply(ac[1], ap[1], out=tmp)
    d2 += np.multiply(ac[2], ap[2], out=tmp)
    # barycentric numerators of the projection on the plane (Cramer's rule), made weights
    # by the reciprocal of their sum denom where the projection is strictly inside
    wb = acac * d1
    wb -= np.multiply(abac, d2, out=tmp)
    wc = abab * d2
    wc -= np.multiply(abac, d1, out=tmp)
    inside = np.add(wb, wc, out=tmp) < denom
    inside &= wb > 0
    inside &= wc > 0
    wb *= inv_denom
    wc *= inv_denom
    region = np.zeros(len(d1), np.int8)
    rest = np.flatnonzero(~inside)
    if len(rest):
        ap_rest = np.take(ap, rest, axis=1)
        wb[rest], wc[rest], region[rest] = _on_boundary(
            ap_rest[0] ** 2 + ap_rest[1] ** 2 + ap_rest[2] ** 2, d1[rest], d2[rest],
            np.take(dots, rest, axis=1))
    rel = ab * wb
    rel += ac * wc
    return rel, region


def _on_boundary(ap2, d1, d2, dots):
    """Nearest point on the three edges: weights of b and c, and the region code.

    ``ap2`` is ``|p - a|^2``, ``d1``, ``d2`` the dots of ``p - a`` with ab and ac; the
    squared distance to a segment point ``s + t e`` is ``|p - s|^2 - t (2 (p - s).e - t e.e)``.
    """
    abab, abac, acac, _, bcbc, _ = dots
    d_bc = (d2 - abac) - (d1 - abab)  # (p - b).(c - b)
    # segment parameters: ab from a, bc from b, ca from a (towards c); a zero-length edge
    # gives 0/0, taken as 0 (its start point)
    t = np.empty((3, len(d1)))
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(d1, abab, out=t[0])
        np.divide(d_bc, bcbc, out=t[1])
        np.divide(d2, acac, out=t[2])
    t[np.isnan(t)] = 0.0
    np.clip(t, 0.0, 1.0, out=t)
    q_ab = ap2 - t[0] * (2.0 * d1 - t[0] * abab)
    q_bc = (ap2 - 2.0 * d1 + abab) - t[1] * (2.0 * d_bc - t[1] * bcbc)
    q_ca = ap2 - t[2] * (2.0 * d2 - t[2] * acac)
    on_ca = q_ca < np.minimum(q_ab, q_bc)
    on_bc = (q_bc < q_ab) & ~on_ca
    on_ab = ~(on_bc | on_ca)
    # masks as 0/1 factors: every sum below has a single non-zero term, so it is exact
    t_best = t[0] * on_ab + t[1] * on_bc + t[2] * on_ca
    wb = t_best * on_ab + (1.0 - t_best) * on_bc
    wc = t_best * ~on_ab
    # the feature: the edge, or its start / end vertex where the parameter was clamped
    edge = EDGE[0] + on_bc + 2 * on_ca.astype(np.int8)
    start = VERTEX[0] + on_bc.astype(np.int8)                   # a, b, a
    end = VERTEX[1] + (on_bc | on_ca).astype(np.int8)           # b, c, c
    at_start, at_end = t_best == 0.0, t_best == 1.0
    region = edge + at_start * (start - edge) + at_end * (end - edge)
    return wb, wc, region.astype(np.int8)
