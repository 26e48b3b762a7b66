"""Per-object work of ``build-sdf-samples``, done once per distinct object model.

ObMan shows each of its ~2,700 object models in ~50 pairs, DexYCB each of its 21 YCB models
in thousands. What depends only on the model is computed once and kept:

* the cleaning of :func:`hoprep.geometry.checks.clean_mesh` (which vertices and faces stay,
  which faces are flipped, the report that becomes the pair's warnings), run on the first
  pair that shows the model; later pairs keep the same rows of *their own* camera-frame
  vertices, so their normalisation and sample points are exactly the per-pair path's;
* the double-sided-triangle test, run on the cleaned model in its own frame
  (:func:`hoprep.geometry.similarity.model_frame`: the pose taken out, the model centred
  and scaled into the unit ball) from the fixed view
  directions, so that the decision does not depend on the pair (docs/geometry.md has its
  agreement with the per-pair test);
* the faces whose distance sign needs the winding number (pymeshlab's self-intersection
  search, most of a :class:`~hoprep.geometry.sdf.MeshDistance` build). Each pair still
  builds its distance structure on its own normalised vertices with these faces given, so
  its signs are the per-pair path's. (A structure reused across pairs, with the points
  mapped into the model frame, would not be: one model's model-frame vertices differ
  between ObMan pairs by ~3e-8, ObMan's affine being float32, enough to change the sign of
  a point that close to the surface.)
* in memory only (per worker): the welding and edge twins of the model's last pair, reused
  by the next one when they weld its vertices exactly (:class:`~hoprep.geometry.sdf.Welding`),
  and the model's winding-number hierarchy in the model frame, which gives the
  winding-number sign at the pair's points mapped into that frame wherever it is clear of
  the threshold (``winding_guess`` of :class:`~hoprep.geometry.sdf.MeshDistance`; the pair's
  own hierarchy decides the rest). Both leave the samples bit for bit the per-pair path's.
* with ``--object-repair orient|solid``, for a model the double-sided test rejects: the
  repair (:mod:`hoprep.geometry.repair`, in the model frame): ``orient``'s re-oriented faces
  (the entry's faces), or ``solid``'s proxy (its union, sheets, side labels and flood-fill
  lattice, stored with the entry), with the repair's record and the test's result before and
  after; a pair's object distances then come from the proxy moved into the pair's frame
  (:meth:`ObjectHandle.distance`);
* in memory only: the shape of the model's closest-triangle tree
  (:class:`~hoprep.geometry.TreeShape`: hierarchy and node axes, in the model frame).
  Each pair's object queries use the tree on its own normalised vertices
  (:meth:`~hoprep.geometry.TriangleTree.on`, the axes turned by the pose: bounds
  recomputed from the pair's vertices, nothing mapped between frames), which gives the
  exact float64 closest triangle where the per-pair path's fcpw picks in float32: object
  distances never larger than the per-pair path's (beyond float64 rounding) and within its
  pick error (~1e-7, docs/benchmarks.md), the same signs and labels.

Models are recognised by content: the key is the SHA-256 of the faces and the vertex count
(with the check options and the toolkit version); an entry is used only when its stored
model-frame vertices match the pair's within :data:`MATCH_TOL` (up to :data:`_SLOTS` models
with equal faces share a key). Entries live in memory (the last used, per process) and on
disk under ``OUT/.hoprep_object_cache/v2/`` (``KEY.SLOT.npz``, written atomically: any number
of workers or Dask processes may write the same entry at once, the last rename wins and the
copies are equal; an unreadable or evicted entry is a miss). So a resumed run, and every
worker, reuses what an earlier one built. Disk use is bounded (:data:`DEFAULT_MAX_BYTES`,
least recently used entries removed first; a process rescans the folder on its first write,
every :data:`_SCAN_EVERY` writes and when its own count passes the bound) and reported (:func:`disk_usage`) in the run
summary; the per-pair timings ``object_build`` and ``object_load`` count the misses and the
disk hits.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import hoprep
from hoprep.errors import InputError
from hoprep.geometry import (CAPPED, ORIENT, SOLID, WINDING_NUMBER, DoubleSidedReport, FastWindingNumber,
                             MeshDistance, MeshReport, RepairOptions, RepairRecord, SolidProxy,
                             TreeShape, TriangleTree, Welding, build_solid, clean_mesh,
                             double_sided_test, model_frame_map, orient)
from hoprep.io import write_npz_atomic
from hoprep.pipeline.config import CheckOptions

__all__ = ["CACHE_DIR", "DEFAULT_MAX_BYTES", "ObjectCache", "ObjectHandle", "RepairedObjects",
           "cache_dir", "disk_usage"]

#: Directory under OUT (hidden: no dataset, split or layout name can collide with it).
CACHE_DIR = ".hoprep_object_cache"
_FORMAT = "v2"
#: Disk bound of the cache (4 GiB; an entry is ~0.3 MB per 16k triangles: ObMan's 2,700 models
#: at that size take ~0.9 GB).
DEFAULT_MAX_BYTES = 4 * 1024 ** 3
#: Largest model-frame vertex difference (unit-ball units) for which an entry is the model's.
MATCH_TOL = 1e-6
#: Entries (models) with equal faces kept under one key.
_SLOTS = 4
#: Most recently used entries that keep their welding, winding-number hierarchy and
#: closest-triangle tree shape (~18 MB per 55k-triangle model, 3.6 MB of it the tree shape:
#: bench/bench_pipeline.py's per-model line); older ones in memory drop
#: them (rebuilt on their next pair).
WARM_ENTRIES = 8
#: A process rescans the cache folder (for the disk bound) after this many of its own writes;
#: between scans it adds up its own writes. Other processes' writes since a scan can take the
#: cache past the bound by at most this many entries per worker until the next scan.
_SCAN_EVERY = 64
#: ``accuracy`` of the model-frame winding number (:class:`~hoprep.geometry.sdf.FastWindingNumber`)
#: used as the guess of the pair's sign: 1.5 instead of libigl's 2 about halves its cost and
#: keeps it within 0.026 of the exact winding number on the pipeline benchmark's open
#: model (the pair's own, at 2, within 0.0050; bench/bench_pipeline.py prints both): far
#: inside the 0.25 margin
#: (:data:`~hoprep.geometry.sdf.WINDING_MARGIN`) within which the pair's own hierarchy
#: decides.
GUESS_ACCURACY = 1.5


def cache_dir(out: str | Path) -> Path:
    """The cache directory of the run writing to ``out``."""
    return Path(out) / CACHE_DIR / _FORMAT


def disk_usage(out: str | Path, max_bytes: int = DEFAULT_MAX_BYTES) -> dict[str, int]:
    """``{"entries", "bytes", "max_bytes"}`` of the cache under ``out`` (for the run summary)."""
    files = _entry_files(cache_dir(out))
    return {"entries": len(files), "bytes": int(sum(size for _, size, _ in files)),
            "max_bytes": int(max_bytes)}


@dataclass
class _Entry:
    """What is known of one model: kept rows, report, double-sided ratios, sign faces."""

    model: np.ndarray               # (V, 3) float32, model-frame vertices (the match test)
    vertex_map: np.ndarray          # (V',) int64, rows of the input vertices that stay
    faces: np.ndarray               # (F', 3) int64, cleaned, in kept-row indices
    report: dict[str, Any]          # MeshReport fields
    double_sided: dict[str, Any] | None
    suspect: np.ndarray | None      # (F',) bool or None
    closed: bool = True             # False: the winding number signs every point, unless capped
    topology: Welding | None = None  # welding and edge twins (memory only, set by a pair)
    winding: FastWindingNumber | None = None  # model-frame winding number (memory only)
    tree_shape: TreeShape | None = None  # model-frame closest-triangle tree (memory only)
    repair: dict[str, Any] | None = None  # what --object-repair did (None: nothing to repair)
    solid: SolidProxy | None = None       # the solid of a passed "solid" repair
    capped: bool = False            # open, and signed through its capped mesh (CAPPED)

    def winding_number(self) -> FastWindingNumber:
        """The cleaned model's winding-number hierarchy in the model frame (built once)."""
        if self.winding is None:
            self.winding = FastWindingNumber(
                np.ascontiguousarray(self.model[self.vertex_map], dtype=np.float64),
                np.ascontiguousarray(self.faces, dtype=np.int64))
        return self.winding

    def triangle_tree_shape(self) -> TreeShape:
        """The shape of the cleaned model's closest-triangle tree in the model frame (built
        once): its pairs' trees are :meth:`~hoprep.geometry.TriangleTree.on` it."""
        if self.tree_shape is None:
            self.tree_shape = TreeShape.of(self.model[self.vertex_map], self.faces)
        return self.tree_shape

    def matches(self, model_vertices: np.ndarray) -> bool:
        return self.model.shape == model_vertices.shape and \
            bool(np.abs(self.model - model_vertices).max() <= MATCH_TOL)


