"""Wavefront OBJ writing shared by the synthetic benchmark and the ground-truth export.

Byte-deterministic (fixed decimals, no timestamps), atomic (``hoprep.io``). Vertices are
written with 8 decimals: 1e-8 m resolution, far below any tolerance of the toolkit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoprep.io import write_bytes_atomic

__all__ = ["obj_bytes", "write_obj"]


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None,
              uvs: np.ndarray | None = None, decimals: int = 8) -> bytes:
    """Wavefront OBJ text of a triangle mesh (one object, 1-based indices).

    ``normals`` (V, 3) and ``uvs`` (V, 2), when given, are per vertex and share the vertex
    index in every ``f v/vt/vn`` triple.
    """
    fmt = f"%.{decimals}f"
    parts = [_rows(f"v {fmt} {fmt} {fmt}\n", vertices)]
    if uvs is not None:
        parts.append(_rows("vt %.6f %.6f\n", uvs))
    if normals is not None:
        parts.append(_rows("vn %.6f %.6f %.6f\n", normals))
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if normals is not None and uvs is not None:
        parts.append(_rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", np.repeat(f1, 3, axis=1)))
    else:
        parts.append(_rows("f %d %d %d\n", f1))
    return "".join(parts).encode("ascii")


def _rows(line_fmt: str, arr) -> str:
    """Format every row of ``arr`` with ``line_fmt`` (one C-level % over the whole array)."""
    a = np.asarray(arr)
    values = a.ravel().tolist()
    return (line_fmt * len(a)) % tuple(values)


def write_obj(path: str | Path, vertices, faces, normals=None, uvs=None) -> None:
    """Write an OBJ file atomically (see :func:`obj_bytes`)."""
    write_bytes_atomic(path, obj_bytes(vertices, faces, normals, uvs))
