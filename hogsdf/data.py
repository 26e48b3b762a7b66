"""Reading a ``build-sdf-samples`` output (or a ground-truth export) for gSDF.

A data directory holds the COCO-style annotations (docs/sample-format.md#annotations), the images and,
for training, the HDF5 sample store (``hoprep.store``). One item is an image crop (with its
intrinsics), the hand joints, the object centre and, for training, points with their hand and
object signed distances in the network frame (:mod:`hogsdf.samples`).

Crops use ``hoprep.crop``'s affine crop and its exact intrinsics (``K_crop = A @ K``), so the
projection of camera-frame points lands where the warp moves them; 3-D targets stay in the
camera frame. The in-plane rotation augmentation turns the crop about its principal point and
the 3-D points, joints and centre about the optical axis by the same angle (exact when
fx = fy; the intrinsics are unchanged).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from hoprep import crop
from hoprep.errors import InputError
from hoprep.seeding import rng_for
from hogsdf import samples
from hogsdf.config import GsdfConfig

_IMAGE_DIRS = ("rgb", "images", "image", "color")
_IMAGE_EXTS = (".jpg", ".png", ".jpeg")


def find_file(root: Path, split: str, kind: str, explicit: str | Path | None = None) -> Path:
    """Locate the annotations json (``kind='json'``) or the sample store (``'h5'``) of a split.

    ``explicit`` wins. Otherwise, in ``root`` and its ``hoprep/*/`` folders (build-sdf-samples
    keeps the store there): the store ``sdf_SPLIT.h5`` (else the one ``*.h5`` naming the
    split, else the only ``*.h5``); the annotations: the ``*SPLIT*.json`` holding a COCO
    ``annotations`` list (gSDF's ``DATASET_STAGE.json``), else ``annotations.json`` (the
    older flat ground-truth export).
    """
    root = Path(root)
    if explicit is not None:
        p = Path(explicit)
        if not p.is_file():
            raise InputError(p, f"{'annotations' if kind == 'json' else 'sample store'} file not found")
        return p
    if kind == "h5":
        cands = sorted(root.glob("*.h5")) + sorted(root.glob("hoprep/*/*.h5"))
        named = [p for p in cands if p.name == f"sdf_{split}.h5"] or [p for p in cands if split in p.name]
        pick = named or (cands if len(cands) == 1 else [])
        if len(pick) != 1:
            raise InputError(root, f"cannot tell which file is the {split} sample store "
                                   f"(candidates: {[p.name for p in cands]}); pass --store")
        return pick[0]
    for p in sorted(root.glob(f"*{split}*.json")) + [root / "annotations.json"]:
        if p.is_file() and _is_coco(p):
            return p
    raise InputError(root, f"no COCO-style annotations for split {split!r} (looked for *{split}*.json "
                           "and annotations.json); pass --annotations")


def _is_coco(path: Path) -> bool:
    # Run summaries and id lists have no "annotations" key; parsing comes later, once.
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError):
        return False
    return text.lstrip().startswith("{") and '"annotations"' in text


def load_annotations(path: Path) -> dict[str, dict]:
    """COCO-style annotations -> ``{file_name: annotation merged with its image entry}``."""
    try:
        coco = json.loads(Path(path).read_text())
        images = {im["id"]: im for im in coco.get("images", [])}
        out = {}
        for ann in coco["annotations"]:
            merged = {**images.get(ann.get("image_id"), {}), **ann}
            name = str(merged.get("file_name", ann.get("id")))
            for key in ("hand_joints_3d", "obj_center_3d", "fx", "fy", "cx", "cy"):
                if key not in merged:
                    raise KeyError(key)
            out[Path(name).stem if "/" in name else name] = merged
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(path, f"not a usable COCO-style annotation file ({type(exc).__name__}: {exc})") from exc
    if not out:
        raise InputError(path, "no annotations")
    return out


def image_path(roots: list[Path], ann: dict, split: str) -> Path:
    """The image of an annotation: ``<root>[/<split>]/{rgb,images,...}/<file_name>.{jpg,png}``.

    ``roots`` are searched in order: build-sdf-samples writes DexYCB crops to
    ``OUT/hoprep/dexycb_SPLIT_SETUP/rgb`` and links ObMan's images at ``OUT/data/SPLIT/rgb``;
    in the dataset they are at ``ROOT/SPLIT/rgb`` (ids repeat across splits, so only the
    split's own folder is searched there).
    """
    name = str(ann["file_name"])
    for root in roots:
        for base in (root, root / split, root / "data" / split,
                     *sorted(root.glob(f"hoprep/*_{split}_s[0-3]"))):
            for d in ("",) + _IMAGE_DIRS:
                for ext in _IMAGE_EXTS:
                    p = base / d / f"{name}{ext}"
                    if p.is_file():
                        return p
    raise InputError(roots[0], f"no image for {name!r} under {[str(r) for r in roots]} (or their {split}/) "
                               f"(looked in {', '.join(_IMAGE_DIRS)}, extensions {_IMAGE_EXTS})")


