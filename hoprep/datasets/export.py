"""Ground-truth export: records -> gSDF's tree under ``OUT`` (read by gSDF's evaluation and ``hoeval score``).

In gSDF's layout (:mod:`hoprep.layout`): the test meshes (camera frame, metres) at
``data/STAGE/mesh_hand/ID.obj`` and ``mesh_obj/ID.obj`` (DexYCB: ``data/mesh_data/...``),
the COCO-style annotations ``DATASET_STAGE.json`` (docs/sample-format.md#annotations) and gSDF's split
file ``splits/STAGE_TAG.json``; our index in ``hoprep/DATASET_STAGE/``: ``gt_info.json``
(paths relative to it; its ``export_state`` is ``complete`` only once every other file is
written), ``gt_ids.json`` and ``gt_failures.json``; and the links to the
dataset's images where gSDF's test loader reads them (:func:`hoprep.layout.link_dataset`).
:func:`build_annotation` is the one place that turns a record into an annotation dict; the
SDF-sample pipeline reuses it and adds its own fields (``sdf_scale``, ``sdf_offset``, crop).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from tqdm import tqdm

import hoprep
from hoprep import crop
from hoprep.constants import GT_EXPORT_COMPLETE, GT_EXPORT_IN_PROGRESS, MAX_DATASET_EXTENT_M
from hoprep.datasets.base import Dataset
from hoprep.datasets.files import units_problem
from hoprep.geometry import obj_bytes
from hoprep.datasets.record import Record
from hoprep.errors import InputError
from hoprep.io import remove_stale_temps, write_bytes_atomic, write_json_atomic
from hoprep.layout import Layout, claim_shared, link_dataset, write_split_file

#: gSDF's integer hand side (its ObMan loader sets ``hand_side = 1`` for the right hand).
HAND_SIDE_CODE = {"right": 1, "left": 0}


def record_bbox(record: Record) -> np.ndarray:
    """The annotation box ``[x0, y0, w, h]`` in pixels, as gSDF computes it per dataset.

    ObMan: the whole 256 x 256 image. DexYCB (and any dataset whose images are cropped around
    the pair): the box around the 21 joints and the 8 projected object corners, 10 px margin,
    then gSDF's ``process_bbox`` (square, x1.25), docs/datasets-format.md#dexycb-in-gsdf.
    """
    if record.dataset == "obman":
        height, width = record.image_size
        return np.array([0.0, 0.0, float(width), float(height)])
    corners_2d = crop.project(record.cam_K, record.obj_corners_3d)
    return crop.process_bbox(crop.hand_object_bbox(record.joints_2d, corners_2d))


def build_annotation(record: Record) -> dict[str, Any]:
    """The COCO-style annotation dict of one record (JSON-ready: lists and numbers).

    Keys: ``id``, ``image_id`` (the integer index), ``file_name`` (the id string), ``bbox``
    [x0, y0, w, h] px, ``fx, fy, cx, cy`` px, ``hand_joints_3d`` (21x3 m), ``hand_joints_2d``
    (21x2 px), ``hand_poses`` (48 axis-angle, camera-frame global rotation), ``hand_shapes``
    (10), ``hand_trans`` (3 m, or null), ``hand_side`` (1 right, 0 left), ``obj_transform``
    (4x4), ``obj_center_3d`` (3 m), ``obj_corners_3d`` (8x3 m), ``obj_rest_corners_3d`` (8x3 m),
    ``image_size`` [h, w] px; DexYCB adds ``ycb_id``.
    """
    K = record.cam_K
    ann: dict[str, Any] = {
        "id": int(record.index), "image_id": int(record.index), "file_name": record.id,
        "bbox": record_bbox(record).tolist(),
        "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
        "hand_joints_3d": record.joints_3d.tolist(), "hand_joints_2d": record.joints_2d.tolist(),
        "hand_poses": record.hand_pose.tolist(), "hand_shapes": record.hand_shape.tolist(),
        "hand_trans": None if record.hand_trans is None else record.hand_trans.tolist(),
        "hand_side": HAND_SIDE_CODE[record.hand_side],
        "obj_transform": record.obj_transform.tolist(),
        "obj_center_3d": record.obj_center_3d.tolist(),
        "obj_corners_3d": record.obj_corners_3d.tolist(),
        "obj_rest_corners_3d": record.obj_rest_corners_3d.tolist(),
        "image_size": [int(record.image_size[0]), int(record.image_size[1])],
    }
    if "ycb_id" in record.extra:
        ann["ycb_id"] = int(record.extra["ycb_id"])
    return ann


def build_image(record: Record) -> dict[str, Any]:
    """The COCO image entry: ``{id, file_name, height, width}``."""
    return {"id": int(record.index), "file_name": record.id,
            "height": int(record.image_size[0]), "width": int(record.image_size[1])}


def export_ground_truth(dataset: Dataset, out_dir: str | Path, progress: bool = True,
                        object_repair=None) -> dict[str, Any]:
    """Write the ground truth of ``dataset`` (one split) into gSDF's tree under ``out_dir``.

    Every file is written atomically; a sample that cannot be read is reported on stderr (one
    line naming the file), left out, and listed in ``gt_failures.json``. With
    ``object_repair`` (a :class:`hoprep.geometry.repair.RepairOptions` other than ``none``),
    each object model that the double-sided test rejects is repaired as ``build-sdf-samples``
    does, its repaired mesh written to ``mesh_obj_solid/ID.obj`` (listed in the index; hoeval's
    inside tests use it) and its record to the annotation's ``object_repair``. DexYCB's
    ``mesh_data`` is shared across setups: a mesh already there with the same bytes is left
    alone, and one recorded by another run with other bytes is never overwritten.

    The index ``gt_info.json`` says whether the export is whole: before the first mesh is
    written it is replaced by one whose ``export_state`` is ``"in progress"``
    (:data:`hoprep.constants.GT_EXPORT_IN_PROGRESS`), which ``hoeval`` refuses, and only its
    last write, after every other file, makes it ``"complete"``. A killed export (a re-export
    over an earlier one leaves meshes of both) is therefore never scored.

    Returns
    -------
    dict
        The ``gt_info.json`` content (with ``n_samples``, ``n_failures``, ``skipped``).

    Raises
    ------
    InputError
        When not one sample can be exported (the listing holds none, or every listed sample
        is unreadable, refused or left out), naming the listing; nothing is written then, so
        an earlier export stays whole.
    """
    layout = Layout.of(out_dir, dataset.name, dataset.split, dataset.options)
    _remove_stale(layout)
    images, annotations, ids = [], [], []
    solids = None
    if object_repair is not None and object_repair.repairs:
        from hoprep.pipeline.object_cache import RepairedObjects
        solids = RepairedObjects(object_repair)

    def report(sid: str, message: str) -> None:
        tqdm.write(f"hoprep export-gt: skipped {sid}: {message}", file=sys.stderr)

    # The bar counts written samples out of the candidates (failures and skips never tick).
    bar = tqdm(dataset.iter_records(on_error=report), total=dataset.num_candidates(),
               desc=f"export {dataset.name} {dataset.split}", unit="sample", disable=not progress)
    for record in bar:
        if (problem := units_problem(record, MAX_DATASET_EXTENT_M)) is not None:
            dataset.failures[record.id] = problem  # the same units check as build-sdf-samples
            report(record.id, problem)
            continue
        if not ids:  # nothing of an earlier export changes before this
            write_json_atomic(layout.extras / "gt_info.json", _index_head(dataset, layout)
                              | {"export_state": GT_EXPORT_IN_PROGRESS}, indent=1)
        for path, data in _sample_files(layout, record):
            _write_mesh(layout, record.id, path, data)
        images.append(build_image(record))
        annotations.append(build_annotation(record))
        repaired = None if solids is None else solids.of(record)
        if repaired is not None:
            if repaired[0] is not None:
                _write_mesh(layout, record.id, layout.mesh_dir("mesh_obj_solid") / f"{record.id}.obj",
                            obj_bytes(repaired[0], repaired[1]))
            annotations[-1]["object_repair"] = repaired[2]
        ids.append(record.id)
    if not ids:
        raise _nothing_to_export(dataset)
    write_json_atomic(layout.annotations, {"images": images, "annotations": annotations})
    split_file = write_split_file(layout, [a["id"] for a in annotations])
    extras = layout.extras
    write_json_atomic(extras / "gt_ids.json", sorted(ids))
    write_json_atomic(extras / "gt_failures.json", dict(sorted(dataset.failures.items())), indent=1)
    # the GT index (hoeval.io.read_gt_index) names gSDF's files relative to itself

    def rel(path: Path) -> str:
        return os.path.relpath(path, extras)

    info = {**_index_head(dataset, layout), "annotations": rel(layout.annotations),
            "ids": "gt_ids.json", **{folder: rel(layout.mesh_dir(folder)) for folder in MESH_FOLDERS},
            "split_file": rel(split_file), "failures": "gt_failures.json",
            "n_samples": len(ids), "n_failures": len(dataset.failures),
            "skipped": dict(sorted(dataset.skipped.items())), "options": dataset.options,
            # What the GT is made of (hoeval's report says so next to published rows).
            "synthetic": (dataset.root / "synth_info.json").is_file(),
            "hand_model": _hand_model(dataset.options)}
    if solids is not None:
        info.update(mesh_obj_solid=rel(layout.mesh_dir("mesh_obj_solid")), object_repair=solids.summary())
    link_dataset(layout, dataset.root)  # gSDF's test loader reads the images through these
    info["export_state"] = GT_EXPORT_COMPLETE  # the last write: the export is whole
    write_json_atomic(extras / "gt_info.json", info, indent=1)
    return info


#: The mesh folders of the export (``Layout.mesh_dir``), each with the record's mesh it holds.
MESH_FOLDERS = {"mesh_hand": lambda r: (r.hand_verts, r.hand_faces),
                "mesh_obj": lambda r: (r.obj_verts, r.obj_faces)}


def _sample_files(layout: Layout, record: Record) -> Iterator[tuple[Path, bytes]]:
    """The files of one sample: ``(path, bytes)`` for each of :data:`MESH_FOLDERS`."""
    for folder, mesh in MESH_FOLDERS.items():
        yield layout.mesh_dir(folder) / f"{record.id}.obj", obj_bytes(*mesh(record))


def _index_head(dataset: Dataset, layout: Layout) -> dict[str, Any]:
    """What ``gt_info.json`` says of the export in every state: which dataset, split and stage."""
    return {"dataset": dataset.name, "split": dataset.split, "setup": layout.setup,
            "stage": layout.stage, "version": hoprep.__version__}


def _nothing_to_export(dataset: Dataset) -> InputError:
    """The error of a split without one exportable sample, naming its listing."""
    listed = len(dataset.failures) + sum(dataset.skipped.values())
    where = f"no sample of the {dataset.split} split to export"
    if not listed:
        problem = f"lists no sample: {where}"
    else:
        left_out = ", ".join(f"{k} {v}" for k, v in sorted(dataset.skipped.items())) or "none"
        problem = (f"{where}: of {listed} listed, {len(dataset.failures)} unreadable or refused "
                   f"(the lines above), left out by selection: {left_out}")
    return InputError(dataset._listing_source(), f"{problem}; nothing was written (an earlier "
                                                  "export there is kept)")


def _remove_stale(layout: Layout) -> None:
    """At the start: drop the temporaries killed runs left in the folders the export writes.

    Those of the annotations (``OUT``), the split files, the extras and the mesh folders
    (:func:`hoprep.io.remove_stale_temps`: only a dead process's of this host).
    """
    for d in (layout.annotations.parent, layout.split_file(0).parent, layout.extras,
              *(layout.mesh_dir(folder) for folder in MESH_FOLDERS)):
        remove_stale_temps(d)


def _write_mesh(layout: Layout, id: str, path: Path, data: bytes) -> None:
    if layout.shared:
        claim_shared(layout, id, path, lambda p: p.read_bytes() == data,
                     lambda: write_bytes_atomic(path, data))
    else:
        write_bytes_atomic(path, data)


def _hand_model(options: dict) -> str | None:
    """``stand-in`` when the hands come from the license-free stand-in, ``mano`` otherwise."""
    if "mano_root" not in options:
        return None
    if options["mano_root"] is None:
        return "stand-in"
    from hoprep.mano import resolve_mano_root
    from hoprep.mano.standin import standin_pickle_bytes
    right = resolve_mano_root(options["mano_root"]) / "MANO_RIGHT.pkl"
    same = right.is_file() and right.read_bytes() == standin_pickle_bytes("right")
    return "stand-in" if same else "mano"
