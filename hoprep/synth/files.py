"""Byte-deterministic writers used by the synthetic benchmark (all atomic, via hoprep.io)."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import yaml

from hoprep.io import write_text_atomic
from hoprep.geometry import obj_bytes, write_obj

__all__ = ["obj_bytes", "write_obj", "pickle_bytes", "write_yaml", "sorted_dict"]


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
