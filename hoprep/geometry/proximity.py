"""Exact distances from points to a mesh surface when only the largest matters, or a weighted
largest: the penetration depth of hand vertices inside an object (``hoeval``'s contact family).

Each point comes with an upper bound of its distance (the distance to any point of the
surface, such as its nearest surface sample), so only the faces whose bounding box lies
within it are tested, with the float64 closest-point arithmetic of
:class:`~hoprep.geometry._triangle.TriangleTable`; where that would be many faces, a BVH
(:class:`~hoprep.geometry.sdf.MeshDistance`). Metres in, metres out.
"""

from __future__ import annotations

import numba
import numpy as np

from hoprep.geometry._triangle import TriangleTable
from hoprep.geometry.sdf import WINDING_NUMBER, MeshDistance

__all__ = ["farthest_surface_distance", "weighted_surface_distance"]

# farthest_surface_distance: above this many (point, face) pairs, or box tests, per face of
# the mesh, a BVH instead (bench/bench_hoeval_parts.py times both ways).
_PAIRS_PER_FACE = 2.0
_CHECKS_PER_FACE = 32.0
# Bounds are widened by this (relative, and metres) against the rounding of where they come
# from (surface samples are convex combinations of the vertices, computed in float64).
_BOUND_SLACK = (1e-9, 1e-12)


def weighted_surface_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                              weights: np.ndarray, upper: np.ndarray) -> float:
    """``max_i weights[i] * dist(points[i], mesh)``, metres: libigl's ``|min (1 - 2w) d|``.

    With every weight 1 (a closed mesh, winding number 1) this is
    :func:`farthest_surface_distance`; otherwise each point's distance is computed.
    """
    w = np.asarray(weights, dtype=np.float64)
    if np.all(w == 1.0):
        return farthest_surface_distance(vertices, faces, points, upper)
    bound = np.asarray(upper, dtype=np.float64) * (1.0 + _BOUND_SLACK[0]) + _BOUND_SLACK[1]
    dist = _nearest_distances(np.ascontiguousarray(vertices, dtype=np.float64),
                              np.ascontiguousarray(faces, dtype=np.int64),
                              np.ascontiguousarray(points, dtype=np.float64), bound)
    return float(np.max(w * dist))


def farthest_surface_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                              upper: np.ndarray) -> float:
    """Largest distance from the points to a mesh surface, metres (exact, in float64).

    ``max_i min_f dist(points[i], face f)``: the penetration depth of the hand vertices
    inside an object. Only the points that can hold the maximum are computed: the one with
    the largest bound first, then together every point whose bound exceeds that distance;
    each of those against the faces whose bounding box lies within its bound. The
    distance to each such face is the float64 closest-point arithmetic of
    :class:`~hoprep.geometry._triangle.TriangleTable`. When the candidates would be many
    (a point equally far from most of the mesh, as at the centre of a sphere), those
    points go to a BVH (:class:`~hoprep.geometry.sdf.MeshDistance`) instead; so do points
    spread over the whole mesh (too many box tests).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    points : (N, 3) float64
        N >= 1 points, metres.
    upper : (N,) float64
        An upper bound of each point's distance to the surface (the distance to any point
        on it, such as the nearest surface sample or vertex).

    Examples
    --------
    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]); f = np.array([[0, 1, 2]])
    >>> p = np.array([[0.2, 0.2, 0.5], [0.2, 0.2, -2.0]])
    >>> farthest_surface_distance(v, f, p, np.array([1.0, 3.0]))
    2.0
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    bound = np.asarray(upper, dtype=np.float64) * (1.0 + _BOUND_SLACK[0]) + _BOUND_SLACK[1]
    if len(pts) == 0 or bound.shape != (len(pts),):
        raise ValueError(f"need N >= 1 points and N bounds, got {pts.shape}, {bound.shape}")
    order = np.argsort(-bound, kind="stable")
    best = _nearest_distances(v, f, pts[order[:1]], bound[order[:1]])[0]
    rest = order[1:][bound[order[1:]] > best]
    if len(rest):
        best = max(best, float(_nearest_distances(v, f, pts[rest], bound[rest]).max()))
    return float(best)


def _nearest_distances(v, f, pts, bound) -> np.ndarray:
    """Each point's distance to the mesh, knowing it is at most ``bound``."""
    pair_point, pair_face = _faces_within(v, f, pts, bound,
                                          int(_PAIRS_PER_FACE * len(f)) + len(pts),
                                          int(_CHECKS_PER_FACE * len(f)) + len(pts))
    if len(pair_point) and pair_point[-1] < 0:   # too many candidates: a BVH
        return MeshDistance(v, f, sign_method=WINDING_NUMBER,
                            few_queries=True).closest(pts)[0]
    found, local = np.unique(pair_face, return_inverse=True)
    _, _, offset = TriangleTable(v, f[found]).closest(
        np.ascontiguousarray(pts[pair_point].T), local.reshape(-1))
    dist = np.sqrt(offset[0] ** 2 + offset[1] ** 2 + offset[2] ** 2)
    nearest = np.full(len(pts), np.inf)
    np.minimum.at(nearest, pair_point, dist)
    missed = ~np.isfinite(nearest)   # no face within a bound: it was not an upper bound
    if missed.any():
        nearest[missed] = MeshDistance(v, f, sign_method=WINDING_NUMBER,
                                       few_queries=True).closest(pts[missed])[0]
    return nearest


