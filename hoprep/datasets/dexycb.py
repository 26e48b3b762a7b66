"""DexYCB adapter: ``labels_%06d.npz`` + ``meta.yml`` + calibration + YCB models -> :class:`Record`.

Sample selection follows the DexYCB toolkit (splits s0-s3, flat index order subject ->
sequence -> camera -> frame) and gSDF's ``cocoify_dexycb`` (right hands only, every 5th frame,
at test time only frames whose object is within 5 mm of the hand); the record conventions are
gSDF's (docs/datasets-format.md#dexycb-splits, #dexycb-in-gsdf). Works on the real layout and on ``hoprep synth dexycb``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoprep.datasets import _hands
from hoprep.datasets.base import Dataset, SampleSkipped, read_split_file, register
from hoprep.datasets.files import check_image, get_array, load_npz, load_yaml
from hoprep.datasets.record import Record
from hoprep.datasets.transforms import (
    apply_transform,
    box_corners,
    homogeneous,
    min_distance,
    polar_rotation,
)
from hoprep.errors import HoprepError, InputError
from hoprep.geometry import read_obj
from hoprep.io import file_problem

SUBJECTS = ("20200709-subject-01", "20200813-subject-02", "20200820-subject-03",
            "20200903-subject-04", "20200908-subject-05", "20200918-subject-06",
            "20200928-subject-07", "20201002-subject-08", "20201015-subject-09",
            "20201022-subject-10")
SERIALS = ("836212060125", "839512060362", "840412060917", "841412060263",
           "932122060857", "932122060861", "932122061900", "932122062010")
YCB_CLASSES = {
    1: "002_master_chef_can", 2: "003_cracker_box", 3: "004_sugar_box", 4: "005_tomato_soup_can",
    5: "006_mustard_bottle", 6: "007_tuna_fish_can", 7: "008_pudding_box", 8: "009_gelatin_box",
    9: "010_potted_meat_can", 10: "011_banana", 11: "019_pitcher_base", 12: "021_bleach_cleanser",
    13: "024_bowl", 14: "025_mug", 15: "035_power_drill", 16: "036_wood_block", 17: "037_scissors",
    18: "040_large_marker", 19: "051_large_clamp", 20: "052_extra_large_clamp", 21: "061_foam_brick"}


@dataclass(frozen=True)
class SplitRule:
    """Which subjects, sequences and cameras (by toolkit index) a split keeps."""

    subjects: tuple[int, ...]
    sequence: Callable[[int], bool]
    serials: tuple[int, ...]


_ALL_SUBJ, _ALL_CAMS = tuple(range(10)), tuple(range(8))
_S3_VAL, _S3_TEST = {3, 19}, {7, 11, 15}
_SPLIT_RULES = {
    ("s0", "train"): SplitRule(_ALL_SUBJ, lambda i: i % 5 != 4, _ALL_CAMS),
    ("s0", "val"): SplitRule((0, 1), lambda i: i % 5 == 4, _ALL_CAMS),
    ("s0", "test"): SplitRule(tuple(range(2, 10)), lambda i: i % 5 == 4, _ALL_CAMS),
    ("s1", "train"): SplitRule((0, 1, 2, 3, 4, 5, 9), lambda i: True, _ALL_CAMS),
    ("s1", "val"): SplitRule((6,), lambda i: True, _ALL_CAMS),
    ("s1", "test"): SplitRule((7, 8), lambda i: True, _ALL_CAMS),
    ("s2", "train"): SplitRule(_ALL_SUBJ, lambda i: True, tuple(range(6))),
    ("s2", "val"): SplitRule(_ALL_SUBJ, lambda i: True, (6,)),
    ("s2", "test"): SplitRule(_ALL_SUBJ, lambda i: True, (7,)),
    ("s3", "train"): SplitRule(_ALL_SUBJ, lambda i: i // 5 not in _S3_VAL | _S3_TEST, _ALL_CAMS),
    ("s3", "val"): SplitRule(_ALL_SUBJ, lambda i: i // 5 in _S3_VAL, _ALL_CAMS),
    ("s3", "test"): SplitRule(_ALL_SUBJ, lambda i: i // 5 in _S3_TEST, _ALL_CAMS),
}


def split_rule(setup: str, split: str) -> SplitRule:
    """The toolkit's rule for ``setup`` (s0 seen, s1 unseen subjects, s2 unseen cameras,
    s3 unseen objects) and ``split`` (train / val / test); docs/datasets-format.md#dexycb-splits."""
    if (setup, split) not in _SPLIT_RULES:
        raise InputError(None, f"unknown DexYCB setup/split {setup!r}/{split!r}; setups s0-s3, "
                          "splits train/val/test")
    return _SPLIT_RULES[(setup, split)]


