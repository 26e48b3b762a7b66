"""Triangle indices of fcpw's closest-point results as a numpy array, without a Python loop.

fcpw 1.2's Python binding returns a list of ``interaction_3D`` objects and has no array
output; reading ``primitive_index`` one object at a time costs about 4.5 ms per 40,000
results, about 10% of the whole signed-distance stage on a 1k-face mesh
(docs/benchmarks.md). The list is a C++ vector of fixed-size records behind a nanobind
object, so :func:`primitive_indices` reads the indices from that memory, at offsets found
once per process by writing known values through the binding (:func:`_probe_layout`) and
checked on a real query; every read also checks the vector's size and the index range.
Outside CPython, or when anything disagrees, it takes the attribute path (same values,
tested in tests/test_geometry_sdf.py). An array output in the binding would make this
module unnecessary.
"""

from __future__ import annotations

import ctypes
import operator
import sys

import fcpw
import numpy as np

__all__ = ["primitive_indices"]

_PRIMITIVE = operator.attrgetter("primitive_index")


def primitive_indices(hits, n: int, n_faces: int) -> np.ndarray:
    """(n,) int64 ``primitive_index`` of fcpw's ``n`` query results.

    The binding offers no array output, and reading the attribute of each result costs
    ~4.5 ms per 40,000 (a Python object each). The results are a C++ vector of fixed-size
    records, so the indices are read from its memory, where :func:`_hit_layout` found and
    checked them; any doubt (no layout, a size or an index out of place) takes the
    attribute path. Same values either way (tested).
    """
    layout = _hit_layout()
    face = None if layout is None else _read_indices(hits, n, layout)
    if face is not None and face.min() >= 0 and face.max() < n_faces:
        return face
    return np.fromiter(map(_PRIMITIVE, hits), np.int64, n)


def _read_indices(hits, n: int, layout: tuple[int, int, int]) -> np.ndarray | None:
    """The int32 field at ``layout`` of the ``n`` records of a result list (None: sizes
    disagree, nothing is read)."""
    vector_at, stride, index_at = layout
    begin, end = (ctypes.c_size_t * 2).from_address(id(hits) + vector_at)
    if n == 0 or end - begin != n * stride:
        return None
    raw = np.frombuffer((ctypes.c_char * (n * stride)).from_address(begin), np.int32)
    return raw[index_at // 4::stride // 4].astype(np.int64)


_LAYOUT: list = []  # [] not probed yet, [None] unusable, [(vector_at, stride, index_at)]


def _hit_layout() -> tuple[int, int, int] | None:
    """Where fcpw's result list keeps its records: ``(vector_at, stride, index_at)``.

    Probed once, on lists of 3 and 5 results whose ``primitive_index`` was set through the
    binding: ``vector_at``, the offset in the Python object of the vector's (begin, end)
    pointers, must span a whole number of same-size records (``stride`` bytes) in both
    lists before anything is read there; ``index_at``, the byte offset in a record, must
    read back every value set. Then checked on a real query against the attributes.
    """
    if not _LAYOUT:
        _LAYOUT.append(_probe_layout() if sys.implementation.name == "cpython" else None)
    return _LAYOUT[0]  # (id() is an address only in CPython)


def _probe_layout() -> tuple[int, int, int] | None:
    marks = {n: 0x5EED0000 + 16 * n + np.arange(n) for n in (3, 5)}
    probes = {n: fcpw.interaction_3D_list() for n in marks}
    for n, values in marks.items():
        for value in values:
            hit = fcpw.interaction_3D()
            hit.primitive_index = int(value)
            probes[n].append(hit)
    for vector_at in range(8, type(probes[3]).__basicsize__ - 15, 8):
        begin, end = (ctypes.c_size_t * 2).from_address(id(probes[3]) + vector_at)
        stride = (end - begin) // 3
        if not (8 <= stride <= 512 and stride % 4 == 0 and all(
                _read_indices(probes[n], n, (vector_at, stride, 0)) is not None
                for n in marks)):
            continue
        for index_at in range(0, stride, 4):
            layout = (vector_at, stride, index_at)
            if all(np.array_equal(_read_indices(probes[n], n, layout), marks[n])
                   for n in marks):
                return layout if _reads_a_query(layout) else None
        return None
    return None


def _reads_a_query(layout: tuple[int, int, int]) -> bool:
    """Whether ``layout`` gives the attributes' values on a real fcpw query."""
    scene = fcpw.scene_3D()
    scene.set_object_count(1)
    corners = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]], np.float32)
    scene.set_object_vertices(np.asfortranarray(corners), 0)  # a tetrahedron
    scene.set_object_triangles(np.asfortranarray([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
                                                 dtype=np.int32), 0)
    scene.build(fcpw.aggregate_type.bvh_surface_area, True)
    query = np.asfortranarray(np.random.default_rng(0).normal(size=(64, 3)), np.float32)
    hits = fcpw.interaction_3D_list()
    scene.find_closest_points(query, np.full(64, np.inf, np.float32), hits)
    return np.array_equal(_read_indices(hits, 64, layout),
                          np.fromiter(map(_PRIMITIVE, hits), np.int64, 64))