class ObjectCache:
    """The per-process front of the cache: a few entries in memory, the rest on disk.

    Parameters
    ----------
    directory : path or None
        Where entries are stored (:func:`cache_dir`); None keeps them in memory only.
    checks : CheckOptions
        The double-sided test's options (part of the key).
    max_bytes : int
        Disk bound (:data:`DEFAULT_MAX_BYTES`).
    memory_entries : int
        Entries kept in memory (default 64; a 55k-triangle model takes ~2 MB).
    repair : RepairOptions
        What to do with a model the double-sided test rejects (part of the key unless
        ``none``): ``orient`` stores its re-oriented faces, ``solid`` its proxy, both with the
        repair's record and the test's result before and after.
    """

    def __init__(self, directory: str | Path | None, checks: CheckOptions,
                 max_bytes: int = DEFAULT_MAX_BYTES, memory_entries: int = 64,
                 repair: RepairOptions = RepairOptions()):
        self.directory = None if directory is None else Path(directory)
        self.checks = checks
        self.repair = repair
        self.max_bytes = int(max_bytes)
        self.memory_entries = int(memory_entries)
        self._memory: OrderedDict[tuple[str, int], _Entry] = OrderedDict()
        self._disk_bytes: int | None = None   # the cache's bytes at the last scan, plus own writes
        self._writes = 0
        # the fields of the reports too: an entry written by other code is another key
        self._salt = json.dumps([_FORMAT, hoprep.__version__, dataclasses.asdict(checks),
                                 [f.name for f in dataclasses.fields(MeshReport)],
                                 [f.name for f in dataclasses.fields(DoubleSidedReport)]]
                                + ([dataclasses.asdict(repair)] if repair.repairs else []),
                                sort_keys=True).encode()

    def handle(self, record, timings: dict[str, float]) -> ObjectHandle:
        """The object of ``record`` (its pose: ``record.obj_transform``); looked up lazily."""
        return ObjectHandle(self, np.asarray(record.obj_transform, dtype=np.float64), timings)

    def key(self, model_vertices: np.ndarray, faces: np.ndarray) -> str:
        """Content key of a model's topology: its faces and vertex count.

        The model-frame vertices of one model differ between pairs by rounding (ObMan's
        float32 affine: ~3e-8 of the unit ball), so they are not hashed; up to
        :data:`_SLOTS` models with equal faces share a key, and an entry is used only when
        its vertices match the pair's within :data:`MATCH_TOL`.
        """
        h = hashlib.sha256(self._salt)
        h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
        h.update(np.int64(len(model_vertices)).tobytes())
        return h.hexdigest()

    def entry(self, vertices: np.ndarray, model_vertices: np.ndarray, faces: np.ndarray,
              timings: dict[str, float]) -> _Entry | None:
        """The model's entry: from memory, from disk, or built (None: not reusable).

        ``vertices`` are the pair's (camera frame: a miss cleans them), ``model_vertices``
        the same in the model frame (the match and the double-sided test).
        """
        key = self.key(model_vertices, faces)
        for slot in range(_SLOTS):
            entry = self._memory.get((key, slot))
            if entry is not None and entry.matches(model_vertices):
                self._memory.move_to_end((key, slot))
                self._cool()
                return entry
        # object_load counts the disk hits; a miss's look-up time goes to object_build
        t0, free = time.perf_counter(), None
        for slot in range(_SLOTS):
            entry = self._load(key, slot)
            if entry is not None and entry.matches(model_vertices):
                self._remember((key, slot), entry)
                timings["object_load"] = timings.get("object_load", 0.0) + time.perf_counter() - t0
                return entry
            if entry is None and free is None:
                free = slot
        entry = self._build(vertices, model_vertices, faces)
        if entry is not None:
            if free is not None:
                self._store(key, free, entry)
            self._remember((key, -1 if free is None else free), entry)
        timings["object_build"] = timings.get("object_build", 0.0) + time.perf_counter() - t0
        return entry

    def _remember(self, slot_key: tuple[str, int], entry: _Entry) -> None:
        self._memory[slot_key] = entry
        self._memory.move_to_end(slot_key)
        while len(self._memory) > self.memory_entries:
            self._memory.popitem(last=False)
        self._cool()

    def _cool(self) -> None:
        """Drop the welding and hierarchies of the entries older than the :data:`WARM_ENTRIES`."""
        for cold in list(self._memory.values())[:-WARM_ENTRIES]:
            cold.topology = cold.winding = cold.tree_shape = None

    def _build(self, vertices: np.ndarray, model_vertices: np.ndarray, faces: np.ndarray
               ) -> _Entry | None:
        """Clean, test and index the model; None when cleaning did not keep input rows.

        The cleaning runs on the pair's own vertices, as the per-pair path does: whether a
        face has exactly zero area can depend on the frame's rounding, so the first pair
        that shows a model decides for all (the per-pair path decided per pose).
        """
        camera_v, clean_f, report = clean_mesh(vertices, faces)
        vertex_map = _row_map(vertices, camera_v)
        if vertex_map is None:
            return None
        clean_v = model_vertices[vertex_map]
        ds = None
        o = self.checks
        if o.run:
            ds = dataclasses.asdict(double_sided_test(
                clean_v, clean_f, n_views=o.num_views, resolution=o.resolution,
                max_back_pixel_ratio=o.max_wrong_observation_ratio,
                max_back_face_ratio=o.max_bad_triangle_ratio, normalize=True))
        repair = solid = None
        if ds is not None and not ds["passed"] and self.repair.repairs:
            clean_f, repair, solid, ds = self._repair(clean_v, clean_f, ds)
        if solid is not None:   # the pair's distances come from the proxy
            return _Entry(model_vertices.astype(np.float32), vertex_map, clean_f,
                          dataclasses.asdict(report), ds, None, False, repair=repair, solid=solid)
        # the model's tree (kept for its pairs) stands in for the fcpw hierarchy this build
        # would make and not query: only its topology and sign faces are kept
        model = model_vertices.astype(np.float32)
        shape = TreeShape.of(model[vertex_map], clean_f)
        distance = MeshDistance(clean_v, clean_f, closest_triangles=TriangleTree.on(shape, clean_v))
        return _Entry(model, vertex_map, clean_f, dataclasses.asdict(report), ds, distance.suspect,
                      bool(distance.closed), tree_shape=shape, repair=repair,
                      capped=distance.sign_method == CAPPED)

    def _repair(self, vertices: np.ndarray, faces: np.ndarray, before: dict[str, Any]):
        """``--object-repair`` of a rejected model (model frame): ``(faces, repair info, solid
        or None, double-sided result after)``; the info's ``passed`` says whether the repair
        passed its own checks (the double-sided test again, and for ``solid`` the union's
        distance to the original)."""
        o, r = self.checks, self.repair

        def test(v, f):
            return double_sided_test(
                v, f, n_views=o.num_views, resolution=o.resolution,
                max_back_pixel_ratio=o.max_wrong_observation_ratio,
                max_back_face_ratio=o.max_bad_triangle_ratio, normalize=True)

        oriented = orient(vertices, faces)
        info: dict[str, Any] = {"method": r.method, "before": before}
        if r.method == ORIENT:
            after = test(vertices, oriented.faces)
            record = RepairRecord(ORIENT, int(oriented.flipped.sum()), 0.0, 0.0)
            info.update(passed=bool(after.passed), record=dataclasses.asdict(record),
                        reason=None if after.passed else "re-oriented, it still shows "
                        f"{after.back_pixel_ratio:.3f} of the observed pixels and "
                        f"{after.back_face_ratio:.3f} of its triangles from the back")
            return oriented.faces, info, None, dataclasses.asdict(after)
        proxy = build_solid(vertices, faces, r.epsilon, r.grid, oriented=oriented)
        result = proxy.check(vertices, faces, test)
        after = result.pop("double_sided", None)
        info.update(passed=bool(result["passed"]), reason=result["reason"],
                    union_distance=result["union_distance"],
                    record=dataclasses.asdict(proxy.record))
        return (faces, info, proxy if result["passed"] else None,
                before if after is None else dataclasses.asdict(after))

    def _path(self, key: str, slot: int) -> Path:
        return self.directory / key[:2] / f"{key}.{slot}.npz"

    def _load(self, key: str, slot: int) -> _Entry | None:
        if self.directory is None:
            return None
        path = self._path(key, slot)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                faces = z["faces"].astype(np.int64)
                repair = meta.get("repair")
                solid = None
                if repair is not None and repair["method"] == SOLID and repair["passed"]:
                    solid = SolidProxy.from_arrays(
                        {k[len("solid_"):]: z[k] for k in z.files if k.startswith("solid_")},
                        RepairRecord(**repair["record"]))
                entry = _Entry(z["model"], z["vertex_map"].astype(np.int64), faces,
                               meta["report"], meta["double_sided"],
                               _mask(z["suspect"], len(faces)) if meta["has_suspect"] else None,
                               meta["closed"], repair=repair, solid=solid,
                               capped=meta["capped"])
        except (OSError, ValueError, KeyError):
            return None   # absent, evicted meanwhile, or unreadable: rebuilt and rewritten
        _touch(path)
        return entry

    def _store(self, key: str, slot: int, entry: _Entry) -> None:
        if self.directory is None:
            return
        meta = {"report": entry.report, "double_sided": entry.double_sided,
                "has_suspect": entry.suspect is not None, "closed": entry.closed,
                "capped": entry.capped,
                **({"repair": entry.repair} if entry.repair is not None else {})}
        solid = {} if entry.solid is None else \
            {f"solid_{k}": v for k, v in entry.solid.to_arrays().items()}
        suspect = np.zeros(0, np.int32) if entry.suspect is None else \
            np.flatnonzero(entry.suspect).astype(np.int32)
        write_npz_atomic(self._path(key, slot), model=entry.model,
                         vertex_map=entry.vertex_map.astype(np.int32),
                         faces=entry.faces.astype(np.int32), suspect=suspect,
                         meta=np.array(json.dumps(meta)), **solid)
        self._account(self._path(key, slot))

    def _account(self, written: Path) -> None:
        """Keep the disk bound: a full scan (and eviction) on this process's first write, every
        :data:`_SCAN_EVERY` writes after, and whenever this process's running total (the last
        scan plus its own writes since) passes the bound. A scan per write made a run over
        ObMan's ~2,700 models quadratic in stat calls."""
        try:
            size = written.stat().st_size
        except OSError:
            size = 0
        self._writes += 1
        if self._disk_bytes is not None and self._writes % _SCAN_EVERY \
                and self._disk_bytes + size <= self.max_bytes:
            self._disk_bytes += size
            return
        self._disk_bytes = _evict(self.directory, self.max_bytes)