def sample_id(subject: str, sequence: str, serial: str, frame: int) -> str:
    """gSDF's file_name, e.g. ``1_20200709_141841_932122060861_50`` (docs/datasets-format.md#dexycb-in-gsdf)."""
    return f"{subject_number(subject)}_{sequence}_{serial}_{frame}"


def _dir_problem(path: Path) -> str | None:
    """Why ``path`` is not a directory (:func:`~hoprep.io.file_problem`'s reasons), or None."""
    if path.is_dir():
        return None
    return file_problem(path) or "a file, not a directory"


def subject_number(subject: str) -> int:
    """``20200709-subject-01`` -> 1."""
    try:
        return int(subject.rsplit("-", 1)[-1])
    except ValueError as exc:
        raise HoprepError(f"DexYCB subject name {subject!r} does not end in -<number>") from exc


# Placeholder id of a split-file index that matches no frame (read() reports it).
_INDEX_PREFIX = "toolkit-index-"


@dataclass(frozen=True)
class _Frame:
    """One candidate sample: where it is and its toolkit flat index."""

    subject: str
    sequence: str
    serial: str
    frame: int
    index: int


@register
class DexYCBDataset(Dataset):
    """DexYCB (or the synthetic benchmark in its layout).

    Parameters
    ----------
    root : path
        The DexYCB directory (subjects, ``calibration/``, ``models/``).
    split : {"train", "val", "test"}
    setup : {"s0", "s1", "s2", "s3"}
        Toolkit split setup (default "s0", as gSDF).
    frame_step : int
        Keep frames with ``frame % frame_step == 0`` (default 5, as gSDF; 1 keeps all).
    right_only : bool
        Keep right-hand sequences only (default True, as gSDF).
    contact_filter : bool, optional
        Drop frames whose object is farther than ``contact_threshold_m`` from the hand
        (vertex to vertex). Default: on for the test split only, as gSDF.
    contact_threshold_m : float
        Default 0.005 m.
    split_file : path, optional
        JSON list of ids, or of 8-digit toolkit indices (gSDF's shipped splits); when given,
        it replaces the frame, hand and contact rules.
    mano_root : path, optional
        Directory with MANO_RIGHT.pkl / MANO_LEFT.pkl; default the stand-in.
    check_images : bool
        Decode each ``color_%06d.jpg`` to check it (default True).
    """

    name = "dexycb"

    def __init__(self, root, split, *, setup: str = "s0", frame_step: int = 5,
                 right_only: bool = True, contact_filter: bool | None = None,
                 contact_threshold_m: float = 0.005, split_file=None, mano_root=None,
                 check_images: bool = True):
        super().__init__(root, split)
        self.rule = split_rule(setup, split)
        self.setup = setup
        if int(frame_step) < 1:
            raise InputError(None, f"frame_step must be >= 1, got {frame_step}")
        self.frame_step = int(frame_step)
        self.right_only = right_only
        self.contact_filter = (split == "test") if contact_filter is None else bool(contact_filter)
        self.contact_threshold_m = float(contact_threshold_m)
        self.split_file = None if split_file is None else Path(split_file)
        self.mano_root = mano_root
        self.check_images = check_images
        self.options = {"setup": setup, "frame_step": self.frame_step, "right_only": bool(right_only),
                        "contact_filter": self.contact_filter,
                        "contact_threshold_m": self.contact_threshold_m,
                        "split_file": None if split_file is None else str(split_file),
                        "mano_root": None if mano_root is None else str(mano_root),
                        "check_images": bool(check_images)}
        self._frames: dict[str, _Frame] | None = None
        self._metas: dict[tuple[str, str], dict] = {}
        self._calib: dict[Path, dict] = {}
        self._models: dict[Path, tuple[np.ndarray, np.ndarray]] = {}

    # -- sample index -----------------------------------------------------------------------
    def _index(self) -> dict[str, _Frame]:
        """Every frame of the split's sequences and cameras, in toolkit order (id -> frame)."""
        if self._frames is not None:
            return self._frames
        frames: dict[str, _Frame] = {}
        flat = 0
        for s_idx in self.rule.subjects:
            subject_dir = self.root / SUBJECTS[s_idx]
            sequences = self._sequences(subject_dir)
            for i, seq in enumerate(sequences):
                if not self.rule.sequence(i):
                    continue
                try:
                    problem = _dir_problem(subject_dir / seq)
                    if problem is not None:
                        raise InputError(subject_dir / seq, problem)
                    meta = self._meta(SUBJECTS[s_idx], seq)
                except InputError as exc:
                    self.failures[f"{subject_number(SUBJECTS[s_idx])}_{seq}"] = str(exc)
                    continue
                for serial in self._serials(meta):
                    for f in range(meta["num_frames"]):
                        sid = sample_id(SUBJECTS[s_idx], seq, serial, f)
                        frames[sid] = _Frame(SUBJECTS[s_idx], seq, serial, f, flat)
                        flat += 1
        self._frames = frames
        return frames

    def _sequences(self, subject_dir: Path) -> list[str]:
        """The sequence names of a subject, sorted: its folders, and the links among its
        entries that lead nowhere (a share that is not mounted), which count in the split
        rule's sequence index and fail in :meth:`_index`; other files are not sequences. A
        subject that is not there is none (a partial copy, the synthetic benchmark); one
        that cannot be listed is a failure."""
        if not os.path.lexists(subject_dir):
            return []
        try:
            problem = _dir_problem(subject_dir)
            if problem is not None:
                raise InputError(subject_dir, problem)
            entries = list(subject_dir.iterdir())
        except (InputError, OSError) as exc:
            failure = exc if isinstance(exc, InputError) else InputError(
                subject_dir, f"cannot list the subject ({exc.strerror or exc})")
            self.failures[subject_dir.name] = str(failure)
            return []
        return sorted(p.name for p in entries if not p.name.startswith(".")
                      and (p.is_dir() or (p.is_symlink() and not p.exists())))

    def _serials(self, meta: dict) -> list[str]:
        """The sequence's cameras kept by the split rule, in the toolkit's serial order."""
        listed = [str(s) for s in meta["serials"]]
        known = [s for s in SERIALS if s in listed and SERIALS.index(s) in self.rule.serials]
        # Cameras outside the official list keep their meta.yml order (all splits but s2).
        other = [s for s in listed if s not in SERIALS] if self.rule.serials == _ALL_CAMS else []
        return known + other

    def _meta(self, subject: str, sequence: str) -> dict:
        key = (subject, sequence)
        if key not in self._metas:
            path = self.root / subject / sequence / "meta.yml"
            meta = load_yaml(path)
            for k in ("serials", "ycb_ids", "mano_sides", "mano_calib"):
                if not isinstance(meta.get(k), list) or not meta[k]:
                    raise InputError(path, f"{k!r} must be a non-empty list")
            for k in ("num_frames", "ycb_grasp_ind"):
                if not isinstance(meta.get(k), int) or meta[k] < 0:
                    raise InputError(path, f"{k!r} must be a non-negative integer")
            # Synthetic data made with another MANO model stops the run (not an InputError).
            _hands.check_provenance(meta.get("synth_mano"), self.mano_root,
                                    str(meta["mano_sides"][0]), path)
            self._metas[key] = meta
        return self._metas[key]

    def _candidate_ids(self) -> list[str]:
        frames = self._index()
        if self.split_file is not None:
            return self._split_file_ids(frames)
        return [sid for sid, fr in frames.items() if fr.frame % self.frame_step == 0
                and (not self.right_only or self._side(fr) == "right")]

    def _split_file_ids(self, frames: dict[str, _Frame]) -> list[str]:
        entries = read_split_file(self.split_file)
        by_index = None
        out = []
        for e in entries:
            if len(e) == 8 and e.isdigit():  # gSDF's shipped splits hold toolkit indices
                by_index = by_index or {fr.index: sid for sid, fr in frames.items()}
                out.append(by_index.get(int(e), f"{_INDEX_PREFIX}{e}"))
            else:
                out.append(e)
        return out

    def _side(self, fr: _Frame) -> str:
        return str(self._meta(fr.subject, fr.sequence)["mano_sides"][0])

    @property
    def _selects_records(self) -> bool:
        return self.contact_filter and self.split_file is None

    def _select(self, record: Record) -> None:
        if not self._selects_records:
            return
        dist = min_distance(record.obj_verts, record.hand_verts)
        if dist > self.contact_threshold_m:
            raise SampleSkipped("far_object", f"{record.id}: object {dist * 1000:.1f} mm from the hand")

    # -- one sample -------------------------------------------------------------------------
    def object_key(self, sample_id: str) -> str:
        """The pair's sequence and camera (``SUBJECT_DATE_TIME_SERIAL``, the id less its
        frame): one grasped object per sequence, known without a read."""
        return sample_id.rsplit("_", 1)[0]

    def read(self, sample_id: str) -> Record:
        fr = self._index().get(sample_id)
        if fr is None:
            what = (f"toolkit index {sample_id[len(_INDEX_PREFIX):]}"
                    if sample_id.startswith(_INDEX_PREFIX) else f"id {sample_id}")
            raise InputError(self.split_file or self.root,
                             f"{what} is not a frame of DexYCB {self.setup} {self.split} on disk")
        meta = self._meta(fr.subject, fr.sequence)
        cam_dir = self.root / fr.subject / fr.sequence / fr.serial
        label_path = cam_dir / f"labels_{fr.frame:06d}.npz"
        labels = load_npz(label_path, ("pose_y", "pose_m", "joint_3d", "joint_2d"))
        joints_3d = get_array(labels, "joint_3d", (1, 21, 3), label_path)[0]
        pose_m = get_array(labels, "pose_m", (1, 51), label_path)
        if np.all(joints_3d == -1) or not np.any(pose_m):
            raise SampleSkipped("no_hand", f"{label_path}: no hand in this frame")
        side = str(meta["mano_sides"][0])
        ycb_id, pose_y = self._grasped_pose(meta, labels, label_path)
        hand_verts, full_pose, betas = self._hand(meta, pose_m, side)
        obj = self._object(ycb_id, pose_y, label_path)
        image_path = cam_dir / f"color_{fr.frame:06d}.jpg"
        image_size = check_image(image_path) if self.check_images else (480, 640)
        return Record(
            id=sample_id, index=fr.index, dataset=self.name, split=self.split,
            hand_verts=hand_verts,
            hand_faces=_hands.mano_model(self.mano_root, side).faces_closed.copy(),
            obj_verts=obj["verts"], obj_faces=obj["faces"], joints_3d=joints_3d,
            joints_2d=get_array(labels, "joint_2d", (1, 21, 2), label_path)[0],
            hand_pose=full_pose, hand_shape=betas, hand_trans=pose_m[0, 48:].copy(),
            hand_side=side, obj_transform=obj["transform"],
            obj_center_3d=obj["transform"][:3, 3].copy(),
            obj_corners_3d=apply_transform(obj["transform"], obj["rest_corners"]),
            obj_rest_corners_3d=obj["rest_corners"], cam_K=self._intrinsics(fr.serial),
            image_size=image_size, image_path=image_path, mask_path=label_path,
            extra={"ycb_id": ycb_id, "ycb_name": YCB_CLASSES.get(ycb_id, str(ycb_id)),
                   "subject": fr.subject, "sequence": fr.sequence, "serial": fr.serial,
                   "frame": fr.frame, "setup": self.setup, "obj_path": str(obj["path"])},
        ).check(label_path)

    def _grasped_pose(self, meta: dict, labels: dict, label_path: Path) -> tuple[int, np.ndarray]:
        ycb_ids = [int(y) for y in meta["ycb_ids"]]
        grasp = int(meta["ycb_grasp_ind"])
        pose_y = get_array(labels, "pose_y", (len(ycb_ids), 3, 4), label_path)
        if not 0 <= grasp < len(ycb_ids):
            raise InputError(label_path.parent.parent / "meta.yml",
                             f"ycb_grasp_ind {grasp} outside the {len(ycb_ids)} objects")
        return ycb_ids[grasp], pose_y[grasp]

    def _hand(self, meta: dict, pose_m: np.ndarray, side: str):
        """Hand vertices (778, 3), full axis-angle pose (48,) and betas (10,) of one frame."""
        calib = self.root / "calibration" / f"mano_{meta['mano_calib'][0]}" / "mano.yml"
        betas = get_array(self._yaml(calib), "betas", (10,), calib)
        layer = _hands.mano_layer(self.mano_root, side, use_pca=True, flat_hand_mean=False)
        out = layer(pose_m[:, :48], betas=betas[None], trans=pose_m[:, 48:])
        return out.vertices[0], out.full_pose[0], betas

    def _object(self, ycb_id: int, pose_y: np.ndarray, label_path: Path) -> dict:
        """Camera-frame object mesh; transform and corners about the rest AABB centre."""
        name = YCB_CLASSES.get(ycb_id)
        if name is None:
            raise InputError(self.root / "models", f"unknown YCB class id {ycb_id}")
        path = self.root / "models" / name / "textured_simple.obj"
        if path not in self._models:  # at most the 21 YCB models
            self._models[path] = read_obj(path)
        rest_verts, faces = self._models[path]
        # The mesh uses pose_y as stored (gSDF); the record's transform gets the nearest
        # rotation, as float32 storage leaves R slightly off orthonormal.
        rot, trans = polar_rotation(pose_y[:, :3], label_path), pose_y[:, 3]
        lo, hi = rest_verts.min(axis=0), rest_verts.max(axis=0)
        off = (lo + hi) / 2
        return {"path": path, "verts": apply_transform(pose_y, rest_verts), "faces": faces.copy(),
                "transform": homogeneous(rot, rot @ off + trans),
                "rest_corners": box_corners(lo, hi, "trimesh") - off}

    def _intrinsics(self, serial: str) -> np.ndarray:
        path = self.root / "calibration" / "intrinsics" / f"{serial}_640x480.yml"
        color = self._yaml(path).get("color")
        if not isinstance(color, dict) or not {"fx", "fy", "ppx", "ppy"} <= set(color):
            raise InputError(path, "missing 'color: {fx, fy, ppx, ppy}'")
        fx, fy, cx, cy = (float(color[k]) for k in ("fx", "fy", "ppx", "ppy"))
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def _yaml(self, path: Path) -> dict:
        if path not in self._calib:
            self._calib[path] = load_yaml(path)
        return self._calib[path]
