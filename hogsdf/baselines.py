"""Simple baselines for the bundled model, written as prediction directories.

Each baseline re-uses a gSDF prediction directory's joints and object centre (so it is
exactly as good at pose as the model) and replaces the SDF meshes by a shape that needs no
SDF at all; scoring both with ``hoeval score`` tells what the SDF decoders add:

* ``mean`` hand: the vertex-wise mean of the training hand meshes, wrist-relative, camera
  frame, placed at the predicted wrist (shape and orientation of the average training hand);
* ``ik`` hand: the MANO template posed by inverse kinematics from the predicted joints
  (template betas, twist-free rotations, :func:`hogsdf.kinematics.inverse_kinematics`),
  translated onto the predicted wrist;
* object: a sphere of the mean training object radius at the predicted centre.

The training statistics come from a ``hoprep export-gt`` of the training split.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import trimesh

from hoprep.errors import InputError
from hoprep.io import write_bytes_atomic, write_json_atomic
from hogsdf.kinematics import TorchMano, inverse_kinematics
from hoeval.io import load_gt_sample, read_gt_index

HAND_BASELINES = ("mean", "ik")


def training_shapes(train_gt_dir: str | Path) -> dict:
    """Mean training hand and object size from a GT export of the training split.

    Returns
    -------
    dict: ``hand_offsets`` (778, 3) float64, mean of the hand vertices minus the wrist joint
    (camera axes, metres); ``obj_radius_m`` float, the mean over objects of the mean distance
    of the surface vertices from ``obj_center_3d``; ``n`` the number of pairs used.
    """
    index = read_gt_index(train_gt_dir)
    offsets, radii = [], []
    for id in index.ids:
        gt = load_gt_sample(index, id)
        if gt.hand is not None and gt.joints is not None and len(gt.hand.vertices) == 778:
            offsets.append(gt.hand.vertices - gt.joints[0])
        if gt.obj is not None and gt.center is not None:
            radii.append(np.linalg.norm(gt.obj.vertices - gt.center, axis=1).mean())
    if not offsets or not radii:
        raise InputError(Path(train_gt_dir), "no usable hand and object meshes for the baseline statistics")
    return {"hand_offsets": np.mean(offsets, 0), "obj_radius_m": float(np.mean(radii)), "n": len(offsets)}


def _read_pose(pred_dir: Path, id: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        joints = np.asarray(json.loads((pred_dir / "hand_pose" / f"{id}.json").read_text())["joints"], float)
        center = np.asarray(json.loads((pred_dir / "obj_pose" / f"{id}.json").read_text())["center"], float)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(pred_dir / "hand_pose" / f"{id}.json", f"unreadable predicted pose ({exc})") from exc
    if joints.shape != (21, 3) or center.shape != (3,):
        raise InputError(pred_dir / "hand_pose" / f"{id}.json", "joints must be 21 x 3 and the centre 3 values")
    return joints, center


def ik_hand(mano, joints: np.ndarray) -> np.ndarray:
    """(778, 3) template vertices posed by IK from ``joints`` (21, 3), wrist on the wrist."""
    j = torch.as_tensor(joints, dtype=torch.float32)[None]
    with torch.no_grad():
        out = mano(inverse_kinematics(mano, j))
    v = out["vertices"][0] - out["joints"][0, :1] + j[0, :1]
    return v.double().numpy()


def write_baseline(pred_dir: str | Path, out_dir: str | Path, train_gt_dir: str | Path,
                   hand: str = "ik", mano_root=None) -> int:
    """Write a baseline prediction directory from a gSDF one; return the number of samples.

    Parameters
    ----------
    pred_dir : a ``hogsdf predict`` output (its ``hand_pose`` and ``obj_pose`` are used).
    out_dir : the baseline's prediction directory (same layout).
    train_gt_dir : ``hoprep export-gt`` of the training split (mean hand, mean object radius).
    hand : ``ik`` or ``mean`` (see the module docstring).
    """
    from hoprep.mano import mano_model

    if hand not in HAND_BASELINES:
        raise ValueError(f"hand baseline must be one of {HAND_BASELINES}, got {hand!r}")
    pred_dir, out_dir = Path(pred_dir), Path(out_dir)
    stats = training_shapes(train_gt_dir)
    model = mano_model(mano_root, side="right")
    mano, faces = TorchMano(model), np.asarray(model.faces_closed)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=stats["obj_radius_m"])
    ids = sorted(p.stem for p in (pred_dir / "hand_pose").glob("*.json"))
    for id in ids:
        joints, center = _read_pose(pred_dir, id)
        verts = ik_hand(mano, joints) if hand == "ik" else stats["hand_offsets"] + joints[0]
        write_json_atomic(out_dir / "hand_pose" / f"{id}.json", {"joints": joints.tolist()})
        write_json_atomic(out_dir / "obj_pose" / f"{id}.json", {"center": center.tolist()})
        hand_mesh = trimesh.Trimesh(verts, faces, process=False)
        obj_mesh = trimesh.Trimesh(sphere.vertices + center, sphere.faces, process=False)
        write_bytes_atomic(out_dir / "sdf_mesh" / f"{id}_hand.ply", hand_mesh.export(file_type="ply"))
        write_bytes_atomic(out_dir / "sdf_mesh" / f"{id}_obj.ply", obj_mesh.export(file_type="ply"))
    write_json_atomic(out_dir / "failures.json", {}, indent=1)
    return len(ids)
