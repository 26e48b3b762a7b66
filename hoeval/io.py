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
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
import trimesh

from hoprep.constants import MAX_SCORED_EXTENT_M
from hoprep.datasets.files import check_mesh, get_array, read_obj, require_file
from hoprep.errors import InputError
from hoprep.geometry._arrays import bounds

__all__ = ["Mesh", "Sample", "GtIndex", "find_gt_info", "read_gt_index", "load_mesh", "load_gt_sample",
           "load_prediction", "prediction_ids", "MESH_SUFFIXES", "MAX_EXTENT_M"]

MESH_SUFFIXES = (".ply", ".obj", ".glb")
# A hand or a hand-held object spans well under a metre; a larger box means millimetres
# (hoprep.constants.MAX_SCORED_EXTENT_M says why this differs from the pipeline's limit).
MAX_EXTENT_M = MAX_SCORED_EXTENT_M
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

    def mesh_dir(self, part: str) -> Path:
        found = self.hand_dir if part == "mesh_hand" else self.obj_dir
        return found if found is not None else self.root / part


def _read_json(path: Path):
    path = require_file(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"not readable JSON ({exc})") from exc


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
        return json.loads(info_path.read_text(encoding="utf-8")).get("split")
    except (OSError, ValueError, AttributeError):
        return None


def read_gt_index(gt_dir: str | Path) -> GtIndex:
    """Read ``gt_info.json``, the id list and the annotations of a GT export.

    ``gt_dir`` is gSDF's tree written by ``hoprep export-gt`` (with one export; else its
    ``hoprep/DATASET_STAGE`` folder) or a flat GT folder.

    Raises
    ------
    InputError
        When a metadata file is missing or malformed (this stops the run: without it there
        is nothing to score against).
    """
    info_path = find_gt_info(gt_dir)
    root = info_path.parent
    info = _read_json(info_path)
    if not isinstance(info, dict):
        raise InputError(root / "gt_info.json", "expected a JSON object")
    ids_path = root / info.get("ids", "ids.json")
    ids = _read_json(ids_path)
    if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
        raise InputError(ids_path, "expected a JSON list of id strings")
    ann_path = root / info.get("annotations", "annotations.json")
    coco = _read_json(ann_path)
    if not isinstance(coco, dict) or not isinstance(coco.get("annotations"), list):
        raise InputError(ann_path, "expected a COCO-style object with an 'annotations' list")
    by_id, conflicts = _annotations_by_id(coco["annotations"], ann_path)
    return GtIndex(root, str(info.get("dataset", "")), str(info.get("split", "")),
                   tuple(sorted(set(ids))), by_id, conflicts, ids_path,
                   hand_dir=root / info.get("mesh_hand", "mesh_hand"),
                   obj_dir=root / info.get("mesh_obj", "mesh_obj"), annotations_path=ann_path)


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


