"""Random points on and around triangle meshes.

:func:`sample_surface` draws points uniformly by area (hoeval uses it with 30,000 points per
mesh); :func:`sdf_sample_points` draws the SDF training points of docs/sample-format.md#sampling-recipe.
Both take a ``numpy.random.Generator`` (see :func:`hoprep.seeding.rng_for`), so results are
reproducible for a given seed and key.
"""

from __future__ import annotations

import numba
import numpy as np

from hoprep.constants import NEAR_SURFACE_RATIO, NUM_SAMPLES, VARIANCE_1, VARIANCE_2
from hoprep.errors import InputError
from hoprep.geometry._arrays import as_mesh, face_normals

__all__ = ["near_surface_count", "sample_surface", "sdf_sample_points"]


def near_surface_count(n_total: int, ratio: float = NEAR_SURFACE_RATIO) -> int:
    """Points drawn near the surface of ``n_total``: ``ratio * n_total`` rounded to the nearest
    integer (Python's ``round``), then down to an even count (two copies of the same points).

    The one rounding rule of the recipe (``build-sdf-samples`` has always written these
    counts): 20,000 -> 18,800, 4,000 -> 3,760, 101 -> 94.
    """
    return 2 * (int(round(n_total * ratio)) // 2)


def sample_surface(vertices, faces, n: int, rng: np.random.Generator,
                   areas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``n`` points uniformly by area on a triangle mesh.

    A triangle is chosen with probability proportional to its area, then a point uniformly
    inside it (two uniform numbers folded back into the triangle when their sum exceeds 1).

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex positions (any unit; points come out in the same unit).
    faces : (F, 3) int
        Triangles.
    n : int
        Number of points (>= 0).
    rng : numpy.random.Generator
        Source of randomness.
    areas : (F,) float64 or None
        The faces' areas when the caller has them (``face_normals(vertices, faces)[1]``):
        the same draws, without computing them again.

    Returns
    -------
    points : (n, 3) float64
    face_index : (n,) int64
        The triangle each point lies on.
    """
    verts, tris = as_mesh(vertices, faces)
    if int(n) != n or n < 0:
        raise InputError(None, f"n must be a non-negative integer, got {n!r}")
    area = face_normals(verts, tris)[1] if areas is None else np.asarray(areas, np.float64)
    if area.shape != (len(tris),):
        raise InputError(None, f"areas must have shape ({len(tris)},), got {area.shape}")
    cumulative = np.cumsum(area)
    total = cumulative[-1]
    if not total > 0:
        raise InputError(None, "cannot sample a mesh whose total area is zero")
    # The first face whose running area exceeds the draw (searchsorted's side="right"): an
    # exact inverse-CDF draw that never picks a zero-area face; the last face takes the
    # u == total edge case of floating point.
    draws = rng.random(int(n)) * total
    face_index = _inverse_cdf(cumulative, draws)
    uv = rng.random((int(n), 2))
    return _points_in_faces(verts, tris, face_index, uv), face_index


@numba.njit(cache=True)
def _inverse_cdf(cumulative, draws):
    """``min(searchsorted(cumulative, draws, side="right"), F - 1)`` through a bucket index.

    ``[0, cumulative[-1])`` is cut into F equal buckets; each knows the first face whose
    running area exceeds its lower end, so a draw starts there and steps forward (one or
    two steps on average) instead of a binary search over all faces in random order.
    """
    n_faces = cumulative.shape[0]
    width = cumulative[-1] / n_faces
    first = np.empty(n_faces, dtype=np.int64)
    f = 0
    for k in range(n_faces):
        lo = k * width
        while f < n_faces - 1 and cumulative[f] <= lo:
            f += 1
        first[k] = f
    out = np.empty(draws.shape[0], dtype=np.int64)
    for i in range(draws.shape[0]):
        x = draws[i]
        k = min(max(int(x / width), 0), n_faces - 1)
        while k > 0 and k * width > x:   # rounding put x below its bucket's lower end
            k -= 1
        f = first[k]
        while f < n_faces - 1 and cumulative[f] <= x:
            f += 1
        out[i] = f
    return out


@numba.njit(cache=True)
def _points_in_faces(verts, tris, face_index, uv):
    """``a + u (b - a) + v (c - a)`` on each chosen face, ``(u, v)`` folded when ``u + v > 1``.

    The arithmetic of the numpy expression, element by element, in one pass.
    """
    points = np.empty((face_index.shape[0], 3))
    for i in range(face_index.shape[0]):
        u, v = uv[i, 0], uv[i, 1]
        if u + v > 1.0:
            u, v = 1.0 - u, 1.0 - v
        a, b, c = tris[face_index[i], 0], tris[face_index[i], 1], tris[face_index[i], 2]
        for d in range(3):
            points[i, d] = (verts[a, d] + u * (verts[b, d] - verts[a, d])) \
                + v * (verts[c, d] - verts[a, d])
    return points


def sdf_sample_points(vertices, faces, rng: np.random.Generator, n_total: int = NUM_SAMPLES,
                      var1: float = VARIANCE_1, var2: float = VARIANCE_2, n_uniform: int | None = None,
                      bound: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """SDF training points for one mesh, in normalised units (docs/sample-format.md#sampling-recipe).

    ``(n_total - n_uniform) / 2`` points are drawn on the surface by area; each is perturbed
    twice with isotropic Gaussian noise, once of variance ``var1`` and once of ``var2``
    (variances, not standard deviations: 0.005 is a std of 0.0707). ``n_uniform`` more points
    are uniform in the cube ``[-bound, bound]^3``. Defaults give 9,400 + 9,400 + 1,200.

    Parameters
    ----------
    vertices : (V, 3) float
        The mesh, already normalised (:mod:`hoprep.geometry.normalize`).
    faces : (F, 3) int
    rng : numpy.random.Generator
    n_total : int
        Number of points in all (default 20,000).
    var1, var2 : float
        Noise variances of the two perturbed copies (defaults 0.005 and 0.0005, in squared
        normalised units).
    n_uniform : int or None
        Number of uniform points; ``None`` (default) keeps :func:`near_surface_count` of
        ``n_total`` (47/50, rounded, then down to an even count) near the surface and puts the
        rest in the cube.
    bound : float
        Half-size of the cube of uniform points (default 1.0, normalised units).

    Returns
    -------
    points : (n_total, 3) float64
        Rows ``[0, m)`` carry noise ``var1``, ``[m, 2m)`` noise ``var2`` (same surface points
        in the same order), the last ``n_uniform`` rows are uniform.
    source_face : (n_total,) int64
        Triangle each near-surface point was drawn on; -1 for uniform points.
    """
    if int(n_total) != n_total or n_total < 0:
        raise InputError(None, f"n_total must be a non-negative integer, got {n_total!r}")
    if n_uniform is None:
        n_uniform = n_total - near_surface_count(n_total)
    if int(n_uniform) != n_uniform or not 0 <= n_uniform <= n_total \
            or (n_total - n_uniform) % 2:
        raise InputError(None, f"n_uniform must be in [0, n_total] with n_total - n_uniform "
                         f"even, got n_uniform={n_uniform!r}, n_total={n_total!r}")
    if var1 < 0 or var2 < 0 or not bound > 0:
        raise InputError(None, "variances must be >= 0 and bound > 0")
    m = (n_total - n_uniform) // 2
    surface, face = sample_surface(vertices, faces, m, rng)
    near1 = surface + rng.normal(0.0, np.sqrt(var1), surface.shape)
    near2 = surface + rng.normal(0.0, np.sqrt(var2), surface.shape)
    uniform = rng.uniform(-bound, bound, (int(n_uniform), 3))
    points = np.concatenate([near1, near2, uniform])
    source = np.concatenate([face, face, np.full(int(n_uniform), -1, np.int64)])
    return points, source
