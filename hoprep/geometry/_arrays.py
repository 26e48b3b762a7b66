"""Input checks shared by the geometry modules (one place for the messages)."""

from __future__ import annotations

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
    """Return ``(unit normals (F, 3), areas (F,))`` in float64; degenerate faces get zeros."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    a = v[f[:, 0]]
    e1, e2 = v[f[:, 1]] - a, v[f[:, 2]] - a
    # The cross product written out: the arithmetic of np.cross, without its overhead.
    cross = np.empty_like(e1)
    cross[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    cross[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    cross[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    norm = np.sqrt(cross[:, 0] ** 2 + cross[:, 1] ** 2 + cross[:, 2] ** 2)
    unit = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return unit, 0.5 * norm
