"""Mesh checks of one pair before sampling: failures, rejections with a reason, warnings.

Wraps :mod:`hoprep.geometry.checks` with the pipeline's policy:

* broken input (NaN, empty mesh, a mesh in millimetres instead of metres) raises
  :class:`~hoprep.errors.InputError`: the pair fails and the error is recorded;
* so does an implausible scene (:func:`check_plausible`: an object smaller than 1 cm or larger
  than 60 cm, a hand more than 25 cm from it), which is what a wrong assumption about the
  input's conventions (ObMan's object scale, a wrong MANO model) looks like;
* a pair that fails the double-sided-triangle test (docs/sample-format.md#double-sided-triangle-test) is *rejected*
  (:class:`PairRejected`, with the two ratios), as the reference rejects it, unless
  ``--object-repair`` repaired its object; a repair that fails its own checks rejects the
  pair with :data:`REPAIR_FAILED` and the repair's numbers;
* what cleaning had to repair is returned as warnings (``--strict`` turns them into failures).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from hoprep.constants import MAX_DATASET_EXTENT_M
from hoprep.datasets.files import units_error
from hoprep.datasets.record import Record
from hoprep.errors import HoprepError, InputError
from hoprep.geometry import MeshReport, bounds, check_mesh, clean_mesh, double_sided_test, largest_side
from hoprep.pipeline.config import CheckOptions


class PairRejected(HoprepError):
    """The pair is deliberately left out; ``reason`` is the key counted in the run summary."""

    def __init__(self, reason: str, message: str, report: dict[str, Any] | None = None):
        self.reason = reason
        self.report = report or {}
        super().__init__(message)


@dataclass
class CheckedPair:
    """The pair's meshes after cleaning (camera frame, metres) and what the checks found."""

    hand_verts: np.ndarray
    hand_faces: np.ndarray
    obj_verts: np.ndarray
    obj_faces: np.ndarray
    warnings: list[str] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)


#: A mesh wider than this (metres) is taken to be in millimetres (one definition, with the
#: reason for its value: :data:`hoprep.constants.MAX_DATASET_EXTENT_M`).
MAX_EXTENT_M = MAX_DATASET_EXTENT_M
#: Plausible hand-held object: bounding-box diagonal in the camera frame (metres).
OBJ_DIAGONAL_RANGE_M = (0.01, 0.60)
#: Largest plausible distance from the hand to the object's bounding box (metres).
MAX_HAND_OBJECT_GAP_M = 0.25
DOUBLE_SIDED = "double_sided_triangles"
#: Rejection reason of a pair whose object ``--object-repair`` could not repair.
REPAIR_FAILED = "object_repair_failed"


def check_pair(record: Record, clean=clean_mesh) -> CheckedPair:
    """Check both meshes of ``record`` and clean the object; raise or reject as documented.

    The hand keeps its MANO topology (778 vertices, 1552 faces: the part labels are per face),
    so it is checked, not cleaned. The object is cleaned with
    :func:`hoprep.geometry.checks.clean_mesh`; removed degenerate or duplicate faces and
    flipped faces become warnings. ``clean`` replaces ``clean_mesh`` (same signature and
    results; the per-object cache's :meth:`~hoprep.pipeline.object_cache.ObjectHandle.clean`).

    Raises
    ------
    InputError
        NaN or infinite vertices, an empty mesh, a face index out of range, or a mesh whose
        extent exceeds :data:`MAX_EXTENT_M` (wrong units).
    """
    hand_v, hand_f = _sane(record, "hand", record.hand_verts, record.hand_faces)
    obj_v, obj_f = _sane(record, "obj", record.obj_verts, record.obj_faces)
    check_plausible(record, hand_v, obj_v)
    warnings: list[str] = []
    hand_report = _hand_report(hand_f.tobytes(), len(hand_v))
    if not hand_report.watertight:
        warnings.append(f"hand mesh is not watertight ({hand_report.boundary_edges} boundary, "
                        f"{hand_report.non_manifold_edges} non-manifold edges)")
    try:
        obj_v, obj_f, obj_report = clean(obj_v, obj_f)
    except InputError as exc:
        raise InputError(None, f"{record.id}: object mesh: {exc.problem}") from None
    for name in ("degenerate_faces", "duplicate_faces", "flipped_faces"):
        if getattr(obj_report, name):
            warnings.append(f"object mesh: cleaning changed {getattr(obj_report, name)} "
                            f"{name.replace('_', ' ')}")
    if obj_report.boundary_edges:
        warnings.append(f"object mesh has holes: {obj_report.boundary_edges} boundary edges in "
                        f"{obj_report.holes} loop(s) after cleaning (the inside/outside sign "
                        "comes from the generalised winding number)")
    report = {"hand": dataclasses.asdict(hand_report), "obj": dataclasses.asdict(obj_report)}
    return CheckedPair(hand_v, hand_f, obj_v, obj_f, warnings, report)


@lru_cache(maxsize=8)
def _hand_report(faces: bytes, n_vertices: int) -> MeshReport:
    """``check_mesh`` of the hand, once per process for its faces: the report depends only on
    the faces and the vertex count (vertices are not welded), and every MANO hand of a side
    has the same ones."""
    tris = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    return check_mesh(np.zeros((n_vertices, 3)), tris)


