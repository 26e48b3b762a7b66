"""Load the compiled kernels of the per-pair geometry before a worker's first pair.

numba compiles the toolkit's kernels once per machine and caches them; a new process still
loads them on first use, and the first load of all also sets numba's type registries up
(about half a second). A worker of ``build-sdf-samples`` would pay that inside its first
pair's timings; :func:`load_kernels` pays it at the worker's start instead
(``PairTask.warm_up``, called by :mod:`hoprep.runner`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["load_kernels"]

_TETRA_OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def load_kernels() -> None:
    """Run each kernel of the per-pair geometry once on a tetrahedron: the plain-OBJ reader,
    bounds and face normals, surface sampling and the closest-triangle tree (build, turn, fit,
    query). Nothing is returned or kept."""
    from hoprep.geometry import _arrays, meshio, sampling
    from hoprep.geometry._bvh import TriangleTree

    raw = np.frombuffer(_TETRA_OBJ, dtype=np.uint8)
    n_v, n_f, _ = meshio._plain_obj_layout(raw)
    verts, faces, _ = meshio._parse_plain_obj(raw, n_v, n_f)
    _arrays.face_normals(verts, faces)
    _arrays.bounds(verts)
    sampling.sample_surface(verts, faces, 4, np.random.default_rng(0))
    TriangleTree(verts, faces).moved(verts, np.eye(3)).closest_faces(verts)
