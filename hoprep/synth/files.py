"""Byte-deterministic writers used by the synthetic benchmark (all atomic, via hoprep.io)."""

from __future__ import annotations

import io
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
    buf = io.BytesIO()
    fmt = f"%.{decimals}f"
    np.savetxt(buf, np.asarray(vertices, dtype=np.float64), fmt=f"v {fmt} {fmt} {fmt}")
    if uvs is not None:
        np.savetxt(buf, np.asarray(uvs, dtype=np.float64), fmt="vt %.6f %.6f")
    if normals is not None:
        np.savetxt(buf, np.asarray(normals, dtype=np.float64), fmt="vn %.6f %.6f %.6f")
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if normals is not None and uvs is not None:
        rep = np.repeat(f1, 3, axis=1)
        np.savetxt(buf, rep, fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
    else:
        np.savetxt(buf, f1, fmt="f %d %d %d")
    return buf.getvalue()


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