@numba.njit(cache=True)
def _faces_within(v, f, pts, bound, max_pairs, max_checks):
    """(point, face) pairs whose face bounding box lies within the point's bound.

    Faces are first tested against the points' common box widened by the largest bound,
    then each survivor against each point. When that would take more than ``max_checks``
    box tests, or make more than ``max_pairs`` pairs, the last pair is ``(-1, -1)``.
    """
    n = pts.shape[0]
    r = 0.0
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(n):
        r = max(r, bound[i])
        for c in range(3):
            lo[c] = min(lo[c], pts[i, c])
            hi[c] = max(hi[c], pts[i, c])
    near = np.empty(f.shape[0], dtype=np.int64)
    boxes = np.empty((f.shape[0], 6))
    n_near = 0
    for j in range(f.shape[0]):
        a, b, c = f[j, 0], f[j, 1], f[j, 2]
        l0 = min(v[a, 0], v[b, 0], v[c, 0])
        h0 = max(v[a, 0], v[b, 0], v[c, 0])
        l1 = min(v[a, 1], v[b, 1], v[c, 1])
        h1 = max(v[a, 1], v[b, 1], v[c, 1])
        l2 = min(v[a, 2], v[b, 2], v[c, 2])
        h2 = max(v[a, 2], v[b, 2], v[c, 2])
        if (l0 > hi[0] + r or h0 < lo[0] - r or l1 > hi[1] + r or h1 < lo[1] - r
                or l2 > hi[2] + r or h2 < lo[2] - r):
            continue
        near[n_near] = j
        boxes[n_near, 0], boxes[n_near, 1], boxes[n_near, 2] = l0, l1, l2
        boxes[n_near, 3], boxes[n_near, 4], boxes[n_near, 5] = h0, h1, h2
        n_near += 1
    pair_point = np.empty(max_pairs + 1, dtype=np.int64)
    pair_face = np.empty(max_pairs + 1, dtype=np.int64)
    if n_near * n > max_checks:
        pair_point[0] = pair_face[0] = -1
        return pair_point[:1], pair_face[:1]
    k = 0
    for m in range(n_near):
        for i in range(n):
            x0 = max(boxes[m, 0] - pts[i, 0], pts[i, 0] - boxes[m, 3], 0.0)
            x1 = max(boxes[m, 1] - pts[i, 1], pts[i, 1] - boxes[m, 4], 0.0)
            x2 = max(boxes[m, 2] - pts[i, 2], pts[i, 2] - boxes[m, 5], 0.0)
            if x0 * x0 + x1 * x1 + x2 * x2 <= bound[i] * bound[i]:
                if k == max_pairs:
                    pair_point[k] = pair_face[k] = -1
                    return pair_point[:k + 1], pair_face[:k + 1]
                pair_point[k], pair_face[k] = i, near[m]
                k += 1
    return pair_point[:k], pair_face[:k]
