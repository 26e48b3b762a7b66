"""Reading the ground-truth export and a prediction directory, one sample at a time.

Layouts (docs/architecture.md):

- ground truth (``hoprep export-gt``): gSDF's tree ``OUT`` with its index
  ``OUT/hoprep/DATASET_STAGE/gt_info.json``, which names the COCO-style annotations, the id
  list and the ``mesh_hand`` / ``mesh_obj`` folders relative to itself; the older flat layout
  (``gt_info.json``, ``annotations.json``, ``ids.json``, ``mesh_hand/ID.obj``,
  ``mesh_obj/ID.obj`` in one folder) is read too;
- predictions (gSDF's output): ``sdf_mesh/ID_hand.ply`` and ``sdf_mesh/ID_obj.ply`` (also
  ``.obj`` / ``.glb``), ``hand_pose/ID.json`` ``{"joints": 21x3}``, ``obj_pose/ID.json``
  ``{"center": 3, "corners": 8x3 (optional)}``; every file may be missing.

Every loader either returns checked arrays (metres, float64) or raises
:class:`hoprep.errors.InputError` naming the file and the problem; :func:`load_sample` turns
those into per-item problems so that one bad file never stops a run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoprep.constants import (GT_EXPORT_COMPLETE, MAX_SCORED_EXTENT_M, MIN_SCORED_HAND_EXTENT_M,
                              MIN_SCORED_OBJ_EXTENT_M)
from hoprep.datasets.files import get_array
from hoprep.errors import InputError
from hoprep.geometry import bounds, read_mesh
from hoprep.io import require_file

__all__ = ["Mesh", "Sample", "GtIndex", "find_gt_info", "read_gt_index", "load_mesh", "load_gt_sample",
           "load_prediction", "prediction_ids", "read_json", "MESH_SUFFIXES", "MAX_EXTENT_M",
           "MIN_EXTENT_M"]

MESH_SUFFIXES = (".ply", ".obj", ".glb")
# A hand or a hand-held object spans well under a metre; a larger box means millimetres
# (hoprep.constants.MAX_SCORED_EXTENT_M says why this differs from the pipeline's limit).
MAX_EXTENT_M = MAX_SCORED_EXTENT_M
# ... and a hand narrower than 1 cm or an object narrower than 2 mm means kilometres.
MIN_EXTENT_M = {"hand": MIN_SCORED_HAND_EXTENT_M, "obj": MIN_SCORED_OBJ_EXTENT_M}
# Joints and centers are camera-frame positions: beyond 10 m they are not metres.
MAX_POSITION_M = 10.0


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: ``vertices`` (V, 3) float64 metres, ``faces`` (F, 3) int64."""

    vertices: np.ndarray
    faces: np.ndarray


@dataclass
class Sample:
    """What one side (GT or prediction) provides for a sample; ``None`` where unavailable.

    ``problems`` maps an item (``hand_mesh``, ``obj_mesh``, ``joints``, ``center``,
    ``corners``) to why it is unavailable (``missing`` or the error message).
    """

    hand: Mesh | None = None
    obj: Mesh | None = None
    joints: np.ndarray | None = None
    center: np.ndarray | None = None
    corners: np.ndarray | None = None
    problems: dict[str, str] = field(default_factory=dict)
    #: GT only: the object's repaired mesh (``mesh_obj_solid``, written by ``export-gt
    #: --object-repair``): the object's inside tests use it, its surface metrics ``obj``.
    obj_solid: Mesh | None = None


@dataclass(frozen=True)
class GtIndex:
    """The ground-truth export: its directory, metadata, ids and annotations by id.

    ``hand_dir``, ``obj_dir`` and ``annotations_path`` default to ``root/mesh_hand``,
    ``root/mesh_obj`` and ``root/annotations.json`` (the flat layout).
    """

    root: Path
    dataset: str
    split: str
    ids: tuple[str, ...]
    annotations: dict
    #: ids whose annotation cannot be used: ``{id: "<file>: <problem>"}`` (e.g. two annotations)
    conflicts: dict = field(default_factory=dict)
    #: the file the ids were read from (named when an id is refused)
    ids_path: Path | None = None
    hand_dir: Path | None = None
    obj_dir: Path | None = None
    annotations_path: Path | None = None
    #: ``mesh_obj_solid`` of an export with ``--object-repair`` (None: no repaired objects)
    obj_solid_dir: Path | None = None

    def mesh_dir(self, part: str) -> Path:
        found = self.hand_dir if part == "mesh_hand" else self.obj_dir
        return found if found is not None else self.root / part


