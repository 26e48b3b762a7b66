"""ObMan adapter: ``<root>/<split>/meta/<id>.pkl`` + ShapeNet meshes -> :class:`Record`.

Conventions follow gSDF's ``cocoify_obman`` (docs/datasets-format.md#obman-objects, #obman-in-gsdf): the Blender frame is flipped
to the camera frame, the object's affine transform keeps only the rotation of its polar
decomposition, the rest-frame corners are those of the (scaled, not centred) model in ObMan's
corner order, and the wrist rotation comes from a rigid Procrustes fit of the canonical MANO
hand onto the camera-frame vertices. Works on the real layout and on ``hoprep synth obman``.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np

from hoprep.datasets import _hands
from hoprep.datasets.base import Dataset, read_split_file, register
from hoprep.datasets.files import (
    as_str,
    check_image,
    get_array,
    list_files,
    load_pickle_dict,
)
from hoprep.datasets.record import Record
from hoprep.datasets.transforms import (
    CAM_FLIP,
    apply_transform,
    box_corners,
    homogeneous,
    polar_rotation,
    rigid_procrustes,
    rotation_to_axis_angle,
)
from hoprep.errors import InputError
from hoprep.geometry import bounds, check_arrays, read_obj
from hoprep.io import file_problem
from hoprep.mano.provenance import PROVENANCE_KEY

#: ObMan's renderer camera: 60 mm lens, 32 mm sensor, 256 x 256 pixels (docs/datasets-format.md#obman-camera).
OBMAN_K = np.array([[480.0, 0.0, 128.0], [0.0, 480.0, 128.0], [0.0, 0.0, 1.0]])

# meta keys copied into Record.extra when present (scalars and strings only).
_EXTRA_KEYS = ("class_id", "sample_id", "obj_scale", "grasp_quality", "grasp_epsilon",
               "grasp_volume", "obj_visibility_ratio")
# meta keys whose values the record holds in its own fields (or that are body rendering data).
_KNOWN_KEYS = set(_EXTRA_KEYS) | {
    "coords_2d", "coords_3d", "verts_3d", "side", "hand_pose", "pca_pose", "hand_global_rot",
    "hand_trans", "affine_transform", "obj_path", "obj_texture", "depth_min", "depth_max",
    "hand_depth_min", "hand_depth_max", "obj_depth_min", "obj_depth_max", "z", "trans", "pose",
    "shape", "mano_pose", "bg_path", "body_tex", "sh_coeffs"}


@register
class ObManDataset(Dataset):
    """ObMan (or the synthetic benchmark in its layout).

    Parameters
    ----------
    root : path
        Directory holding ``train/``, ``val/``, ``test/``.
    split : {"train", "val", "test"}
    shapenet_root : path, optional
        ShapeNetCore.v2 directory; default ``<root>/ShapeNetCore.v2`` when it exists, else
        each meta's ``obj_path`` (relative paths are taken from ``root``).
    split_file : path, optional
        JSON list of 8-digit ids (gSDF's ``splits/test_6k.json``); default: every
        ``meta/*.pkl`` of the split.
    mano_root : path, optional
        Directory with ``MANO_RIGHT.pkl``; default the stand-in (hoprep.mano).
    check_images : bool
        Decode ``rgb/<id>.jpg`` to check it (default True).
    max_hand_fit_rmse_m : float
        A pair fails when the MANO hand fitted to ``verts_3d`` (``pca_pose``, zero betas,
        rigid wrist) leaves a larger RMS residual (default 0.01 m): the hand is not this
        model's, e.g. real ObMan read with the stand-in.

    Raises
    ------
    ManoMismatchError
        At open: the split's first meta records (``synth_mano``) another MANO model than
        ``mano_root`` gives.
    """

    name = "obman"

    def __init__(self, root, split, *, shapenet_root=None, split_file=None, mano_root=None,
                 check_images: bool = True, max_hand_fit_rmse_m: float = 0.01):
        super().__init__(root, split)
        self.split_dir = self.root / split
        if not (self.split_dir / "meta").is_dir():
            raise InputError(self.split_dir / "meta", "ObMan meta directory not found")
        default_shapenet = self.root / "ShapeNetCore.v2"
        if shapenet_root is None and default_shapenet.is_dir():
            shapenet_root = default_shapenet
        self.shapenet_root = None if shapenet_root is None else Path(shapenet_root)
        self.split_file = None if split_file is None else Path(split_file)
        self.mano_root = mano_root
        self.check_images = check_images
        self.max_hand_fit_rmse_m = float(max_hand_fit_rmse_m)
        self.options = {"shapenet_root": _str_or_none(self.shapenet_root),
                        "split_file": _str_or_none(self.split_file),
                        "mano_root": _str_or_none(mano_root), "check_images": bool(check_images),
                        "max_hand_fit_rmse_m": self.max_hand_fit_rmse_m}
        self._meshes: OrderedDict[Path, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._check_first_meta()

    def _check_first_meta(self) -> None:
        """Stop at open when the split's first meta was made with another MANO model."""
        first = min((self.split_dir / "meta").glob("*.pkl"), default=None)
        if first is None:
            return
        try:
            meta = load_pickle_dict(first)
        except InputError:
            return   # a broken meta fails when its pair is read
        _hands.check_provenance(meta.get(PROVENANCE_KEY), self.mano_root,
                                as_str(meta.get("side", "right")), first)

    def _candidate_ids(self) -> list[str]:
        if self.split_file is not None:
            return read_split_file(self.split_file)
        ids, broken = list_files(self.split_dir / "meta", ".pkl")
        self.failures.update(broken)  # a meta name that is not a file: a listing failure
        return ids

    def _index_of(self, sample_id: str) -> int | None:
        return int(sample_id) if sample_id.isdigit() else None

    def _listing_source(self) -> Path:
        return self.split_file if self.split_file is not None else self.split_dir / "meta"

    object_key_reads = True

    def object_key(self, sample_id: str) -> str:
        """The ShapeNet model of the pair (its OBJ path), from its meta: ObMan lists the
        ~50 grasps of each model under shuffled ids."""
        meta_path = self.split_dir / "meta" / f"{sample_id}.pkl"
        return str(self._object_path(load_pickle_dict(meta_path), meta_path))

    def read(self, sample_id: str) -> Record:
        meta_path = self.split_dir / "meta" / f"{sample_id}.pkl"
        problem = file_problem(meta_path) if self.split_file is not None else None
        if problem == "file not found":
            raise InputError(meta_path, f"id {sample_id} is listed in {self.split_file} "
                                        "but its meta file is missing")
        if problem is not None:
            raise InputError(meta_path, f"id {sample_id} is listed in {self.split_file}: "
                                        f"{problem}")
        meta = load_pickle_dict(meta_path)
        side = as_str(meta.get("side", "right"))
        _hands.check_provenance(meta.get(PROVENANCE_KEY), self.mano_root, side, meta_path)
        hand_verts = get_array(meta, "verts_3d", (778, 3), meta_path) @ CAM_FLIP
        joints_3d = get_array(meta, "coords_3d", (21, 3), meta_path) @ CAM_FLIP
        joints_2d = get_array(meta, "coords_2d", (21, 2), meta_path)
        pca_pose = get_array(meta, "pca_pose", (45,), meta_path)
        hand_pose, hand_trans, fit_rmse = self._hand_pose(pca_pose, hand_verts, side)
        if not fit_rmse <= self.max_hand_fit_rmse_m:
            raise InputError(meta_path, f"verts_3d is not a hand of this MANO model: the fit of "
                                        f"the model's hand (pca_pose, zero betas) leaves "
                                        f"{1000 * fit_rmse:.1f} mm RMS, above "
                                        f"{1000 * self.max_hand_fit_rmse_m:.1f} mm (wrong "
                                        "--mano-root, or the stand-in used for real data?)")
        obj = self._object(meta, meta_path)
        image_path = self.split_dir / "rgb" / f"{sample_id}.jpg"
        image_size = check_image(image_path) if self.check_images else (256, 256)
        mask_path = self.split_dir / "segm" / f"{sample_id}.png"
        extra = {k: meta[k] for k in _EXTRA_KEYS if k in meta}
        extra.update({k: v for k, v in meta.items() if k not in _KNOWN_KEYS})
        extra["obj_path"] = str(obj["path"])
        extra["hand_fit_rmse_m"] = fit_rmse
        return Record(
            id=sample_id, index=_int_id(sample_id, meta_path), dataset=self.name,
            split=self.split, hand_verts=hand_verts,
            hand_faces=_hands.mano_model(self.mano_root, side).faces_closed.copy(),
            obj_verts=obj["verts"], obj_faces=obj["faces"], joints_3d=joints_3d,
            joints_2d=joints_2d, hand_pose=hand_pose, hand_shape=np.zeros(10),
            hand_trans=hand_trans, hand_side=side, obj_transform=obj["transform"],
            obj_center_3d=obj["transform"][:3, 3].copy(),
            obj_corners_3d=apply_transform(obj["transform"], obj["rest_corners"]),
            obj_rest_corners_3d=obj["rest_corners"], cam_K=OBMAN_K.copy(),
            image_size=image_size, image_path=image_path,
            mask_path=mask_path if mask_path.is_file() else None, extra=extra,
            sources=(meta_path,),
        ).check(meta_path)

    def _hand_pose(self, pca_pose: np.ndarray, hand_verts: np.ndarray, side: str):
        """Camera-frame MANO pose (48,), translation (3,) and fit RMSE (m) of the ObMan hand.

        ``[3:]`` = ``pca_pose @ hands_components`` (flat hand mean); ``[:3]`` = the rotation
        of the rigid Procrustes fit of the canonical hand (zero global rotation, wrist at the
        origin) onto ``hand_verts``. The translation is then the mean residual of the hand
        posed with that rotation by the uncentred layer (docs/datasets-format.md#obman-in-gsdf).
        """
        canon_layer = _hands.mano_layer(self.mano_root, side, use_pca=True, flat_hand_mean=True,
                                        center_idx=0)
        canon = canon_layer(np.concatenate([np.zeros(3), pca_pose])[None])
        rot, _ = rigid_procrustes(canon.vertices[0], hand_verts)
        full_pose = np.concatenate([rotation_to_axis_angle(rot), canon.full_pose[0, 3:]])
        full_layer = _hands.mano_layer(self.mano_root, side, use_pca=False, flat_hand_mean=True)
        posed = full_layer(full_pose[None]).vertices[0]
        trans = (hand_verts - posed).mean(axis=0)
        rmse = float(np.sqrt(((posed + trans - hand_verts) ** 2).sum(axis=1).mean()))
        return full_pose, trans, rmse

    def _object(self, meta: dict, meta_path: Path) -> dict:
        """Camera-frame object mesh, its rigid transform and rest-frame corners."""
        affine = get_array(meta, "affine_transform", (4, 4), meta_path)
        rot = polar_rotation(affine[:3, :3], meta_path)
        transform = homogeneous(CAM_FLIP @ rot, CAM_FLIP @ affine[:3, 3])
        path = self._object_path(meta, meta_path)
        raw_verts, faces = self._mesh(path)
        verts = apply_transform(affine, raw_verts) @ CAM_FLIP
        # gSDF: AABB of obj_transform^-1 applied to the camera-frame mesh, i.e. the model in
        # its scaled rest frame, not centred (the centre stays the model origin).
        rest = apply_transform(np.linalg.inv(transform), verts)
        corners = box_corners(*bounds(rest), "obman")
        return {"path": path, "verts": verts, "faces": faces.copy(), "transform": transform,
                "rest_corners": corners}

    def _object_path(self, meta: dict, meta_path: Path) -> Path:
        if self.shapenet_root is not None:
            for key in ("class_id", "sample_id"):
                if key not in meta:
                    raise InputError(meta_path, f"missing key {key!r}")
            return (self.shapenet_root / as_str(meta["class_id"]) / as_str(meta["sample_id"])
                    / "models" / "model_normalized.obj")
        if "obj_path" not in meta:
            raise InputError(meta_path, "missing key 'obj_path' (and no ShapeNet root given)")
        path = Path(as_str(meta["obj_path"]))
        return path if path.is_absolute() else self.root / path

    def _mesh(self, obj_path: Path) -> tuple[np.ndarray, np.ndarray]:
        """Raw model vertices and faces, from the ``.pkl`` cache next to the OBJ if present.

        A few recent meshes are kept (grasps of one object often follow each other); the cache
        is bounded so that streaming a split does not grow memory.
        """
        if obj_path in self._meshes:
            self._meshes.move_to_end(obj_path)
            return self._meshes[obj_path]
        cache = obj_path.with_suffix(".pkl")
        if cache.is_file():
            data = load_pickle_dict(cache)
            verts = get_array(data, "vertices", (-1, 3), cache)
            mesh = check_arrays(verts, get_array(data, "faces", (-1, 3), cache, dtype=np.int64), cache)
        else:
            mesh = read_obj(obj_path)
        self._meshes[obj_path] = mesh
        if len(self._meshes) > 8:
            self._meshes.popitem(last=False)
        return mesh


def _int_id(sample_id: str, path: Path) -> int:
    try:
        return int(sample_id)
    except ValueError as exc:
        raise InputError(path, f"ObMan id {sample_id!r} is not an integer file stem") from exc


def _str_or_none(path) -> str | None:
    return None if path is None else str(path)