def _read_plain_obj(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of an OBJ holding only ``v x y z`` then ``f a b c`` lines, else None.

    That is what ``hoprep export-gt`` writes (hoprep.datasets.files.write_obj). A compiled
    pass checks the layout line by line (a tag, exactly three fields of number characters,
    every ``v`` line before the first ``f`` line), and a second one converts the numbers
    (:func:`_parse_plain_obj`); a number it cannot convert exactly sends the file to numpy's
    conversion, one call per section. About 4x faster than splitting the file into Python
    tokens, which was 2.5x faster than trimesh's per-line regular expressions on a 100k-face
    object, and the same numbers (correctly rounded decimal-to-double conversion, as
    ``float()``). Anything else (normals,
    texture coordinates, ``a/b/c`` faces, quads, comments, blank lines, negative indices,
    CRLF line ends) returns None and goes to trimesh.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    raw = np.frombuffer(data, dtype=np.uint8)
    n_v, n_f, split = _plain_obj_layout(raw)
    if n_v <= 0 or n_f <= 0:
        return None
    verts, faces, exact = _parse_plain_obj(raw, n_v, n_f)
    if exact:
        return (verts, faces) if faces.min() >= 0 else None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns (does not raise) on an unparsable field
        try:
            verts = np.fromstring(data[:split].replace(b"v", b" "), dtype=np.float64, sep=" ")
            faces = np.fromstring(data[split:].replace(b"f", b" "), dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if len(verts) != 3 * n_v or len(faces) != 3 * n_f:
        return None
    faces = faces.reshape(-1, 3) - 1
    return (verts.reshape(-1, 3), faces) if faces.min() >= 0 else None


@numba.njit(cache=True)
def _plain_obj_layout(data: np.ndarray) -> tuple[int, int, int]:
    """``(vertex lines, face lines, byte offset of the first face line)``, or -1s.

    Accepted: lines ``v F F F`` (F: characters of a decimal number) and then ``f I I I`` (I:
    digits), fields separated by spaces, every line ended by a newline.
    """
    n, i = data.shape[0], 0
    n_v = n_f = 0
    split = -1
    while i < n:
        tag = data[i]
        if tag == 118:                               # "v"
            if n_f:
                return -1, -1, -1                    # a vertex after the first face
            n_v += 1
        elif tag == 102:                             # "f"
            if not n_f:
                split = i
            n_f += 1
        else:
            return -1, -1, -1
        i += 1
        fields = 0
        while i < n and data[i] != 10:               # up to the newline
            if data[i] != 32:
                return -1, -1, -1
            while i < n and data[i] == 32:
                i += 1
            if i >= n or data[i] == 10:
                break                                # trailing spaces
            fields += 1
            while i < n and data[i] != 32 and data[i] != 10:
                c = data[i]
                digit = 48 <= c <= 57
                if not (digit or (tag == 118 and (c == 46 or c == 43 or c == 45 or c == 101
                                                  or c == 69))):      # . + - e E
                    return -1, -1, -1
                i += 1
        if fields != 3 or i >= n:                    # three fields, and a newline
            return -1, -1, -1
        i += 1
    return n_v, n_f, split


# Powers of ten exactly representable in float64 (5**22 < 2**53).
_EXACT_POW10 = np.array([float(10 ** k) for k in range(23)])


@numba.njit(cache=True)
def _parse_plain_obj(data: np.ndarray, n_v: int, n_f: int):
    """Convert the fields of a file :func:`_plain_obj_layout` accepted: ``(verts, faces, exact)``.

    A decimal ``[sign] digits [. digits] [(e|E) [sign] digits]`` with at most 15 significant
    digits and a power of ten within 10**±22 is ``m * 10**k`` or ``m / 10**-k`` with both
    operands exact doubles, so the one IEEE operation rounds correctly (Clinger's fast
    path): the double ``float()`` would give. Any other field (more digits, a larger
    exponent, a malformed number) returns ``exact = False``.
    """
    verts = np.empty((n_v, 3))
    faces = np.empty((n_f, 3), dtype=np.int64)
    n, i = data.shape[0], 0
    for row in range(n_v + n_f):
        i += 1                                       # the tag
        for col in range(3):
            while data[i] == 32:
                i += 1
            if row < n_v:
                negative = data[i] == 45
                if data[i] == 45 or data[i] == 43:
                    i += 1
                mantissa, digits, scale, seen_digit, seen_point = 0, 0, 0, False, False
                while i < n and (48 <= data[i] <= 57 or data[i] == 46):
                    if data[i] == 46:
                        if seen_point:
                            return verts, faces, False
                        seen_point = True
                    else:
                        seen_digit = True
                        if mantissa or data[i] != 48:
                            digits += 1
                            if digits > 15:
                                return verts, faces, False
                            mantissa = mantissa * 10 + (data[i] - 48)
                        if seen_point:
                            scale -= 1
                    i += 1
                if not seen_digit:
                    return verts, faces, False
                if i < n and (data[i] == 101 or data[i] == 69):
                    i += 1
                    exp_negative = data[i] == 45
                    if data[i] == 45 or data[i] == 43:
                        i += 1
                    exponent, exp_digits = 0, 0
                    while i < n and 48 <= data[i] <= 57:
                        exponent = min(exponent * 10 + (data[i] - 48), 10000)
                        exp_digits += 1
                        i += 1
                    if exp_digits == 0:
                        return verts, faces, False
                    scale += -exponent if exp_negative else exponent
                if i < n and data[i] != 32 and data[i] != 10:
                    return verts, faces, False       # e.g. a sign inside the number
                if mantissa == 0:
                    value = 0.0
                elif scale >= 0:
                    if scale > 22:
                        return verts, faces, False
                    value = float(mantissa) * _EXACT_POW10[scale]
                else:
                    if scale < -22:
                        return verts, faces, False
                    value = float(mantissa) / _EXACT_POW10[-scale]
                verts[row, col] = -value if negative else value
            else:
                index = 0
                while i < n and 48 <= data[i] <= 57:
                    index = min(index * 10 + (data[i] - 48), 1 << 40)
                    i += 1
                faces[row - n_v, col] = index - 1
        while data[i] != 10:                          # trailing spaces
            i += 1
        i += 1
    return verts, faces, True


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _read_plain_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of a binary PLY of triangles (what trimesh and gSDF write), else None.

    Accepted: ``format binary_little_endian`` or ``binary_big_endian``, an ``element vertex``
    of scalar properties including x, y and z, then an ``element face`` with the single
    property ``list <count> <index> vertex_indices`` (or ``vertex_index``), every count 3,
    and nothing after the faces. The arrays are read in place by numpy (about 10x faster
    than trimesh's loader, which also hashes them). Anything else (ASCII, quads, more
    elements, texture coordinates) returns None and goes to trimesh.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        return None
    lines = data[:end].decode("ascii", "replace").split("\n")[1:]
    order, elements = None, []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3:
            order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(words[1])
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
        else:
            return None
    if order is None or [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, n_v, v_props), (_, n_f, f_props) = elements
    try:
        v_dtype = np.dtype([(name, order + _PLY_TYPES[kind]) for kind, name in v_props])
        (kind, count_t, index_t, name), = f_props
        if kind != "list" or name not in ("vertex_indices", "vertex_index"):
            return None
        f_dtype = np.dtype([("n", order + _PLY_TYPES[count_t]),
                            ("i", order + _PLY_TYPES[index_t], 3)])
    except (KeyError, TypeError, ValueError):  # unknown type, a list vertex property, ...
        return None
    body = end + len(b"end_header\n")
    if not {"x", "y", "z"} <= set(v_dtype.names) or n_v == 0 or n_f == 0 \
            or len(data) != body + n_v * v_dtype.itemsize + n_f * f_dtype.itemsize:
        return None
    vertex = np.frombuffer(data, v_dtype, n_v, body)
    face = np.frombuffer(data, f_dtype, n_f, body + n_v * v_dtype.itemsize)
    if not np.all(face["n"] == 3):
        return None
    verts = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    return verts, face["i"].astype(np.int64)


def load_mesh(path: str | Path, max_extent_m: float = MAX_EXTENT_M) -> Mesh:
    """Load a triangle mesh (``.ply``, ``.obj``, ``.glb``; a scene is merged into one mesh).

    Raises
    ------
    InputError
        Missing, unreadable or empty file, non-finite vertices, bad faces, or a bounding box
        larger than ``max_extent_m`` (a mesh in millimetres).
    """
    path = require_file(path)
    try:
        plain = {".obj": _read_plain_obj, ".ply": _read_plain_ply}.get(
            path.suffix.lower(), lambda _: None)(path)
        if plain is not None:
            verts, faces = plain
        elif path.suffix.lower() == ".obj":
            # hoprep's OBJ reader: the file's v/f records in order, any text encoding (trimesh
            # guesses the encoding of a non-UTF-8 file with an optional package)
            verts, faces = read_obj(path)
        else:
            # process=False / maintain_order: the file's vertices, not merged, not reordered.
            tm = trimesh.load(path, force="mesh", process=False, maintain_order=True)
            verts, faces = np.asarray(tm.vertices), np.asarray(tm.faces)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types on bad files
        raise InputError(path, f"not a readable mesh ({type(exc).__name__}: {exc})") from exc
    if len(verts) == 0 or len(faces) == 0:
        raise InputError(path, "mesh is empty (no vertices or no faces)")
    verts, faces = check_mesh(verts, faces, path)
    lo, hi = bounds(verts)
    extent = float(np.max(hi - lo))
    if extent > max_extent_m:
        raise InputError(path, f"bounding box is {extent:.4g} m across (> {max_extent_m:g} m): "
                               "wrong units? meshes must be in metres, not millimetres")
    return Mesh(verts, faces)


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
    gt.hand = _try(gt, "hand_mesh", lambda: load_mesh(index.mesh_dir("mesh_hand") / f"{id}.obj"))
    gt.obj = _try(gt, "obj_mesh", lambda: load_mesh(index.mesh_dir("mesh_obj") / f"{id}.obj"))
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
    mesh = _try(pred, f"{part}_mesh", lambda: load_mesh(path))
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
                       lambda: _positions(_read_json(hand_path), "joints", (21, 3), hand_path))
    obj_path = root / "obj_pose" / f"{id}.json"
    data = _try(pred, "center", lambda: _read_json(obj_path))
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