def check_plausible(record: Record, hand_verts: np.ndarray, obj_verts: np.ndarray) -> None:
    """Fail a pair whose object size or hand-object distance no grasp can have.

    The object's bounding-box diagonal in the camera frame must lie in
    :data:`OBJ_DIAGONAL_RANGE_M` and the hand must come within :data:`MAX_HAND_OBJECT_GAP_M`
    of the object's bounding box. For ObMan the message also gives the size under the other
    reading of its metas (the model multiplied by ``obj_scale`` before ``affine_transform``,
    as obman_train's reader does), so that a wrong convention shows on the first pair.

    Raises
    ------
    InputError
        The pair is implausible; the message names the numbers and the likely cause.
    """
    lo, hi = OBJ_DIAGONAL_RANGE_M
    box_lo, box_hi = bounds(obj_verts)
    diagonal = float(np.linalg.norm(box_hi - box_lo))
    if not lo <= diagonal <= hi:
        raise InputError(None, f"{record.id}: the object is {100 * diagonal:.1f} cm across "
                               f"(bounding-box diagonal in the camera frame), outside the "
                               f"{100 * lo:.0f}-{100 * hi:.0f} cm of a hand-held object; "
                               + _other_convention(record, diagonal))
    outside = np.maximum(box_lo - hand_verts, 0.0) + np.maximum(hand_verts - box_hi, 0.0)
    gap = float(np.sqrt((outside ** 2).sum(axis=1)).min())
    if gap > MAX_HAND_OBJECT_GAP_M:
        raise InputError(None, f"{record.id}: the hand is {100 * gap:.1f} cm from the object's "
                               f"bounding box (at most {100 * MAX_HAND_OBJECT_GAP_M:.0f} cm in a "
                               "grasp): the hand and the object are not in the same frame or "
                               "scale (object transform convention, MANO model, units?)")


def _other_convention(record: Record, diagonal: float) -> str:
    """What the other reading of the object transform would give (ObMan), for the message."""
    scale = record.extra.get("obj_scale") if record.dataset == "obman" else None
    if scale is None:
        return "wrong object transform or units?"
    lo, hi = OBJ_DIAGONAL_RANGE_M
    other = diagonal * float(scale)
    verdict = "plausible" if lo <= other <= hi else "not plausible either"
    return (f"that is with affine_transform applied to the model's vertices as they are (the "
            f"ObMan reader's convention, the one followed here); multiplying them by "
            f"obj_scale = {float(scale):.4g} first (obman_train's convention) would give "
            f"{100 * other:.1f} cm, {verdict}")


def double_sided(hand_verts_n: np.ndarray, hand_faces: np.ndarray, obj_verts_n: np.ndarray,
                 obj_faces: np.ndarray, opts: CheckOptions, report: dict[str, Any],
                 tests: dict[str, Any] | None = None, repair: dict[str, Any] | None = None) -> None:
    """The double-sided-triangle test on both normalised meshes; raise :class:`PairRejected`.

    By default both meshes are tested in the pair's normalised frame, as the reference
    renders them. ``tests`` may give, per mesh (``"hand"``, ``"obj"``), another test with
    the signature of :func:`~hoprep.geometry.checks.double_sided_test` (the per-object
    cache's result of the object, the staged test of the closed hand). The ratios of both
    go into ``report`` (and so into the run summary) either way.

    ``repair`` is what ``--object-repair`` did to the object model (the per-object cache's
    ``ObjectHandle.repair``): the object's test is then the repaired model's, the original's
    ratios go into ``report["double_sided_obj_before"]`` and the repair into
    ``report["object_repair"]``; a repair that did not pass rejects with :data:`REPAIR_FAILED`.
    """
    if not opts.run:
        return
    tests = tests or {}
    for mesh, v, f in (("hand", hand_verts_n, hand_faces), ("obj", obj_verts_n, obj_faces)):
        test = tests.get(mesh, double_sided_test)
        res = test(v, f, n_views=opts.num_views, resolution=opts.resolution,
                   max_back_pixel_ratio=opts.max_wrong_observation_ratio,
                   max_back_face_ratio=opts.max_bad_triangle_ratio, normalize=False)
        report[f"double_sided_{mesh}"] = dataclasses.asdict(res)
        if mesh == "obj" and repair is not None:
            report["double_sided_obj_before"] = repair["before"]
            report["object_repair"] = {k: v for k, v in repair.items() if k != "before"}
            if not repair["passed"]:
                raise PairRejected(REPAIR_FAILED, f"obj mesh: --object-repair {repair['method']} "
                                   f"failed its checks: {repair['reason']}", report)
        if not res.passed:
            raise PairRejected(DOUBLE_SIDED, f"{mesh} mesh: {res.back_pixel_ratio:.3f} of the "
                               f"observed pixels and {res.back_face_ratio:.3f} of the triangles "
                               f"are seen from the back", report)


def _sane(record: Record, mesh: str, verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finite, non-empty, in range and in metres, or an :class:`InputError` saying which."""
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces)
    where = f"{record.id}: {mesh} mesh"
    if verts.ndim != 2 or verts.shape[1] != 3 or len(verts) == 0 or faces.ndim != 2 \
            or faces.shape[1] != 3 or len(faces) == 0:
        raise InputError(None, f"{where} is empty or malformed (vertices {verts.shape}, faces {faces.shape})")
    if not np.isfinite(verts).all():
        raise InputError(None, f"{where} has {int((~np.isfinite(verts)).any(axis=1).sum())} "
                               "vertices with NaN or infinite coordinates")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise InputError(None, f"{where} has face indices outside [0, {len(verts)})")
    extent = largest_side(verts)
    if extent > MAX_EXTENT_M:
        raise units_error(record, mesh, extent)
    return verts, faces.astype(np.int64)
