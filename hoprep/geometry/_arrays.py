"""Input checks shared by the geometry modules (one place for the messages), and the
Morton order their queries share."""

from __future__ import annotations

import numba
import numpy as np

from hoprep.errors import InputError


def as_points(points, name: str = "points") -> np.ndarray:
    """Return ``points`` as a C-contiguous (N, 3) float64 array of finite values."""
    arr = np.ascontiguousarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(None, f"{name} must have shape (N, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(None, f"{name} contains NaN or infinite values")
    return arr


def as_mesh(vertices, faces, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Return ``(vertices (V, 3) float64, faces (F, 3) int64)`` after checking them.

    Raises
    ------
    InputError
        When shapes are wrong, values are not finite, the mesh has no face, or a face
        indexes a vertex that does not exist.
    """
    verts = as_points(vertices, f"{name} vertices")
    tris = np.asarray(faces)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise InputError(None, f"{name} faces must have shape (F, 3), got {tris.shape}")
    if tris.size and not np.issubdtype(tris.dtype, np.integer):
        if not np.array_equal(tris, np.round(tris)):
            raise InputError(None, f"{name} faces must hold integer vertex indices")
    tris = np.ascontiguousarray(tris, dtype=np.int64)
    if len(tris) == 0:
        raise InputError(None, f"{name} has no faces")
    if tris.min() < 0 or tris.max() >= len(verts):
        raise InputError(
            None, f"{name} faces index vertices outside [0, {len(verts)}): "
            f"min {tris.min()}, max {tris.max()}")
    return verts, tris


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(unit normals (F, 3), areas (F,))`` in float64; degenerate faces get zeros.

    The arithmetic of ``np.cross`` on the edges ``b - a`` and ``c - a``, and of the norm
    ``sqrt(x**2 + y**2 + z**2)``, in one compiled pass (about 8x faster than the same
    array expressions in numpy, and the same bits).
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise InputError(None, f"faces index vertices outside [0, {len(v)})")
    return _face_normals(v, f)


@numba.njit(cache=True)
def _face_normals(v, f):
    n = f.shape[0]
    unit = np.zeros((n, 3))
    area = np.empty(n)
    for i in range(n):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        e10, e11, e12 = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        e20, e21, e22 = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        c0 = e11 * e22 - e12 * e21
        c1 = e12 * e20 - e10 * e22
        c2 = e10 * e21 - e11 * e20
        norm = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if norm > 0:
            unit[i, 0], unit[i, 1], unit[i, 2] = c0 / norm, c1 / norm, c2 / norm
        area[i] = 0.5 * norm
    return unit, area


def bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)``: the per-column minimum and maximum of (N, D) finite points, N >= 1.

    The same values as ``points.min(axis=0), points.max(axis=0)`` in one compiled pass
    (numpy's column reductions over a C-ordered (N, 3) array are several times slower).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or len(pts) == 0:
        raise InputError(None, f"bounds need a non-empty (N, D) array, got {pts.shape}")
    return _bounds(pts)


def largest_side(points: np.ndarray) -> float:
    """The largest side of the bounding box of (N, 3) finite points, N >= 1 (:func:`bounds`)."""
    lo, hi = bounds(points)
    return float((hi - lo).max())


@numba.njit(cache=True)
def _bounds(pts):
    lo, hi = pts[0].copy(), pts[0].copy()
    for i in range(1, pts.shape[0]):
        for d in range(pts.shape[1]):
            x = pts[i, d]
            if x < lo[d]:
                lo[d] = x
            elif x > hi[d]:
                hi[d] = x
    return lo, hi


def in_box(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(N,) bool: ``box[0] <= p <= box[1]`` in every coordinate (``box``: (2, 3), lo and hi)."""
    return _in_box(np.ascontiguousarray(points, dtype=np.float64), np.asarray(box, dtype=np.float64))


@numba.njit(cache=True)
def _in_box(points, box):
    out = np.empty(points.shape[0], dtype=np.bool_)
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        out[i] = (box[0, 0] <= x <= box[1, 0] and box[0, 1] <= y <= box[1, 1]
                  and box[0, 2] <= z <= box[1, 2])
    return out


def _spread_bits(bits: int) -> np.ndarray:
    """Table of ``i`` with its bits spread three apart (bit b moved to bit 3 b)."""
    i = np.arange(2 ** bits)
    return sum(((i >> b) & 1) << (3 * b) for b in range(bits)).astype(np.uint16)


# 5 bits per axis (32^3 cells, a 15-bit code): as coherent for the BVH as finer codes,
# and a uint16 key sorts by radix sort.
_MORTON_BITS = 5
_SPREAD = _spread_bits(_MORTON_BITS)


def morton_order(points_t: np.ndarray) -> np.ndarray:
    """Permutation (N,) sorting points, given as (3, N) rows, along a Z-order curve."""
    # reductions along contiguous rows: several times faster than along axis 0 of (N, 3)
    lo = points_t.min(axis=1)
    span = max(float((points_t.max(axis=1) - lo).max()), 1e-300)
    cells = ((points_t - lo[:, None]) * ((2 ** _MORTON_BITS - 1) / span)).astype(np.intp)
    code = _SPREAD[cells[0]] | (_SPREAD[cells[1]] << 1) | (_SPREAD[cells[2]] << 2)
    return np.argsort(code, kind="stable")
