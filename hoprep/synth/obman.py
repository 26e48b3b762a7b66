"""The synthetic benchmark in the exact ObMan layout (docs/datasets-format.md#obman).

``generate(out_dir, num, ...)`` writes::

    DIR/{train,val,test}/rgb/<id>.jpg     256 x 256 RGB, ray-cast, Lambert-shaded
    DIR/{train,val,test}/segm/<id>.png    cv2 channels [full scene, hand only, object only]
    DIR/{train,val,test}/meta/<id>.pkl    ObMan meta dict (+ ``synth_*`` keys; ``synth_mano``
                                          names the MANO model, hoprep.mano.provenance)
    DIR/{train,val,test}/depth/<id>.png   only with ``depth=True`` (ObMan's encoding)
    DIR/ShapeNetCore.v2/<class_id>/<sample_id>/models/model_normalized.obj
    DIR/synth_info.json                   parameters, split counts, failures
    DIR/preview.png                       only with ``preview=True``

``<id>`` is an 8-digit frame index with gaps: every index i with i % 7 == 3 is skipped, as
ObMan deletes rejected renders. Splits get 70 / 10 / 20 % of ``num`` (at least one pair each
when ``num >= 3``). Objects come from a pool of ``num_objects`` shapes (pair g uses object
g % num_objects, rescaled by 0.9-1.1), as ObMan reuses ShapeNet models across grasps.

Frames: meta arrays are in the Blender camera frame (``CAM_EXTR`` maps them to OpenCV);
``hand_pose[:3]``/``hand_trans`` are the MANO global rotation and translation that give the
hand in the OpenCV camera frame (real ObMan stores GraspIt-frame values there).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from hoprep.errors import InputError
from hoprep.io import write_bytes_atomic, write_json_atomic
from hoprep.mano import face_part_labels, load_mano, resolve_mano_root
from hoprep.mano.provenance import PROVENANCE_KEY, model_identity
from hoprep.runner import Outcome, run_tasks
from hoprep.seeding import rng_for
from hoprep.synth import render as R
from hoprep.crop import project
from hoprep.synth.camera import CAM_EXTR, OBMAN_K, OBMAN_SIZE
from hoprep.synth.files import pickle_bytes, write_obj
from hoprep.synth.grasp import GraspOptions, mano_layer
from hoprep.synth.scene import make_grasp, place_in_view
from hoprep.synth.shapes import (OBMAN_SHAPES, face_parts, object_mesh, sample_obman_object,
                                 scale_description)

__all__ = ["SPLITS", "split_counts", "frame_index", "frame_position", "pair_ids", "generate",
           "SEGM_PALM", "SEGM_FINGERS", "SEGM_OBJECT", "model_path", "encode_depth"]

SPLITS = ("train", "val", "test")
SPLIT_SHARES = {"train": 0.7, "val": 0.1, "test": 0.2}
SEGM_PALM, SEGM_FINGERS, SEGM_OBJECT = 22, 24, 100   # ObMan pass indices (docs/datasets-format.md#obman-segmentation-and-depth)
MAX_EXTENT_M = 0.20   # largest object side after the per-pair rescaling
SKIPPED_RESIDUE = 3   # frame indices i with i % 7 == 3 are skipped (ObMan-like id gaps)


def split_counts(num: int) -> dict[str, int]:
    """Pairs per split: 70/10/20 % rounded, val and test at least 1 when ``num >= 3``."""
    if num < 1:
        raise InputError(None, f"num must be >= 1, got {num}")
    if num < 3:
        return {"train": num, "val": 0, "test": 0}
    val = max(1, round(SPLIT_SHARES["val"] * num))
    test = max(1, round(SPLIT_SHARES["test"] * num))
    return {"train": num - val - test, "val": val, "test": test}


def frame_index(position: int) -> int:
    """The ``position``-th kept frame index (0, 1, 2, 4, 5, 6, 7, 8, 9, 11, ...)."""
    block, r = divmod(int(position), 6)
    return 7 * block + (r if r < SKIPPED_RESIDUE else r + 1)


def frame_position(index: int) -> int:
    """Inverse of :func:`frame_index`."""
    block, o = divmod(int(index), 7)
    if o == SKIPPED_RESIDUE:
        raise ValueError(f"frame index {index} is one of the skipped ones")
    return 6 * block + (o if o < SKIPPED_RESIDUE else o - 1)


def pair_ids(num: int) -> list[str]:
    """Runner ids ``"<split>-<8-digit id>"`` of all pairs, in split order."""
    counts = split_counts(num)
    return [f"{s}-{frame_index(p):08d}" for s in SPLITS for p in range(counts[s])]


def model_path(class_id: str, sample_id: str) -> str:
    """ShapeNet-style path of an object mesh, relative to the dataset root."""
    return f"ShapeNetCore.v2/{class_id}/{sample_id}/models/model_normalized.obj"


@dataclass(frozen=True)
class _Config:
    out_dir: str
    seed: int
    mano_root: str
    num_objects: int
    offsets: tuple[int, int, int]   # global index of each split's first pair
    depth: bool
    opts: GraspOptions = field(default_factory=GraspOptions)


@lru_cache(maxsize=256)
def pool_object(seed: int, k: int) -> dict:
    """Object ``k`` of the pool: description (natural size), mesh, ids, unit-diagonal scale."""
    shapes = sorted(OBMAN_SHAPES)
    desc = sample_obman_object(rng_for(seed, f"synth/obman/object/{k}"), shapes[k % len(shapes)])
    verts, faces = object_mesh(desc)
    diag = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
    sample_id = hashlib.sha256(f"hoprep-synth-obman/{seed}/{k}".encode()).hexdigest()[:32]
    return {"desc": desc, "verts": verts, "faces": faces, "diag": diag, "sample_id": sample_id,
            "class_id": OBMAN_SHAPES[desc["shape"]]}


class ObmanTask:
    """One runner task per id: ``object-<k>`` writes pool object k as a unit-diagonal
    ``model_normalized.obj``; ``<split>-<id>`` builds and writes one pair. Pairs rebuild their
    object from the pool description, so the two kinds of ids can run in any order."""

    def __init__(self, cfg: _Config):
        self.cfg = cfg

    def outputs(self, id: str) -> list[Path]:
        kind, num = id.split("-")
        if kind == "object":
            obj = pool_object(self.cfg.seed, int(num))
            return [Path(self.cfg.out_dir) / model_path(obj["class_id"], obj["sample_id"])]
        root = Path(self.cfg.out_dir) / kind
        out = [root / "rgb" / f"{num}.jpg", root / "segm" / f"{num}.png",
               root / "meta" / f"{num}.pkl"]
        return out + ([root / "depth" / f"{num}.png"] if self.cfg.depth else [])

    def __call__(self, id: str) -> Outcome:
        kind, num = id.split("-")
        if kind == "object":
            obj = pool_object(self.cfg.seed, int(num))
            write_obj(self.outputs(id)[0], obj["verts"] / obj["diag"], obj["faces"])
            return Outcome(id=id)
        g = self.cfg.offsets[SPLITS.index(kind)] + frame_position(int(num))
        for path, data in zip(self.outputs(id), build_pair(self.cfg, kind, num, g)):
            write_bytes_atomic(path, data)
        return Outcome(id=id)


def build_pair(cfg: _Config, split: str, frame: str, g: int) -> list[bytes]:
    """The encoded files (rgb, segm, meta, [depth]) of pair number ``g``."""
    rng = rng_for(cfg.seed, f"synth/obman/{split}/{frame}")
    obj = pool_object(cfg.seed, g % cfg.num_objects)
    # Rescale by 0.9-1.1, keeping the object within the 20 cm of hand-held objects.
    extent = float((obj["verts"].max(axis=0) - obj["verts"].min(axis=0)).max())
    factor = min(float(rng.uniform(0.9, 1.1)), MAX_EXTENT_M / extent)
    desc = scale_description(obj["desc"], factor)
    rest_verts = obj["verts"] * factor
    root = Path(cfg.mano_root)
    grasp = make_grasp(rng, desc, rest_verts, root, "right", cfg.opts)
    obj_grasp = rest_verts @ grasp.obj_rot.T + grasp.obj_trans
    trans = place_in_view(rng, np.concatenate([grasp.verts, obj_grasp]), grasp.joints[9],
                          OBMAN_K, OBMAN_SIZE, OBMAN_SIZE)
    model, _ = mano_layer(root, "right")
    hand = (grasp.verts + trans, model.faces_closed)
    obj_mesh = (obj_grasp + trans, obj["faces"])
    images = render_pair(rng, hand, obj_mesh, face_part_labels(model)[:, 0],
                         face_parts(desc, rest_verts, obj["faces"]), len(desc["parts"]))
    scale = factor * obj["diag"]
    affine = np.eye(4)
    affine[:3, :3] = CAM_EXTR @ grasp.obj_rot * scale
    affine[:3, 3] = CAM_EXTR @ (grasp.obj_trans + trans)
    meta = {
        "coords_3d": (grasp.joints + trans) @ CAM_EXTR.T, "verts_3d": hand[0] @ CAM_EXTR.T,
        "coords_2d": project(OBMAN_K, grasp.joints + trans),
        "affine_transform": affine.astype(np.float32), "obj_scale": scale,
        "pca_pose": grasp.pca.astype(np.float64), "hand_pose": [float(v) for v in grasp.full_pose],
        "hand_global_rot": [float(v) for v in grasp.global_rot],
        "hand_trans": [float(v) for v in trans], "side": "right",
        "class_id": obj["class_id"], "sample_id": obj["sample_id"],
        "obj_path": model_path(obj["class_id"], obj["sample_id"]),
        "synth_object": desc, "synth_contact_mode": grasp.gap_mode,
        PROVENANCE_KEY: model_identity(model),
        "synth_contact_gap_target_m": grasp.gap_target_m, "synth_contact_gap_m": grasp.gap_m,
        **images["meta"],
    }
    meta["synth_rest_to_camera"] = np.eye(4)
    meta["synth_rest_to_camera"][:3, :3] = grasp.obj_rot
    meta["synth_rest_to_camera"][:3, 3] = grasp.obj_trans + trans
    for key in ("coords_3d", "verts_3d", "coords_2d"):
        meta[key] = meta[key].astype(np.float32)
    files = [R.encode_jpg(images["rgb"]), R.encode_png(images["segm"]), pickle_bytes(meta)]
    return files + ([R.encode_png(images["depth"])] if cfg.depth else [])


def render_pair(rng: np.random.Generator, hand: tuple, obj: tuple, hand_coarse: np.ndarray,
                obj_parts: np.ndarray, n_parts: int) -> dict:
    """Ray-cast the full scene, the hand alone and the object alone (OpenCV camera frame).

    Returns ``{"rgb": (256,256,3) uint8, "segm": (256,256,3) uint8 [full, hand, obj],
    "depth": (256,256,3) uint8, "meta": depth ranges and obj_visibility_ratio}``.
    """
    size = OBMAN_SIZE
    full = R.cast([hand, obj], OBMAN_K, size, size)
    hand_only = R.cast([hand], OBMAN_K, size, size)
    obj_only = R.cast([obj], OBMAN_K, size, size)
    hand_lab = np.where(hand_coarse == 0, SEGM_PALM, SEGM_FINGERS).astype(np.uint8)

    def hand_labels(h: R.Hits, hand_id: int) -> np.ndarray:
        on = h.mesh_id == hand_id
        return np.where(on, hand_lab[np.where(on, h.tri_id, 0)], 0).astype(np.uint8)

    seg_full = hand_labels(full, 0)
    seg_full[full.mesh_id == 1] = SEGM_OBJECT
    seg_obj = np.where(obj_only.mesh_id == 0, SEGM_OBJECT, 0).astype(np.uint8)
    segm = np.stack([seg_full, hand_labels(hand_only, 0), seg_obj], axis=2)
    colours = [R.hand_face_colours(rng, hand_coarse), R.part_face_colours(rng, obj_parts, n_parts)]
    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.9, -0.2), -1.0])
    rgb = R.shade(full, [hand, obj], colours, OBMAN_K, light, R.noise_background(rng, size, size))
    meta, depth = {}, []
    for prefix, hits in (("", full), ("hand_", hand_only), ("obj_", obj_only)):
        img, d_min, d_max = encode_depth(hits.depth)
        depth.append(img)
        # ObMan stores the ranges under swapped names (docs/datasets-format.md#obman-segmentation-and-depth): *_min holds the max.
        meta[f"{prefix}depth_min"], meta[f"{prefix}depth_max"] = d_max, d_min
    n_obj = int((obj_only.mesh_id == 0).sum())
    meta["obj_visibility_ratio"] = float((full.mesh_id == 1).sum() / n_obj) if n_obj else 0.0
    return {"rgb": rgb, "segm": segm, "depth": np.stack(depth, axis=2), "meta": meta}


def encode_depth(depth: np.ndarray) -> tuple[np.ndarray, float, float]:
    """ObMan depth channel: 0 = no surface, else ``254*(d-min)/(max-min)+1`` rounded.

    Returns ``(uint8 image, true min, true max)`` in metres (0, 0 when nothing is hit).
    """
    hit = depth > 0
    if not hit.any():
        return np.zeros(depth.shape, np.uint8), 0.0, 0.0
    lo, hi = float(depth[hit].min()), float(depth[hit].max())
    span = hi - lo if hi > lo else 1.0
    img = np.where(hit, np.round(254.0 * (depth - lo) / span + 1.0), 0.0)
    return img.astype(np.uint8), lo, hi


def generate(out_dir, num: int, seed: int = 0, workers: int = 1, mano_root=None,
             preview: bool = False, depth: bool = False, num_objects: int | None = None,
             options: GraspOptions | None = None, progress: bool = True) -> dict:
    """Write a synthetic ObMan-layout dataset of ``num`` pairs (module docstring).

    Parameters
    ----------
    out_dir : path
        Dataset root (created).
    num : int
        Total pairs over train/val/test (:func:`split_counts`).
    seed : int
        Same seed, same bytes (per-pair streams ``rng_for(seed, "synth/obman/<split>/<id>")``).
    workers : int
        Processes (a tqdm bar shows progress).
    mano_root : path or None
        Directory with MANO_RIGHT.pkl; None uses the license-free stand-in.
    preview : bool
        Also write ``preview.png`` (images, masks and 2-D joints of a few pairs).
    depth : bool
        Also write ``depth/<id>.png``.
    num_objects : int or None
        Size of the object pool; default ``min(num, 200)``.
    options : GraspOptions or None
        Contact-gap shares and ranges, pose sampling.

    Returns
    -------
    dict
        The content of ``synth_info.json``.
    """
    out = Path(out_dir)
    counts = split_counts(num)
    root = resolve_mano_root(mano_root)
    load_mano(root, "right")   # a missing or broken model fails here, naming the file
    n_obj = int(num_objects) if num_objects else min(num, 200)
    if n_obj < 1:
        raise InputError(None, f"num_objects must be >= 1, got {num_objects}")
    offsets = (0, counts["train"], counts["train"] + counts["val"])
    cfg = _Config(str(out), int(seed), str(root), n_obj, offsets, bool(depth),
                  options or GraspOptions())
    ids = [f"object-{k:05d}" for k in range(n_obj)] + pair_ids(num)
    run = run_tasks(ObmanTask(cfg), ids, workers=workers, progress=progress, desc="obman")
    failures = run.to_json()["failures"]
    written = sum(o.status == "ok" for o in run.outcomes if not o.id.startswith("object-"))
    info = {"generator": "hoprep synth obman", "seed": int(seed), "num": int(num),
            "splits": counts, "num_objects": n_obj, "depth": bool(depth),
            "mano_right_sha256": _sha256(root / "MANO_RIGHT.pkl"),
            "options": asdict(cfg.opts), "failures": failures, "written": written}
    write_json_atomic(out / "synth_info.json", info, indent=1)
    if preview:
        from hoprep.synth.preview import obman_preview
        obman_preview(out, out / "preview.png")
    return info


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
