"""Load the compiled kernels of the per-pair geometry before a worker's first pair; make
sure numba has somewhere to cache them.

numba compiles the toolkit's kernels once per machine and caches them; a new process still
loads them on first use, and the first load of all also sets numba's type registries up
(about half a second). A worker of ``build-sdf-samples`` would pay that inside its first
pair's timings; :func:`load_kernels` pays it at the worker's start instead
(``PairTask.warm_up``, called by :mod:`hoprep.runner`).

numba caches a kernel in ``NUMBA_CACHE_DIR`` when set, else in the ``__pycache__`` folder next
to its source, else in the user's cache (``~/.cache/numba``), and refuses to import the module
when none is writable ("cannot cache function ...: no locator available"): a service account
running an installed package with a read-only home. :func:`ensure_cache_dir`, run when
:mod:`hoprep.geometry` is imported (before any kernel is defined), then points numba at a
folder of the temporary directory, with one warning; the processes the run starts inherit it.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from hoprep.errors import HoprepError

__all__ = ["ensure_cache_dir", "load_kernels", "kernels_cached", "announce_compilation"]

log = logging.getLogger("hoprep.geometry")


def _writable(directory: Path) -> bool:
    """Whether a file can be created in ``directory`` (made if missing), as numba tests it."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=directory).close()
    except OSError:
        return False
    return True


def _user_cache() -> Path:
    """numba's user-wide cache folder (what its ``UserWideCacheLocator`` uses)."""
    from numba.misc.appdirs import AppDirs

    return Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)


def ensure_cache_dir() -> Path | None:
    """The folder numba will cache the kernels in when it is not numba's own choice: None
    when ``NUMBA_CACHE_DIR``, the package's ``__pycache__`` or the user's cache is writable;
    else ``<tmp>/hoprep-numba-cache-<uid>``, set as ``NUMBA_CACHE_DIR`` (inherited by the
    processes started afterwards) with one warning.

    Raises
    ------
    HoprepError
        No writable folder at all (then set ``NUMBA_CACHE_DIR`` to one).
    """
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen and _writable(Path(chosen)):
        return None
    in_tree = Path(__file__).resolve().parent / "__pycache__"
    if _writable(in_tree) or _writable(_user_cache()):
        return None
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    fallback = Path(tempfile.gettempdir()) / f"hoprep-numba-cache-{uid}"
    if not _writable(fallback):
        raise HoprepError(f"numba cannot cache the compiled kernels: {in_tree}, {_user_cache()} "
                          f"and {fallback} are not writable; set NUMBA_CACHE_DIR to a writable "
                          "folder")
    os.environ["NUMBA_CACHE_DIR"] = str(fallback)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba read the environment when it was imported
        config.CACHE_DIR = str(fallback)
    log.warning("%s", f"{fallback}: caching numba's compiled kernels here: {in_tree} and "
                      f"{_user_cache()} are not writable (set NUMBA_CACHE_DIR to choose)")
    return fallback

_TETRA_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def load_kernels() -> None:
    """Run each kernel of the per-pair geometry once on a tetrahedron: the plain-OBJ reader,
    bounds and face normals, surface sampling, the closest-triangle tree (build, turn, fit,
    carry, query), the exact closest points on given faces and the pseudo-normal sign's topology
    (corner angles, their sums, the sides of the closest features, the signed volume, the
    count of components, the patches between crossing faces), and the samples' split into
    the npz arrays. Nothing is returned or kept."""
    from hoprep.geometry import _arrays, _topology, meshio, sampling
    from hoprep.geometry._bvh import TriangleTree
    from hoprep.geometry._triangle import TriangleTable

    raw = np.frombuffer(_TETRA_OBJ, dtype=np.uint8)
    n_v, n_f, _ = meshio._plain_obj_layout(raw)
    verts, faces, _ = meshio._parse_plain_obj(raw, n_v, n_f)
    _arrays.face_normals(verts, faces)
    _arrays.bounds(verts)
    sampling.sample_surface(verts, faces, 4, np.random.default_rng(0))
    TriangleTree(verts, faces).moved(verts, np.eye(3)).closest_faces(verts)
    TriangleTree.mapped(TriangleTree(verts, faces).shape, verts, np.eye(3), np.zeros(3))
    TriangleTable(verts, faces).closest(np.ascontiguousarray(verts.T), np.zeros(len(verts), np.int64))
    twins = _topology.edge_twins(faces)
    normals = _topology.pseudo_normals(verts, faces, twins)
    _topology.feature_side(np.zeros((3, 1)), np.zeros(1, np.int64), np.zeros(1, np.int8), *normals,
                           faces, 1.0)
    _topology.signed_volume(verts, faces)
    _topology.count_components(faces, len(verts))
    _topology._patches(np.zeros(len(faces), bool), twins, np.ones(len(faces)))
    from hoprep.store import split_samples   # the samples' split into the npz arrays
    split_samples(verts, np.ones(len(verts)), np.ones(len(verts)), np.zeros((len(verts), 4), np.int64),
                  np.zeros((len(verts), 4), np.int32))


#: What the first run on a new installation costs, said when it starts (measured: the first
#: pair of ``build-sdf-samples`` 14 s, the first sample of ``hoeval score`` 29 s on the 2-core
#: development machine, against well under a second once the kernels are cached).
COMPILE_NOTICE = ("compiling the toolkit's numba kernels: once per installation, about 15-30 s "
                  "on 2 cores, then cached (the first item takes that long)")


def _cache_folders() -> list[Path]:
    """Where numba may have cached the toolkit's kernels (:func:`ensure_cache_dir`)."""
    here = Path(__file__).resolve().parent
    folders = [here / "__pycache__"]
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen:
        folders.append(Path(chosen))
    try:
        folders.append(_user_cache())
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    return folders


def kernels_cached() -> bool:
    """Whether numba's cache holds the geometry kernels (an index file of the closest-triangle
    tree's, the last kernel :func:`load_kernels` compiles), in any folder it may use."""
    for folder in _cache_folders():
        if folder.is_dir() and next(folder.rglob("_bvh.*.nbi"), None) is not None:
            return True
    return False


def announce_compilation() -> bool:
    """Log :data:`COMPILE_NOTICE` once (a warning, so the console shows it) when the kernels
    are not cached yet; returns whether it did."""
    if kernels_cached():
        return False
    log.warning("%s", COMPILE_NOTICE)
    return True
