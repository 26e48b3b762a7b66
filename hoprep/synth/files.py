"""Byte-deterministic writers used by the synthetic benchmark (all atomic, via hoprep.io)."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hoprep.io import write_bytes_atomic, write_text_atomic

__all__ = ["obj_bytes", "write_obj", "pickle_bytes", "write_yaml", "sorted_dict"]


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


def sorted_dict(obj: Any) -> Any:
    """``obj`` with every dict (recursively) rebuilt in sorted key order."""
    if isinstance(obj, dict):
        return {k: sorted_dict(obj[k]) for k in sorted(obj)}
    if isinstance(obj, list):
        return [sorted_dict(v) for v in obj]
    return obj


def pickle_bytes(obj: dict) -> bytes:
    """Pickle of a dict with sorted keys, protocol 2 (what ObMan's Python 2 pickles use)."""
    return pickle.dumps(sorted_dict(obj), protocol=2)


def write_yaml(path: str | Path, obj: dict) -> None:
    """Write plain data (dicts, lists, str, int, float) as YAML, keys sorted."""
    write_text_atomic(path, yaml.safe_dump(obj, sort_keys=True, default_flow_style=None))