def intrinsics(ann: dict) -> np.ndarray:
    return np.array([[ann["fx"], 0, ann["cx"]], [0, ann["fy"], ann["cy"]], [0, 0, 1]], np.float64)


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotate_about(k: np.ndarray, deg: float) -> np.ndarray:
    """2x3 affine turning crop pixels about the principal point, matching ``rot_z(deg)`` in 3-D."""
    r = rot_z(deg)[:2, :2]
    c = k[:2, 2]
    return np.hstack([r, (c - r @ c)[:, None]])


def draw_geometry_aug(cfg: GsdfConfig, rng: np.random.Generator) -> tuple[float, tuple[float, float]]:
    """In-plane rotation (degrees) and crop-box shift (fractions of its width and height).

    ``rot_aug="uniform"``: uniform in +- ``rot_aug_deg``; ``"gauss"`` (the release):
    ``clip(N(0, 1), -2, 2) * rot_aug_deg`` with probability ``rot_aug_prob``, else 0. The shift
    is uniform in +- ``trans_aug`` per axis (drawn only when ``trans_aug`` > 0).
    """
    rot = 0.0
    if cfg.rot_aug_deg and cfg.rot_aug == "uniform":
        rot = float(rng.uniform(-cfg.rot_aug_deg, cfg.rot_aug_deg))
    elif cfg.rot_aug_deg:
        angle = float(np.clip(rng.standard_normal(), -2.0, 2.0)) * cfg.rot_aug_deg
        rot = angle if rng.random() < cfg.rot_aug_prob else 0.0
    shift = tuple(float(v) for v in rng.uniform(-cfg.trans_aug, cfg.trans_aug, 2)) if cfg.trans_aug else (0.0, 0.0)
    return rot, shift