class ObjectHandle:
    """One pair's object: its cleaning, double-sided result and sign faces, from its entry.

    :meth:`clean` is given to :func:`hoprep.pipeline.checking.check_pair` in place of
    :func:`~hoprep.geometry.checks.clean_mesh` (so the pair's checks stay the pipeline's);
    it finds or builds the entry. :meth:`double_sided` and :meth:`distance` follow it.
    A model the cache cannot reuse (cleaning moved vertices, no rigid pose) is cleaned and
    tested per pair, as before.
    """

    def __init__(self, cache: ObjectCache, transform: np.ndarray, timings: dict[str, float]):
        self.cache, self.transform, self.timings = cache, transform, timings
        self.entry: _Entry | None = None
        self.frame = None   # (rot, t, center, radius): camera frame -> model frame

    def clean(self, vertices: np.ndarray, faces: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, MeshReport]:
        """``clean_mesh`` of the pair's object, from the entry: (vertices, faces, report)."""
        verts, tris = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
        try:
            model, *self.frame = model_frame_map(verts, self.transform)
        except InputError:   # no rigid pose or no extent: cleaned per pair, as before
            return clean_mesh(verts, tris)
        self.entry = self.cache.entry(verts, model, tris, self.timings)
        if self.entry is None:
            return clean_mesh(verts, tris)
        return verts[self.entry.vertex_map], self.entry.faces.copy(), MeshReport(**self.entry.report)

    @property
    def repair(self) -> dict[str, Any] | None:
        """What ``--object-repair`` did to the model (None: it passed, or nothing was asked)."""
        return None if self.entry is None else self.entry.repair

    def repair_record(self) -> dict[str, Any] | None:
        """The pair's ``object_repair`` record (lengths in metres), for a passed repair."""
        info = self.repair
        if info is None or not info["passed"]:
            return None
        return RepairRecord(**info["record"]).to_json(metres=self.frame[3])

    def double_sided(self, vertices_n: np.ndarray, faces: np.ndarray, **options) -> DoubleSidedReport:
        """The model's double-sided result (the pair's ``vertices_n`` are not needed)."""
        if self.entry is None or self.entry.double_sided is None:
            return double_sided_test(vertices_n, faces, **options)
        return DoubleSidedReport(**self.entry.double_sided)

    def distance(self, vertices_n: np.ndarray, faces: np.ndarray, offset=None, scale=None
                 ) -> MeshDistance:
        """The pair's distance structure on its own normalised object, with the model's sign faces.

        Built on the pair's vertices, so distances and signs are exactly the per-pair ones;
        the model's faces needing the winding-number sign skip the self-intersection search
        (most of the build), the welding and edge twins of the model's previous pair are
        reused when they weld this pair's vertices exactly (checked: a sort of the welded
        vertices instead of welding all), and an open model skips the topology too. Given
        the pair's normalisation (``offset``, ``scale``: ``x_n = (x + offset) * scale``),
        the winding-number sign starts from the model's own hierarchy in the model frame
        (``winding_guess`` of :class:`~hoprep.geometry.sdf.MeshDistance`: the pair's
        hierarchy is built only for points near the threshold). The closest triangles come
        from the model's tree moved onto the pair's vertices (``closest_triangles``: exact
        in float64, where the per-pair path's fcpw picks in float32; docs/geometry.md), its
        bounds carried from the model frame (:meth:`_tree`).
        """
        if self.entry is None:
            return MeshDistance(vertices_n, faces)
        if self.entry.solid is not None:
            return self._moved_solid(offset, scale)
        guess = self._winding_guess(offset, scale)
        tree = self._tree(vertices_n, offset, scale)
        entry = self.entry
        if not entry.closed and not entry.capped:   # what "auto" finds, without the search
            return MeshDistance(vertices_n, faces, sign_method=WINDING_NUMBER, winding_guess=guess,
                                closest_triangles=tree)
        suspect = np.zeros(len(faces), bool) if entry.suspect is None else entry.suspect
        distance = MeshDistance(vertices_n, faces, topology=entry.topology, winding_guess=guess,
                                suspect=suspect, closest_triangles=tree)
        if (distance.sign_method == CAPPED) != entry.capped or bool(distance.closed) != entry.closed:
            # this pose welds otherwise than the model: its own search, as the per-pair path
            distance = MeshDistance(vertices_n, faces, winding_guess=guess, closest_triangles=tree)
        else:
            entry.topology = distance.topology
        return distance

    def _tree(self, vertices_n: np.ndarray, offset, scale) -> TriangleTree:
        """The model's closest-triangle tree on the pair's normalised object.

        With the pair's normalisation, the model-frame extents are carried through the map
        from the model frame to the pair's (``m -> s (R^-T (r m + c) + t + offset)``, the
        inverse of :func:`~hoprep.geometry.similarity.model_frame_map`'s), widened by the
        pair's vertices' largest departure from it (:meth:`TriangleTree.mapped`); without
        it, the bounds are refit along the axes turned by the pose's rotation (which turns
        model-frame directions into the pair's, scale > 0). Exact either way."""
        shape = self.entry.triangle_tree_shape()
        rot, t, center, radius = self.frame
        if offset is None or scale is None:
            return TriangleTree.on(shape, vertices_n, rot)
        offset = np.asarray(offset, np.float64).reshape(3)
        scale = float(np.asarray(scale, np.float64).reshape(-1)[0])
        back = np.linalg.inv(rot).T
        return TriangleTree.mapped(shape, vertices_n, scale * radius * back,
                                   scale * (back @ center + t + offset))

    def _moved_solid(self, offset, scale):
        """The model's solid at the pair's normalised points (``x_n = (x + offset) * scale``)."""
        rot, t, center, radius = self.frame
        offset = np.asarray(offset, np.float64).reshape(3)
        scale = float(np.asarray(scale, np.float64).reshape(-1)[0])

        def to_model(points: np.ndarray) -> np.ndarray:
            return ((points / scale - offset - t) @ rot - center) / radius
        return self.entry.solid.moved(to_model, 1.0 / (scale * radius))

    def _winding_guess(self, offset, scale):
        """Normalised points -> the model's winding number at them (None: no pose known)."""
        if offset is None or scale is None or self.frame is None:
            return None
        entry, (rot, t, center, radius) = self.entry, self.frame
        offset = np.asarray(offset, np.float64).reshape(3)
        scale = float(np.asarray(scale, np.float64).reshape(-1)[0])

        def guess(points: np.ndarray) -> np.ndarray:
            model = ((points / scale - offset - t) @ rot - center) / radius
            return entry.winding_number()(np.ascontiguousarray(model), GUESS_ACCURACY)
        return guess


