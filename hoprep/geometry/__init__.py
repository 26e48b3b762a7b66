"""Geometry core shared by ``hoprep``, ``hoeval`` and ``hogsdf``: the public surface.

Everything another package needs from the geometry is importable from here by name
(``from hoprep.geometry import MeshDistance, read_mesh``); the names listed in ``__all__``
are the supported API, and modules whose name starts with an underscore (``_arrays``,
``_triangle``, ``_topology``, ``_kdtree``, ``_bvh``) are implementation details that only this package
imports. A name is loaded on first use (PEP 562), so importing this package loads no
compiled library: ``hoprep.geometry.checks`` (pymeshlab, Embree) is only loaded by code
that uses a mesh check.

Modules:

- :mod:`hoprep.geometry.meshio`: :func:`read_mesh`, :func:`read_obj` (one reader for every
  OBJ and PLY file of the toolkit), :func:`obj_bytes`,
  :func:`write_obj`, :func:`check_arrays` (the checks every reader applies).
- :mod:`hoprep.geometry.raycast`: :class:`RayScene`, first hits against one or several meshes
  (Embree, float32 inside, float64 ray parameter out).
- :mod:`hoprep.geometry.sdf`: :func:`signed_distance`, :class:`MeshDistance`,
  :func:`winding_number`, :func:`contains`, :class:`FastWindingNumber` (exact distances,
  NEGATIVE INSIDE; the winding-number hierarchy built once per mesh).
- :mod:`hoprep.geometry.inside`: :class:`InsideTest`, :func:`is_closed` (exact winding
  number on closed meshes, the cached fast winding number on open ones).
- :mod:`hoprep.geometry.nn`: :class:`PointTree`, :func:`one_thread` (exact nearest
  neighbours, a k-d tree queried block by block).
- :mod:`hoprep.geometry.sampling`: :func:`sample_surface`, :func:`sdf_sample_points`.
- :mod:`hoprep.geometry.normalize`: :func:`normalization`, :func:`apply`, :func:`invert`.
- :mod:`hoprep.geometry.checks`: :func:`check_mesh`, :func:`clean_mesh`,
  :func:`double_sided_test`.
- array helpers: :func:`as_points`, :func:`as_mesh`, :func:`bounds`, :func:`face_normals`,
  and :class:`TriangleTable` (exact closest points on given triangles).
- :class:`TriangleTree`, :class:`TreeShape` (module ``_bvh``): exact float64 closest
  triangles, a hierarchy that moved copies of a mesh reuse.
- :mod:`hoprep.geometry.warm`: :func:`load_kernels` (a worker's compiled kernels loaded
  before its first pair); :func:`~hoprep.geometry.warm.ensure_cache_dir` (run at import: a
  writable cache folder for numba, with one warning when it is not numba's own).
- :mod:`hoprep.geometry.double_sided`: :func:`staged_double_sided_test` (closed meshes: a
  coarse pass decides where it cannot change the decision).
- :mod:`hoprep.geometry.similarity`: :func:`model_frame` (an object in its own rest frame,
  normalised on its own).
- :mod:`hoprep.geometry.repair`: :class:`RepairOptions`, :func:`orient`, :func:`build_solid`,
  :class:`SolidProxy` (object models that are not solids: re-oriented components, or a
  stated solid with its exact field).

Units are metres unless a function says it works in normalised units. docs/geometry.md
states the conventions and the measured reasons behind each method choice.
"""

from __future__ import annotations

import importlib

from hoprep.geometry.warm import ensure_cache_dir

ensure_cache_dir()  # before any kernel is defined (numba refuses a module it cannot cache)

# public name -> the module that defines it
_WHERE = {
    **dict.fromkeys(["as_mesh", "as_points", "bounds", "face_normals"], "_arrays"),
    "TriangleTable": "_triangle",
    **dict.fromkeys(["TreeShape", "TriangleTree"], "_bvh"),
    "load_kernels": "warm",
    **dict.fromkeys(["check_arrays", "obj_bytes", "read_mesh", "read_obj", "write_obj"],
                   "meshio"),
    **dict.fromkeys(["RayHits", "RayScene"], "raycast"),
    **dict.fromkeys(["HYBRID", "PSEUDONORMAL", "WINDING_NUMBER",
                     "MeshDistance", "SignedDistance", "contains", "signed_distance",
                     "winding_number"], "sdf"),
    **dict.fromkeys(["InsideTest", "is_closed"], "inside"),
    **dict.fromkeys(["PointTree", "one_thread"], "nn"),
    **dict.fromkeys(["sample_surface", "sdf_sample_points"], "sampling"),
    **dict.fromkeys(["normalization"], "normalize"),
    **dict.fromkeys(["DoubleSidedReport", "MeshReport", "check_mesh", "clean_mesh",
                     "double_sided_test", "view_counts"], "checks"),
    **dict.fromkeys(["REPAIR_METHODS", "RepairOptions", "RepairRecord", "SolidProxy",
                     "build_solid", "orient"], "repair"),
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