def read_json(path: str | Path):
    """Parse a JSON file; every way it can fail is an :class:`InputError` naming it.

    Not UTF-8, not JSON, or nested deeper than the parser's recursion limit (a
    ``RecursionError``, which would otherwise take down the whole sample).
    """
    path = require_file(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(path, f"not readable JSON ({exc})") from exc
    except RecursionError:
        raise InputError(path, "not readable JSON (nested too deeply)") from None


def find_gt_info(gt_dir: str | Path) -> Path:
    """The ``gt_info.json`` of ``gt_dir``: its own, else the export in ``gt_dir/hoprep/*/``.

    With several exports there, the only one of a ``test`` split is taken.
    """
    root = Path(gt_dir)
    if (root / "gt_info.json").is_file():
        return root / "gt_info.json"
    found = sorted(root.glob("hoprep/*/gt_info.json"))
    tests = [p for p in found if _split_of(p) == "test"]
    if len(found) == 1 or len(tests) == 1:
        return found[0] if len(found) == 1 else tests[0]
    if found:
        raise InputError(root, "holds several ground-truth exports ("
                               + ", ".join(str(p.parent.relative_to(root)) for p in found)
                               + "); pass one of those folders as --gt")
    return root / "gt_info.json"  # require_file names it as missing


def _split_of(info_path: Path) -> str | None:
    try:
        return read_json(info_path).get("split")
    except (InputError, AttributeError):
        return None


def read_gt_index(gt_dir: str | Path) -> GtIndex:
    """Read ``gt_info.json``, the id list and the annotations of a GT export.

    ``gt_dir`` is gSDF's tree written by ``hoprep export-gt`` (with one export; else its
    ``hoprep/DATASET_STAGE`` folder) or a flat GT folder.

    Raises
    ------
    InputError
        When a metadata file is missing or malformed, or the export did not finish
        (``export_state`` in progress: killed, or still running); this stops the run:
        without it there is nothing to score against.
    """
    info_path = find_gt_info(gt_dir)
    root = info_path.parent
    info = read_json(info_path)
    if not isinstance(info, dict):
        raise InputError(root / "gt_info.json", "expected a JSON object")
    # an index without the field is complete: exports of older versions, the flat layout
    if info.get("export_state", GT_EXPORT_COMPLETE) != GT_EXPORT_COMPLETE:
        raise InputError(info_path, "the ground-truth export did not finish (export_state "
                                    f"{info['export_state']!r}: killed, or still running); its "
                                    "meshes and annotations may mix two exports: run hoprep "
                                    "export-gt again")
    ids_path = root / info.get("ids", "ids.json")
    ids = read_json(ids_path)
    if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
        raise InputError(ids_path, "expected a JSON list of id strings")
    ann_path = root / info.get("annotations", "annotations.json")
    coco = read_json(ann_path)
    if not isinstance(coco, dict) or not isinstance(coco.get("annotations"), list):
        raise InputError(ann_path, "expected a COCO-style object with an 'annotations' list")
    by_id, conflicts = _annotations_by_id(coco["annotations"], ann_path)
    return GtIndex(root, str(info.get("dataset", "")), str(info.get("split", "")),
                   tuple(sorted(set(ids))), by_id, conflicts, ids_path,
                   hand_dir=root / info.get("mesh_hand", "mesh_hand"),
                   obj_dir=root / info.get("mesh_obj", "mesh_obj"), annotations_path=ann_path,
                   obj_solid_dir=root / info["mesh_obj_solid"] if "mesh_obj_solid" in info else None)


def _annotations_by_id(annotations: list, path: Path) -> tuple[dict, dict]:
    """The annotations by ``file_name``; an id annotated more than once goes to the conflicts.

    Which of two annotations of one id is right cannot be told, so neither is used: that
    sample's annotation-based metrics are NaN with a status naming the file and the id.
    """
    by_id: dict[str, dict] = {}
    counts: dict[str, int] = {}
    for a in annotations:
        if isinstance(a, dict):
            key = str(a.get("file_name"))
            by_id[key] = a
            counts[key] = counts.get(key, 0) + 1
    conflicts = {k: f"{path}: {n} annotations with file_name {k!r}" for k, n in counts.items() if n > 1}
    for k in conflicts:
        del by_id[k]
    return by_id, conflicts


def load_mesh(path: str | Path, max_extent_m: float = MAX_EXTENT_M, min_extent_m: float = 0.0) -> Mesh:
    """Load a triangle mesh (``.ply``, ``.obj``, ``.glb``; a scene is merged into one mesh).

    Read by :func:`hoprep.geometry.read_mesh` (the file's vertices, not merged, not
    reordered), then checked for units: the largest side of its bounding box must lie in
    ``[min_extent_m, max_extent_m]`` (:data:`MIN_EXTENT_M` gives a part's lower limit).

    Raises
    ------
    InputError
        Missing, unreadable or empty file, non-finite vertices, bad faces, or a bounding box
        larger than ``max_extent_m`` (a mesh in millimetres) or smaller than
        ``min_extent_m`` (in kilometres).
    """
    verts, faces = read_mesh(path)
    lo, hi = bounds(verts)
    extent = float(np.max(hi - lo))
    if (problem := extent_problem(extent, min_extent_m, max_extent_m)) is not None:
        raise InputError(path, problem)
    return Mesh(verts, faces)


def extent_problem(extent: float, min_extent_m: float, max_extent_m: float) -> str | None:
    """Why a mesh ``extent`` metres across is not in metres, naming the likely unit; or None.

    Above ``max_extent_m``: millimetres. Below ``min_extent_m``: kilometres when 1000 times
    the extent is in range (a 0.2 m hand is 0.0002 km), else no unit is guessed.

    Examples
    --------
    >>> extent_problem(0.0002, 0.01, 1.0)
    'bounding box is 0.0002 m across (< 0.01 m): wrong units? meshes must be in metres, not kilometres'
    >>> extent_problem(0.2, 0.01, 1.0) is None
    True
    """
    if extent > max_extent_m:
        return (f"bounding box is {extent:.4g} m across (> {max_extent_m:g} m): "
                "wrong units? meshes must be in metres, not millimetres")
    if extent < min_extent_m:
        unit = ", not kilometres" if min_extent_m <= 1000 * extent <= max_extent_m else ""
        return (f"bounding box is {extent:.4g} m across (< {min_extent_m:g} m): "
                f"wrong units? meshes must be in metres{unit}")
    return None


def _positions(data, key: str, shape: tuple, path: Path) -> np.ndarray:
    if not isinstance(data, dict):
        raise InputError(path, "expected a JSON object")
    arr = get_array(data, key, shape, path)
    if np.abs(arr).max(initial=0.0) > MAX_POSITION_M:
        raise InputError(path, f"{key!r} has coordinates beyond {MAX_POSITION_M:g} m: "
                               "wrong units? positions must be in metres")
    return arr


def _try(sample: Sample, item: str, load):
    """Run ``load()``; on a missing file or an InputError record the problem, return None."""
    try:
        return load()
    except InputError as exc:
        missing = exc.problem == "file not found"
        sample.problems[item] = "missing" if missing else str(exc)
        return None


def load_gt_sample(index: GtIndex, id: str) -> Sample:
    """Load the GT meshes and annotation of ``id`` (problems recorded, never raised)."""
    gt = Sample()
    ann = index.annotations.get(id)
    ann_path = index.annotations_path or index.root / "annotations.json"
    gt.hand = _try(gt, "hand_mesh", lambda: load_mesh(index.mesh_dir("mesh_hand") / f"{id}.obj",
                                                      min_extent_m=MIN_EXTENT_M["hand"]))
    gt.obj = _try(gt, "obj_mesh", lambda: load_mesh(index.mesh_dir("mesh_obj") / f"{id}.obj",
                                                    min_extent_m=MIN_EXTENT_M["obj"]))
    solid = None if index.obj_solid_dir is None else index.obj_solid_dir / f"{id}.obj"
    if solid is not None and solid.is_file():
        gt.obj_solid = _try(gt, "obj_solid_mesh", lambda: load_mesh(solid, min_extent_m=MIN_EXTENT_M["obj"]))
    if ann is None:
        why = index.conflicts.get(id, f"{ann_path}: no annotation with file_name {id!r}")
        for item in ("joints", "center", "corners"):
            gt.problems[item] = why
        return gt
    gt.joints = _try(gt, "joints", lambda: _positions(ann, "hand_joints_3d", (21, 3), ann_path))
    gt.center = _try(gt, "center", lambda: _positions(ann, "obj_center_3d", (3,), ann_path))
    gt.corners = _try(gt, "corners", lambda: _positions(ann, "obj_corners_3d", (8, 3), ann_path))
    return gt


def _mesh_file(pred_dir: Path, id: str, part: str) -> tuple[Path, list[Path]]:
    """The first existing ``sdf_mesh/ID_part`` file with a known suffix (``.ply`` if none),
    and the other existing ones (ignored)."""
    found = [pred_dir / "sdf_mesh" / f"{id}_{part}{suffix}" for suffix in MESH_SUFFIXES]
    found = [p for p in found if p.is_file()]
    if not found:
        return pred_dir / "sdf_mesh" / f"{id}_{part}{MESH_SUFFIXES[0]}", []
    return found[0], found[1:]


def _load_pred_mesh(pred: Sample, root: Path, id: str, part: str) -> Mesh | None:
    """Load ``sdf_mesh/ID_part.*``; several files for one mesh: the first used, a warning."""
    path, ignored = _mesh_file(root, id, part)
    mesh = _try(pred, f"{part}_mesh", lambda: load_mesh(path, min_extent_m=MIN_EXTENT_M[part]))
    if ignored and mesh is not None:
        pred.problems[f"{part}_mesh"] = (f"warning: used {path.name}, ignored "
                                         f"{', '.join(p.name for p in ignored)}")
    return mesh


def load_prediction(pred_dir: str | Path, id: str) -> Sample:
    """Load whatever the prediction directory holds for ``id`` (problems recorded)."""
    root = Path(pred_dir)
    pred = Sample()
    pred.hand = _load_pred_mesh(pred, root, id, "hand")
    pred.obj = _load_pred_mesh(pred, root, id, "obj")
    hand_path = root / "hand_pose" / f"{id}.json"
    pred.joints = _try(pred, "joints",
                       lambda: _positions(read_json(hand_path), "joints", (21, 3), hand_path))
    obj_path = root / "obj_pose" / f"{id}.json"
    data = _try(pred, "center", lambda: read_json(obj_path))
    if data is None:
        pred.problems["corners"] = pred.problems["center"]
        return pred
    pred.center = _try(pred, "center", lambda: _positions(data, "center", (3,), obj_path))
    if isinstance(data, dict) and "corners" not in data:
        pred.problems["corners"] = "missing"  # optional: corners are not always predicted
    else:
        pred.corners = _try(pred, "corners", lambda: _positions(data, "corners", (8, 3), obj_path))
    return pred


def prediction_ids(pred_dir: str | Path) -> set[str]:
    """Every id that has at least one prediction file under ``pred_dir``."""
    root = Path(pred_dir)
    ids: set[str] = set()
    mesh_dir = root / "sdf_mesh"
    if mesh_dir.is_dir():
        for path in mesh_dir.iterdir():
            if path.suffix.lower() in MESH_SUFFIXES and not path.name.startswith("."):
                for part in ("_hand", "_obj"):
                    if path.stem.endswith(part):
                        ids.add(path.stem[: -len(part)])
    for sub in ("hand_pose", "obj_pose"):
        if (root / sub).is_dir():
            ids.update(p.stem for p in (root / sub).glob("*.json") if not p.name.startswith("."))
    return ids