def _row_map(rows: np.ndarray, kept: np.ndarray) -> np.ndarray | None:
    """(K,) int64 with ``rows[map] == kept`` exactly, or None if a kept row is not in ``rows``."""
    if len(kept) == 0:
        return np.zeros(0, np.int64)
    void = np.dtype((np.void, rows.dtype.itemsize * 3))
    keys = np.ascontiguousarray(rows).view(void).ravel()
    order = np.argsort(keys, kind="stable")
    wanted = np.ascontiguousarray(kept, dtype=rows.dtype).view(void).ravel()
    pos = np.clip(np.searchsorted(keys[order], wanted), 0, len(order) - 1)
    found = order[pos]
    if not (rows[found] == kept).all():
        return None
    return found.astype(np.int64)


def _mask(indices: np.ndarray, n: int) -> np.ndarray:
    mask = np.zeros(n, bool)
    mask[indices] = True
    return mask


def _touch(path: Path) -> None:
    try:
        os.utime(path)
    except OSError:
        pass


def _entry_files(directory: Path) -> list[tuple[float, int, Path]]:
    """(mtime, size, path) of every finished entry (temporary files start with a dot)."""
    out = []
    if not directory.is_dir():
        return out
    for sub in directory.iterdir():
        if not sub.is_dir():
            continue
        for p in sub.glob("[!.]*.npz"):
            try:
                st = p.stat()
            except FileNotFoundError:
                continue
            out.append((st.st_mtime, st.st_size, p))
    return out


