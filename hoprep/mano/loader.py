"""Loading MANO model pickles (official or stand-in) without chumpy, and finding the MANO root."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse

from hoprep.errors import InputError
from hoprep.mano import standin, standin_mesh
from hoprep.mano.topology import closed_faces
from hoprep.safe_pickle import ChumpyStub, restricted_load

SIDES = ("right", "left")
N_VERTS, N_JOINTS = 778, 16
# Fingertip vertices (thumb, index, middle, ring, little), as manopth's layer uses them.
TIP_VERTEX_IDS = {"right": (745, 317, 444, 556, 673), "left": (745, 317, 445, 556, 673)}


@dataclass(frozen=True)
class ManoModel:
    """A MANO hand model as plain read-only arrays (metres).

    Attributes
    ----------
    side : str
        ``"right"`` or ``"left"``.
    path : Path
        The pickle it was read from.
    v_template : (778, 3) float64
    faces : (1538, 3) int64
    faces_closed : (1552, 3) int64
        ``faces`` plus 14 faces closing the wrist opening without a new vertex.
    J_regressor : (16, 778) float64 dense
    weights : (778, 16) float64
    posedirs : (778, 3, 135) float64
    shapedirs : (778, 3, n_betas) float64 (10 in MANO)
    parents : (16,) int64
        Parent joint of each joint, -1 for the root.
    hands_components : (45, 45) float64, rows are components
    hands_mean : (45,) float64
    hands_coeffs : (n, 45) float64
    tip_vertex_ids : (5,) int64
        Fingertip vertices, thumb, index, middle, ring, little.
    """

    side: str
    path: Path
    v_template: np.ndarray
    faces: np.ndarray
    faces_closed: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    posedirs: np.ndarray
    shapedirs: np.ndarray
    parents: np.ndarray
    hands_components: np.ndarray
    hands_mean: np.ndarray
    hands_coeffs: np.ndarray
    tip_vertex_ids: np.ndarray


def _chumpy_to_array(obj, path: Path, key: str) -> np.ndarray:
    """Rebuild the array a chumpy object stands for (``Ch`` and ``reordering.Select`` only)."""
    if isinstance(obj, np.ndarray):
        return obj
    if isinstance(obj, ChumpyStub):
        state = obj.state
        if "x" in state:
            return _chumpy_to_array(state["x"], path, key)
        if {"a", "idxs"} <= set(state):
            # chumpy's Select.compute_r: a.r.ravel()[idxs].reshape(preferred_shape)
            flat = np.asarray(_chumpy_to_array(state["a"], path, key)).ravel()
            try:
                picked = flat[np.asarray(state["idxs"], dtype=np.int64)]
                shape = state.get("preferred_shape")
                return picked.reshape(shape) if shape is not None else picked
            except (IndexError, TypeError, ValueError) as exc:
                raise InputError(path, f"key {key!r}: inconsistent chumpy Select ({exc})") from exc
        raise InputError(path, f"key {key!r}: cannot rebuild chumpy object {obj.chumpy_name}")
    try:
        return np.asarray(obj, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"key {key!r}: expected an array, got {type(obj).__name__}") from exc


def _regressor_array(obj, path: Path) -> np.ndarray:
    if not scipy.sparse.issparse(obj):
        return _chumpy_to_array(obj, path, "J_regressor")
    try:
        # Rebuild from the raw arrays: pickles from old scipy versions carry only those.
        fmt = type(obj).__name__[:3]
        if fmt in ("csc", "csr") and hasattr(obj, "_shape"):
            cls = scipy.sparse.csc_matrix if fmt == "csc" else scipy.sparse.csr_matrix
            obj = cls((np.asarray(obj.data), np.asarray(obj.indices), np.asarray(obj.indptr)),
                      shape=tuple(obj._shape))
        return np.asarray(obj.toarray(), dtype=np.float64)
    except (AttributeError, TypeError, ValueError) as exc:
        raise InputError(path, f"key 'J_regressor': unreadable sparse matrix ({exc})") from exc


def _checked(data: dict, key: str, shape: tuple, path: Path, dtype=np.float64) -> np.ndarray:
    if key not in data:
        raise InputError(path, f"not a MANO model: key {key!r} is missing")
    value = _regressor_array(data[key], path) if key == "J_regressor" else \
        _chumpy_to_array(data[key], path, key)
    try:
        value = np.array(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(path, f"key {key!r} is not a numeric array ({exc})") from exc
    if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
        want = "x".join("n" if s is None else str(s) for s in shape)
        raise InputError(path, f"key {key!r} has shape {value.shape}, expected ({want})")
    if not np.isfinite(value).all():  # else every hand of the model fails, far from the cause
        raise InputError(path, f"key {key!r} holds {int((~np.isfinite(value)).sum())} NaN or "
                               "infinite values (a MANO model's arrays are finite)")
    value.setflags(write=False)
    return value


def _model_from_dict(data, path: Path, side: str) -> ManoModel:
    if not isinstance(data, dict):
        raise InputError(path, f"not a MANO model: the pickle holds a {type(data).__name__}")
    faces = _checked(data, "f", (None, 3), path, np.int64)
    if faces.size == 0 or faces.min() < 0 or faces.max() >= N_VERTS:
        raise InputError(path, "key 'f' is empty or refers to vertices outside 0..777")
    kintree = _checked(data, "kintree_table", (2, N_JOINTS), path, np.int64)
    parents = np.where(kintree[0] >= N_JOINTS, -1, kintree[0])
    if parents[0] != -1 or any(not 0 <= parents[j] < j for j in range(1, N_JOINTS)):
        raise InputError(path, f"key 'kintree_table': parents {parents.tolist()} are not a tree "
                               "rooted at joint 0 with each parent before its child")
    v_template = _checked(data, "v_template", (N_VERTS, 3), path)
    try:
        closed = closed_faces(faces, v_template)
    except ValueError as exc:
        raise InputError(path, f"key 'f': {exc}") from exc
    closed.setflags(write=False)
    parents.setflags(write=False)
    tips = np.asarray(TIP_VERTEX_IDS[side], dtype=np.int64)
    tips.setflags(write=False)
    return ManoModel(
        side=side, path=path, v_template=v_template,
        faces=faces, faces_closed=closed,
        J_regressor=_checked(data, "J_regressor", (N_JOINTS, N_VERTS), path),
        weights=_checked(data, "weights", (N_VERTS, N_JOINTS), path),
        posedirs=_checked(data, "posedirs", (N_VERTS, 3, 9 * (N_JOINTS - 1)), path),
        shapedirs=_checked(data, "shapedirs", (N_VERTS, 3, None), path), parents=parents,
        hands_components=_checked(data, "hands_components", (45, 45), path),
        hands_mean=_checked(data, "hands_mean", (45,), path),
        hands_coeffs=_checked(data, "hands_coeffs", (None, 45), path), tip_vertex_ids=tips)


_CACHE: dict = {}


def load_mano(root: str | os.PathLike, side: str = "right") -> ManoModel:
    """Read ``MANO_RIGHT.pkl`` or ``MANO_LEFT.pkl`` (official or stand-in) with no chumpy.

    Parameters
    ----------
    root : str or path-like
        A MANO root directory (see :func:`resolve_mano_root`) or the ``.pkl`` file itself.
    side : {"right", "left"}

    Returns
    -------
    ManoModel
        Read-only arrays; the same object is returned again while the file is unchanged.

    Raises
    ------
    InputError
        The file is missing, not a pickle, not a MANO model (a key missing, of the wrong
        shape, or holding NaN or infinite values), or refers to unsafe globals.
    """
    if side not in SIDES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    path = Path(root)
    if path.is_dir() or not path.suffix:
        path = path / f"MANO_{side.upper()}.pkl"
    if not path.is_file():
        raise InputError(path, f"MANO {side} hand model not found")
    stat = path.stat()
    key = (str(path.resolve()), side, stat.st_ino, stat.st_mtime_ns, stat.st_size)
    if key not in _CACHE:
        if len(_CACHE) >= 8:  # models are 4 MB each: keep only the latest few
            del _CACHE[next(iter(_CACHE))]
        _CACHE[key] = _model_from_dict(restricted_load(path), path, side)
    return _CACHE[key]


def standin_cache_dir() -> Path:
    """Where the stand-in model lives: ``$HOPREP_CACHE`` (default ``~/.cache/hoprep``) /
    ``mano_standin/v<generator version>-<hash of the generator's source>``.

    The hash makes any edit of the generator regenerate the files, even without a version bump.
    """
    cache = os.environ.get("HOPREP_CACHE") or Path.home() / ".cache" / "hoprep"
    digest = hashlib.sha256()
    for module in (standin, standin_mesh):
        digest.update(Path(module.__file__).read_bytes())
    return Path(cache) / "mano_standin" / f"v{standin.STANDIN_VERSION}-{digest.hexdigest()[:12]}"


def _ensure_standin(target: Path) -> Path:
    """Generate the stand-in into ``target`` unless present; safe when processes race.

    Both files are written into a private temporary directory that is then renamed onto
    ``target`` in one step: a reader sees either no directory or a complete one.
    """
    if all((target / f"MANO_{s.upper()}.pkl").is_file() for s in SIDES):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        standin.write_standin(tmp)
        try:
            os.rename(tmp, target)
        except OSError:
            # Another process won the race (or an incomplete directory is in the way).
            if not all((target / f"MANO_{s.upper()}.pkl").is_file() for s in SIDES):
                shutil.rmtree(target, ignore_errors=True)
                os.rename(tmp, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def resolve_mano_root(path: str | os.PathLike | None) -> Path:
    """The directory holding ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``.

    Parameters
    ----------
    path : str, path-like or None
        A directory with the official model files (``--mano-root``); the ``models/``
        sub-directory of the official download is accepted too. ``None``: the license-free
        stand-in, generated into :func:`standin_cache_dir` on first use.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        ``path`` is not a directory holding at least one of the two model files.
    """
    if path is None:
        return _ensure_standin(standin_cache_dir())
    root = Path(path)
    names = [f"MANO_{s.upper()}.pkl" for s in SIDES]
    if root.is_file():
        raise InputError(root, "--mano-root must be the directory holding MANO_RIGHT.pkl / "
                               "MANO_LEFT.pkl, not a file")
    if not root.is_dir():
        raise InputError(root, "MANO root directory not found")
    for candidate in (root, root / "models"):
        if any((candidate / n).is_file() for n in names):
            return candidate
    raise InputError(root, "MANO root holds neither MANO_RIGHT.pkl nor MANO_LEFT.pkl")


def mano_model(mano_root: str | os.PathLike | None = None, side: str = "right") -> ManoModel:
    """The MANO model of ``side`` for a ``--mano-root`` value (None: the license-free stand-in).

    The one way from a MANO root to a model: :func:`resolve_mano_root` then :func:`load_mano`,
    whose cache (keyed by the file's path and stamp) is the only MANO cache.
    """
    return load_mano(resolve_mano_root(mano_root), side=side)
