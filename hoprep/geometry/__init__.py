"""Geometry core shared by ``hoprep``, ``hoeval`` and ``hogsdf``: the public surface.

Everything another package needs from the geometry is importable from here by name
(``from hoprep.geometry import MeshDistance, read_mesh``), and other packages import it from
here only, never from a module of the package. The one list of those names is the block of
imports under ``if TYPE_CHECKING:`` below: tools (type checkers, editors) read it as plain
imports, ``__all__`` is its names, and at run time each name is loaded from its module on
first use (PEP 562), so importing this package loads no compiled library (importing every
module costs about 4 s on 2 cores: pymeshlab, Embree, libigl, fcpw and numba's kernels) and
``hoprep.geometry.checks`` is loaded only by code that uses a mesh check. Modules whose name
starts with an underscore (``_arrays``, ``_triangle``, ``_topology``, ``_kdtree``, ``_bvh``)
are implementation details.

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
- :mod:`hoprep.geometry.normalize`: :func:`normalization`, ``apply_normalization`` and
  ``invert_normalization`` (its ``apply`` and ``invert``).
- :mod:`hoprep.geometry.proximity`: :func:`farthest_surface_distance`,
  :func:`weighted_surface_distance` (the penetration depth's exact largest distance).
- :mod:`hoprep.geometry.repair`: the object repair (:class:`RepairOptions`, :func:`orient`,
  :func:`build_solid`).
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

import ast
import importlib
from pathlib import Path
from typing import TYPE_CHECKING

from hoprep.geometry.warm import ensure_cache_dir

ensure_cache_dir()  # before any kernel is defined (numba refuses a module it cannot cache)

if TYPE_CHECKING:  # the public names: read by tools, and by _public_names() at run time
    from hoprep.geometry._arrays import (as_mesh, as_points, bounds, face_normals, in_box,
                                         largest_side, morton_order)
    from hoprep.geometry._bvh import TreeShape, TriangleTree
    from hoprep.geometry._triangle import TriangleTable
    from hoprep.geometry.checks import (DoubleSidedReport, MeshReport, check_mesh, clean_mesh,
                                        double_sided_test, view_counts)
    from hoprep.geometry.double_sided import staged_double_sided_test
    from hoprep.geometry.inside import InsideTest, is_closed
    from hoprep.geometry.meshio import check_arrays, obj_bytes, read_mesh, read_obj, write_obj
    from hoprep.geometry.nn import PointTree, one_thread
    from hoprep.geometry.normalize import apply as apply_normalization
    from hoprep.geometry.normalize import invert as invert_normalization
    from hoprep.geometry.normalize import normalization
    from hoprep.geometry.proximity import farthest_surface_distance, weighted_surface_distance
    from hoprep.geometry.raycast import RayHits, RayScene
    from hoprep.geometry.repair import (ORIENT, REPAIR_METHODS, SOLID, RepairOptions,
                                        RepairRecord, SolidProxy, build_solid, orient)
    from hoprep.geometry.sampling import near_surface_count, sample_surface, sdf_sample_points
    from hoprep.geometry.sdf import (CAPPED, HYBRID, PSEUDONORMAL, WINDING_NUMBER, FastWindingNumber,
                                     MeshDistance, SignedDistance, Welding, contains,
                                     signed_distance, winding_number)
    from hoprep.geometry.similarity import model_frame, model_frame_map
    from hoprep.geometry.warm import announce_compilation, load_kernels


def _public_names() -> dict[str, tuple[str, str]]:
    """``{public name: (module, name in the module)}``, read from the ``TYPE_CHECKING`` block."""
    tree = ast.parse(Path(__file__).read_text(encoding="utf-8"))
    block = next(node for node in tree.body if isinstance(node, ast.If)
                 and getattr(node.test, "id", None) == "TYPE_CHECKING")
    return {alias.asname or alias.name: (node.module, alias.name)
            for node in block.body if isinstance(node, ast.ImportFrom) for alias in node.names}


_WHERE = _public_names()
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(where[0]), where[1])
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
