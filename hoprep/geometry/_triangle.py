"""Exact closest point on triangles, vectorised over rows, in float64.

The region test follows the Voronoi-region classification of a point against a triangle
(vertex, edge or face region), as described in C. Ericson, *Real-Time Collision Detection*,
section 5.1.5. The region is returned too: the sign test needs the closest *feature*.

Arrays are handled component by component ((3, N) rows): on 40,000 points this is several
times faster than ``einsum`` over (N, 3) arrays, and the signed-distance budget is tight.
"""

from __future__ import annotations

import numpy as np

# Region codes: the closest feature of triangle (a, b, c) = (v0, v1, v2).
FACE = 0
VERTEX = (1, 2, 3)   # vertex k -> code 1 + k
EDGE = (4, 5, 6)     # edge k (from vertex k to vertex k + 1 mod 3) -> code 4 + k


class TriangleTable:
    """Per-face data for repeated closest-point queries: corner a, edges ab, ac, their dots.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        tri = vertices[faces]
        self.a = np.ascontiguousarray(tri[:, 0].T)             # (3, F)
        self.ab = np.ascontiguousarray((tri[:, 1] - tri[:, 0]).T)
        self.ac = np.ascontiguousarray((tri[:, 2] - tri[:, 0]).T)
        self.abab = (self.ab * self.ab).sum(axis=0)
        self.abac = (self.ab * self.ac).sum(axis=0)
        self.acac = (self.ac * self.ac).sum(axis=0)

    def closest(self, points_t: np.ndarray, face: np.ndarray) -> tuple[np.ndarray, ...]:
        """Closest point on triangle ``face[i]`` to point ``points_t[:, i]``.

        Parameters
        ----------
        points_t : (3, N) float64
            Query points, one row per coordinate (C-contiguous).
        face : (N,) int64

        Returns
        -------
        closest_t : (3, N) float64
            The closest points, one row per coordinate.
        region : (N,) int8
        offset : (3, N) float64
            ``points - closest``, one row per coordinate (for the distance and the sign).
        """
        # np.take on C-ordered (3, F) tables keeps every row contiguous (fast ufuncs)
        a = np.take(self.a, face, axis=1)
        ab, ac = np.take(self.ab, face, axis=1), np.take(self.ac, face, axis=1)
        ap = points_t - a
        rel, region = _closest_rel(ap, ab, ac, np.take(self.abab, face),
                                   np.take(self.abac, face), np.take(self.acac, face))
        return a + rel, region, ap - rel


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
    ab, ac, ap = (np.ascontiguousarray(x.T) for x in (b - a, c - a, p - a))
    rel, region = _closest_rel(ap, ab, ac, (ab * ab).sum(0), (ab * ac).sum(0),
                               (ac * ac).sum(0))
    return a + rel.T, region


def _closest_rel(ap, ab, ac, abab, abac, acac):
    """Core of the region test; returns (closest - a as (3, N), region)."""
    d1 = ab[0] * ap[0] + ab[1] * ap[1] + ab[2] * ap[2]
    d2 = ac[0] * ap[0] + ac[1] * ap[1] + ac[2] * ap[2]
    # barycentric numerators of the projection on the plane (Cramer's rule)
    vb = acac * d1 - abac * d2
    vc = abab * d2 - abac * d1
    va = abab * acac - abac * abac - vb - vc
    # Most points project inside their closest triangle: treat those in one pass and run
    # the full region cascade only on the rest (all of va, vb, vc > 0 excludes the others).
    inside = (va > 0) & (vb > 0) & (vc > 0)
    denom = va + vb + vc
    wb = np.where(inside, vb, 0.0) / np.where(inside, denom, 1.0)
    wc = np.where(inside, vc, 0.0) / np.where(inside, denom, 1.0)
    region = np.zeros(len(d1), np.int8)
    rest = np.flatnonzero(~inside)
    if len(rest):
        wb[rest], wc[rest], region[rest] = _cascade(
            d1[rest], d2[rest], abab[rest], abac[rest], acac[rest],
            va[rest], vb[rest], vc[rest])
    rel = wb * ab + wc * ac
    if len(rest):
        # Degenerate (zero-area) triangles (never "inside"): the closest point lies on an edge.
        bad = rest[~np.isfinite(rel[:, rest]).all(axis=0)]
        if len(bad):
            rel[:, bad], region[bad] = _closest_on_edges(ap[:, bad].T, ab[:, bad].T, ac[:, bad].T)
    return rel, region


def _cascade(d1, d2, abab, abac, acac, va, vb, vc):
    """Ericson's region cascade: barycentric weights (of b, c) and region of each row."""
    # dots of the edges with p - b and p - c follow from d1, d2 and the edge dots
    d3, d4 = d1 - abab, d2 - abac
    d5, d6 = d1 - abac, d2 - acac
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        wb, wc = vb / denom, vc / denom
        region = np.zeros(len(d1), np.int8)
        # Later assignments take precedence: walk the regions in reverse order of the test.
        steps = [
            ((va <= 0) & (d4 >= d3) & (d5 >= d6), EDGE[1], None, None),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), EDGE[2], 0.0, d2 / (d2 - d6)),
            ((d6 >= 0) & (d5 <= d6), VERTEX[2], 0.0, 1.0),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), EDGE[0], d1 / (d1 - d3), 0.0),
            ((d3 >= 0) & (d4 <= d3), VERTEX[1], 1.0, 0.0),
            ((d1 <= 0) & (d2 <= 0), VERTEX[0], 0.0, 0.0),
        ]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        for cond, code, b_weight, c_weight in steps:
            if b_weight is None:  # edge bc: b + t (c - b)
                b_weight, c_weight = 1.0 - t_bc, t_bc
            wb = np.where(cond, b_weight, wb)
            wc = np.where(cond, c_weight, wc)
            region = np.where(cond, code, region)
    return wb, wc, region.astype(np.int8)


def _closest_on_edges(ap, ab, ac) -> tuple[np.ndarray, np.ndarray]:
    """Closest point (relative to a, as (3, M)) on the three edges, with its edge code."""
    zero = np.zeros_like(ap)
    best = np.full(len(ap), np.inf)
    rel = np.zeros_like(ap)
    region = np.zeros(len(ap), np.int8)
    for k, (s, e) in enumerate([(zero, ab), (ab, ac), (ac, zero)]):
        se = e - s
        length2 = (se * se).sum(axis=1)
        t = np.divide(((ap - s) * se).sum(axis=1), length2, out=np.zeros(len(ap)),
                      where=length2 > 0)
        q = s + np.clip(t, 0.0, 1.0)[:, None] * se
        dist2 = ((ap - q) ** 2).sum(axis=1)
        better = dist2 < best
        best[better], rel[better], region[better] = dist2[better], q[better], EDGE[k]
    return rel.T, region