def _evict(directory: Path, max_bytes: int) -> int:
    """Remove the least recently used entries until the cache holds at most ``max_bytes``;
    returns the bytes left."""
    files = _entry_files(directory)
    total = sum(size for _, size, _ in files)
    for _, size, path in sorted(files, key=lambda f: f[0]):
        if total <= max_bytes:
            break
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        total -= size
    return total


class RepairedObjects:
    """``export-gt``'s object repair: per object model (in memory, computed once per model),
    the mesh whose inside ``hoeval`` tests in place of the original's.

    Parameters
    ----------
    repair : RepairOptions
    checks : CheckOptions
        The double-sided test that decides which models need a repair (default: the
        reference's, as ``build-sdf-samples``).
    """

    def __init__(self, repair: RepairOptions, checks: CheckOptions = CheckOptions()):
        self.cache = ObjectCache(None, checks, repair=repair)
        self.repair = repair
        self.counts: dict[str, int] = {}

    def of(self, record) -> tuple[np.ndarray, np.ndarray, dict[str, Any]] | None:
        """``(vertices, faces, record)`` of the repaired object of ``record`` in its camera
        frame (metres): the re-oriented mesh for ``orient``, the solid's surface
        (:meth:`~hoprep.geometry.repair.SolidProxy.surface_mesh`) for ``solid``; the record as
        the annotations' ``object_repair`` (a failed repair: ``passed`` false, its reason, no
        mesh). None when the model needed no repair."""
        handle = self.cache.handle(record, {})
        verts, faces, _ = handle.clean(record.obj_verts, record.obj_faces)
        info = handle.repair
        if info is None:
            return None
        key = info["method"] if info["passed"] else "failed"
        self.counts[key] = self.counts.get(key, 0) + 1
        if not info["passed"]:
            return None, None, {"method": info["method"], "passed": False, "reason": info["reason"]}
        record_json = {**handle.repair_record(), "passed": True}
        if handle.entry.solid is None:
            return verts, faces, record_json
        rot, t, center, radius = handle.frame
        v, f = handle.entry.solid.surface_mesh()
        return (v * radius + center) @ rot.T + t, f, record_json

    def summary(self) -> dict[str, Any]:
        """The GT index's ``object_repair``: options, models' pairs per outcome, what uses it."""
        return {**dataclasses.asdict(self.repair), "pairs": dict(sorted(self.counts.items())),
                "inside_tests": "mesh_obj_solid (hoeval's inside tests of the object; Chamfer "
                                "and F-scores keep mesh_obj)"}
