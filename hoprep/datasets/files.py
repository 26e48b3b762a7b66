"""Reading the files of a dataset sample, each failure an :class:`InputError` naming the file.

The adapters never open a file directly: they call these loaders, so that a missing file, a
truncated pickle or npz, an unreadable image or a broken mesh always produces the same kind
of one-line message (``<path>: <problem>``) and the batch can skip the sample.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from hoprep.errors import InputError
from hoprep.io import file_problem, require_file
from hoprep.safe_pickle import restricted_load


def list_files(directory: str | Path, suffix: str) -> tuple[list[str], dict[str, str]]:
    """The names ``directory/*SUFFIX``, hidden ones left out: ``(stems of the files, sorted;
    {stem: "<path>: <problem>"} for the names that are not a file)``.

    Names starting with a dot are not samples: macOS leaves ``._NAME`` AppleDouble files next
    to every file copied from it, editors and sync tools leave others. Every other name is a
    sample, so one that is not a file (a link to a share that is not mounted, a link loop, a
    directory) is reported with :func:`file_problem`'s reason, never dropped in silence.
    """
    stems, problems = [], {}
    for p in Path(directory).glob(f"*{suffix}"):
        if p.name.startswith("."):
            continue
        problem = file_problem(p)
        if problem is None:
            stems.append(p.stem)
        else:
            problems[p.stem] = f"{p}: {problem}"
    return sorted(stems), dict(sorted(problems.items()))


def screen_ids(ids: Iterable[str], source: str | Path,
               index_of: Callable[[str], int | None] = lambda _: None) -> tuple[list[str], dict[str, str]]:
    """Split listed ids into usable ones and refusals ``{id: "<source>: <problem>"}``.

    Refused, one by one: an id that cannot name a file (a path separator, ``..``, a leading
    dot), and every id of a group that gives the same integer index (``23`` and ``00000023``:
    the COCO annotations would hold image id 23 twice). ``source`` is the file or directory
    the ids were listed from; the usable ids keep their order (and repeats).
    """
    from hoprep.runner import id_problem

    ids = list(ids)
    refused = {i: f"{source}: {p}" for i in ids if (p := id_problem(i)) is not None}
    by_index: dict[int, list[str]] = {}
    for i in dict.fromkeys(ids):  # an id listed twice is the same sample, not a collision
        if i not in refused and (k := index_of(i)) is not None:
            by_index.setdefault(k, []).append(i)
    for k, group in by_index.items():
        if len(group) > 1:
            for i in group:
                refused[i] = (f"{source}: ids {', '.join(map(repr, group))} all give the "
                              f"integer index {k} (image ids must be distinct)")
    return [i for i in ids if i not in refused], refused


def load_pickle_dict(path: str | Path) -> dict:
    """Unpickle a data dict with :func:`hoprep.safe_pickle.restricted_load` (never runs code)."""
    data = restricted_load(require_file(path))
    if not isinstance(data, dict):
        raise InputError(path, f"expected a pickled dict, got {type(data).__name__}")
    return data


def load_npz(path: str | Path, keys: Iterable[str]) -> dict[str, np.ndarray]:
    """Read ``keys`` of an ``.npz`` file fully into memory (no pickled objects allowed).

    Raises
    ------
    InputError
        When the file is missing, truncated or corrupt, or lacks one of ``keys``.
    """
    path = require_file(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in keys if k not in npz.files]
            if missing:
                raise InputError(path, f"missing array(s) {', '.join(missing)}")
            return {k: np.array(npz[k]) for k in keys}
    except InputError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as exc:
        raise InputError(path, f"not a readable npz file ({type(exc).__name__}: {exc})") from exc


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping with ``yaml.safe_load`` (plain data only)."""
    import yaml

    path = require_file(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a readable YAML file ({type(exc).__name__})") from exc
    if not isinstance(data, dict):
        raise InputError(path, f"expected a YAML mapping, got {type(data).__name__}")
    return data


def get_array(data: dict, key: str, shape: tuple, path: str | Path, dtype=np.float64) -> np.ndarray:
    """``data[key]`` as an array of ``shape`` (-1 = any length) with finite values."""
    if key not in data:
        raise InputError(path, f"missing key {key!r}")
    try:
        arr = np.asarray(data[key], dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"{key!r} is not numeric ({exc})") from exc
    if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape)):
        want = "x".join("N" if s == -1 else str(s) for s in shape)
        raise InputError(path, f"{key!r} has shape {arr.shape}, expected ({want})")
    if not np.isfinite(arr).all():
        raise InputError(path, f"{key!r} contains NaN or infinite values")
    return arr


def units_problem(record, max_extent_m: float) -> str | None:
    """Why ``record``'s meshes are not in metres (a mesh wider than ``max_extent_m``), or None.

    The check ``build-sdf-samples`` applies to every pair (``hoprep.pipeline.checking``), for
    the writers that do not run the full mesh check (``export-gt``); the message is
    :func:`units_error`'s.
    """
    for mesh, verts in (("hand", record.hand_verts), ("obj", record.obj_verts)):
        extent = float(np.ptp(np.asarray(verts, dtype=np.float64), axis=0).max()) if len(verts) else 0.0
        if extent > max_extent_m:
            return str(units_error(record, mesh, extent))
    return None


def units_error(record, mesh: str, extent_m: float) -> InputError:
    """The error of ``record``'s ``mesh`` (``"hand"`` or ``"obj"``) found ``extent_m`` wide:
    it names the object's mesh file when the record tells it (``extra["obj_path"]``), else
    the pair's id."""
    path = record.extra.get("obj_path") if mesh == "obj" else None
    what = f"the object mesh of {record.id}" if path else f"{record.id}: {mesh} mesh"
    return InputError(path, f"{what} is {extent_m:.1f} m wide: wrong units? (millimetres "
                            "instead of metres; meshes must be in metres)")


def check_image(path: str | Path) -> tuple[int, int]:
    """Decode an image to check that it is readable; return its ``(height, width)`` in pixels.

    Raises
    ------
    InputError
        Missing file, undecodable data, or a JPEG without its end-of-image marker (cv2
        decodes a truncated JPEG into a partly grey image with only a warning).
    """
    import cv2

    path = require_file(path)
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(path, "not a readable image")
    if data[:2].tobytes() == b"\xff\xd8" and b"\xff\xd9" not in data[-64:].tobytes():
        raise InputError(path, "truncated JPEG (no end-of-image marker)")
    return int(img.shape[0]), int(img.shape[1])


def as_str(value: Any) -> str:
    """A pickled string field (``str`` or ``bytes`` from Python-2 pickles) as ``str``."""
    return value.decode("latin1") if isinstance(value, bytes) else str(value)