def load_crop(path: Path, ann: dict, size: int, rot_deg: float = 0.0,
              shift: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Read, crop and optionally rotate the image of an annotation.

    ``shift`` moves the crop box by these fractions of its width and height (translation
    augmentation; the intrinsics follow the box).

    The image may be the full frame (cropped here with the annotation's ``bbox``, the whole
    image when absent) or build-sdf-samples' pre-cropped ``rgb/ID.jpg`` (recognised by its size
    ``crop_size``; its camera is ``crop_intrinsics``).

    Returns
    -------
    image : (3, size, size) float32 RGB in [0, 1]
    k : (3, 3) float64 intrinsics of the returned crop
    """
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(path, "not a readable image")
    h, w = img.shape[:2]
    if "crop_intrinsics" in ann and [h, w] == list(ann.get("crop_size", [])):
        k0, bbox = np.asarray(ann["crop_intrinsics"], np.float64), np.array([0.0, 0.0, w, h])
    elif [h, w] == list(ann.get("image_size", [h, w])):
        k0, bbox = intrinsics(ann), np.asarray(ann.get("bbox") or [0, 0, w, h], np.float64)
    else:
        raise InputError(path, f"image is {h}x{w} px, neither the annotation's image_size "
                               f"{ann.get('image_size')} nor its crop_size {ann.get('crop_size')}")
    if shift[0] or shift[1]:
        bbox = bbox + np.array([bbox[2] * shift[0], bbox[3] * shift[1], 0.0, 0.0])
    out = crop.crop_image(img, bbox, (size, size))
    k = crop.crop_intrinsics(k0, bbox, (size, size))
    if rot_deg:
        out = cv2.warpAffine(out, rotate_about(k, rot_deg), (size, size), flags=cv2.INTER_LINEAR)
    rgb = cv2.cvtColor(out, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
    return rgb.transpose(2, 0, 1), k


def neighbours(ids: list[str], frames: int) -> dict[str, list[str]]:
    """For DexYCB ids ``subject_date_time_serial_frame``: the clip of ``frames`` ids centred on
    each id within its video (sorted by frame number, repeated at the ends)."""
    groups: dict[str, list[tuple[int, str]]] = {}
    for i in ids:
        head, _, tail = i.rpartition("_")
        groups.setdefault(head, []).append((int(tail) if tail.isdigit() else 0, i))
    out = {}
    for members in groups.values():
        seq = [m[1] for m in sorted(members)]
        for j, i in enumerate(seq):
            out[i] = [seq[min(max(j + d, 0), len(seq) - 1)] for d in range(-(frames // 2), frames // 2 + 1)]
    return out


class GsdfDataset(Dataset):
    """Items for training (``store`` given) or prediction (``store=None``).

    Parameters
    ----------
    root : data directory.
    annotations : path of the COCO-style json.
    cfg : GsdfConfig
    store : hoprep.store.SampleStore or None
    augment : bool
        Colour and rotation augmentation (training).
    seed : int
        Draws are keyed by seed, id and ``epoch`` (set :attr:`epoch` between epochs).
    images : directory or None
        Where the images are, when not under ``root`` (ObMan: the dataset root).
    split : str
        Names the split's image folder under a dataset root.
    cache : bool
        Keep every pair's filtered samples in memory after its first read (about 0.8 MB per
        pair of 2 x 20,000 points): much faster epochs for small training sets.

    Left hands are left out (the model uses the right MANO template, as gSDF does); their ids
    are in :attr:`skipped`.
    """

    def __init__(self, root, annotations, cfg: GsdfConfig, store=None, augment: bool = False, seed: int = 0,
                 images=None, split: str = "train", cache: bool = False):
        self.cfg, self.store, self.augment, self.seed, self.split = cfg, store, augment, seed, split
        self.cache, self._cache = cache, {}
        self.roots = [Path(images)] if images is not None else []
        self.roots.append(Path(root))
        anns = load_annotations(Path(annotations))
        self.skipped = {i: "left hand" for i, a in anns.items() if a.get("hand_side", 1) == 0}
        self.anns = {i: a for i, a in anns.items() if i not in self.skipped}
        ids = sorted(self.anns)
        if store is not None:
            missing = sorted(set(store.ids) - set(anns))
            if missing:
                raise InputError(annotations, f"{len(missing)} store ids have no annotation, e.g. {missing[:3]}")
            ids = [i for i in store.ids if i in self.anns]
        self.ids = ids
        self.clips = neighbours(sorted(self.anns), cfg.num_frames) if cfg.num_frames > 1 else None
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> dict:
        id = self.ids[i]
        ann, cfg = self.anns[id], self.cfg
        rng = rng_for(self.seed, f"gsdf/{self.epoch}/{id}")
        rot, shift = draw_geometry_aug(cfg, rng) if self.augment else (0.0, (0.0, 0.0))
        clip = self.clips[id] if self.clips else [id]
        frames = []
        for fid in clip:
            img, k = load_crop(image_path(self.roots, self.anns[fid], self.split), ann, cfg.image_size, rot, shift)
            frames.append(img)
        image = np.stack(frames) if self.clips else frames[0]
        if self.augment and cfg.color_aug:
            factor = rng.uniform(1 - cfg.color_aug, 1 + cfg.color_aug, 3).astype(np.float32)
            image = np.clip(image * factor.reshape(3, 1, 1), 0, 1)
        r = rot_z(rot)
        joints = np.asarray(ann["hand_joints_3d"], np.float64).reshape(21, 3) @ r.T
        center = np.asarray(ann["obj_center_3d"], np.float64).reshape(3) @ r.T
        item = {"id": id, "image": torch.from_numpy(np.ascontiguousarray(image, np.float32)),
                "k": torch.tensor(k, dtype=torch.float32),
                "root_depth": torch.tensor(joints[0, 2], dtype=torch.float32),
                "wrist": torch.tensor(joints[0], dtype=torch.float32),
                "joints": torch.tensor(joints, dtype=torch.float32),
                "center": torch.tensor(center, dtype=torch.float32)}
        if self.store is not None:
            item.update(self._points(id, rng, r, joints[0]))
        return item

    def _tables(self, id: str) -> dict:
        """The pair's filtered tables and normalisation (kept in memory with ``cache``)."""
        if id in self._cache:
            return self._cache[id]
        pair, where = self.store.read(id), f"{self.store.path}:{id}"
        tables = {"hand": samples.filter_rows(pair["hand"], True, where),
                  "obj": samples.filter_rows(pair["obj"], False, where),
                  "offset": pair["offset"], "scale": pair["scale"]}
        if self.cache:
            self._cache[id] = tables
        return tables

    def _points(self, id: str, rng: np.random.Generator, r: np.ndarray, wrist: np.ndarray) -> dict:
        t, n, clamp = self._tables(id), self.cfg.num_points, self.cfg.clamp_dist
        hand_rows, hand_lab = samples.draw(t["hand"], n // 2, rng, clamp)
        obj_rows, obj_lab = samples.draw(t["obj"], n - n // 2, rng, clamp)
        pts, sdf = samples.to_network(np.vstack([hand_rows, obj_rows]), t["offset"], t["scale"],
                                      wrist, self.cfg.recon_scale, r)
        return {"points": torch.from_numpy(pts), "hand_sdf": torch.from_numpy(sdf[:, 0].copy()),
                "obj_sdf": torch.from_numpy(sdf[:, 1].copy()),
                "labels": torch.from_numpy(np.concatenate([hand_lab, obj_lab]))}
