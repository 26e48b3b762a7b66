"""The hand-object record every dataset adapter yields.

One :class:`Record` per sample, in one convention whatever the dataset: camera/OpenCV frame
(x right, y down, z forward), metres, float64 arrays, the 21-joint order of docs/datasets-format.md#joint-orders.
docs/readers.md lists the per-dataset source of each field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoprep.errors import InputError
from hoprep.geometry import check_arrays

HAND_SIDES = ("right", "left")

# (field name, shape) of the fixed-size arrays; -1 = any length.
_ARRAY_SHAPES = {
    "hand_verts": (778, 3), "hand_faces": (-1, 3), "obj_verts": (-1, 3), "obj_faces": (-1, 3),
    "joints_3d": (21, 3), "joints_2d": (21, 2), "hand_pose": (48,), "hand_shape": (10,),
    "obj_transform": (4, 4), "obj_center_3d": (3,), "obj_corners_3d": (8, 3),
    "obj_rest_corners_3d": (8, 3), "cam_K": (3, 3),
}


@dataclass(eq=False)
class Record:
    """One hand-object sample in the camera frame, metres.

    Attributes
    ----------
    id : str
        Stable sample id (gSDF's ``file_name``): ObMan the 8-digit file stem, DexYCB
        ``"{subject_int}_{YYYYMMDD}_{HHMMSS}_{serial}_{frame_int}"``.
    index : int
        Integer COCO id: ObMan ``int(id)``, DexYCB the toolkit's flat index in the split.
    dataset, split : str
    hand_verts : (778, 3) float64
    hand_faces : (1552, 3) int64
        MANO faces plus the 14 faces closing the wrist (``model.faces_closed``).
    obj_verts : (V, 3) float64
    obj_faces : (F, 3) int64
    joints_3d : (21, 3) float64
        Wrist, thumb 1-4, index 1-4, middle 1-4, ring 1-4, little 1-4.
    joints_2d : (21, 2) float64
        Pixel coordinates (u, v) in the full image.
    hand_pose : (48,) float64
        MANO axis-angle: camera-frame global rotation (3) then 15 joint rotations (45).
    hand_shape : (10,) float64
        MANO betas.
    hand_trans : (3,) float64 or None
        Translation ``trans`` such that ``ManoLayer(center_idx=None)(hand_pose, hand_shape,
        trans)`` gives ``hand_verts`` (exact for DexYCB, a least-squares fit for ObMan).
    hand_side : {"right", "left"}
    obj_transform : (4, 4) float64
        Object rest frame to camera; the 3x3 block is orthonormal.
    obj_center_3d : (3,) float64
        ``obj_transform @ [0, 0, 0, 1]``.
    obj_corners_3d : (8, 3) float64
        ``obj_transform`` applied to ``obj_rest_corners_3d``.
    obj_rest_corners_3d : (8, 3) float64
        Bounding box of the object in its rest frame (order and centring per dataset).
    cam_K : (3, 3) float64
        Pinhole intrinsics of the full image.
    image_size : (int, int)
        (height, width) in pixels.
    image_path, mask_path : Path or None
    extra : dict
        Dataset-specific values (e.g. ``ycb_id``, ShapeNet ids, the synthetic benchmark's
        analytic object description).
    sources : tuple of Path
        Files the adapter read the record from besides those named above (ObMan: the meta
        file); :meth:`input_files` lists them all.
    """

    id: str
    index: int
    dataset: str
    split: str
    hand_verts: np.ndarray
    hand_faces: np.ndarray
    obj_verts: np.ndarray
    obj_faces: np.ndarray
    joints_3d: np.ndarray
    joints_2d: np.ndarray
    hand_pose: np.ndarray
    hand_shape: np.ndarray
    hand_trans: np.ndarray | None
    hand_side: str
    obj_transform: np.ndarray
    obj_center_3d: np.ndarray
    obj_corners_3d: np.ndarray
    obj_rest_corners_3d: np.ndarray
    cam_K: np.ndarray
    image_size: tuple[int, int]
    image_path: Path | None = None
    mask_path: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    sources: tuple[Path, ...] = ()

    def input_files(self) -> list[Path]:
        """The files this record was read from: :attr:`sources`, the object model
        (``extra["obj_path"]``, and the ``.pkl`` copy next to it that an adapter reads
        instead when present), the image and the mask. Each once, in that order."""
        files = [Path(p) for p in self.sources]
        if self.extra.get("obj_path"):
            obj = Path(self.extra["obj_path"])
            files += [obj] + [p for p in [obj.with_suffix(".pkl")] if p.is_file()]
        files += [p for p in (self.image_path, self.mask_path) if p is not None]
        return list(dict.fromkeys(files))

    def check(self, path: str | Path | None = None) -> Record:
        """Check shapes, finiteness and meshes; return ``self``.

        Raises
        ------
        InputError
            Naming ``path`` (the sample's main file) and the offending field.
        """
        for name, shape in _ARRAY_SHAPES.items():
            arr = getattr(self, name)
            if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape)):
                raise InputError(path, f"{name} has shape {arr.shape}, expected {shape}")
        if self.hand_trans is not None and self.hand_trans.shape != (3,):
            raise InputError(path, f"hand_trans has shape {self.hand_trans.shape}, expected (3,)")
        if self.hand_side not in HAND_SIDES:
            raise InputError(path, f"hand side {self.hand_side!r} is not one of {HAND_SIDES}")
        check_arrays(self.hand_verts, self.hand_faces, path)
        check_arrays(self.obj_verts, self.obj_faces, path)
        for name in ("joints_3d", "joints_2d", "hand_pose", "hand_shape", "obj_transform", "cam_K"):
            if not np.isfinite(getattr(self, name)).all():
                raise InputError(path, f"{name} contains NaN or infinite values")
        return self


def record_arrays(record: Record) -> dict[str, Any]:
    """All fields of ``record`` as a flat dict (arrays as they are), for comparisons and dumps."""
    return {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}
