"""Stand-ins for the 21 YCB objects of DexYCB, built from analytic primitives.

Each class gets one fixed shape of about the real object's size (metres), so the same class
always has the same model, as in DexYCB. Cans are cylinders, boxes are boxes, the banana is a
bent capsule, the mug and pitcher are cylinders with a torus handle, the bottles are a cylinder
with a capsule neck, the drill is a box with a cylinder handle, the bowl is a solid disc (no
cavity). Descriptions follow :mod:`hoprep.synth.shapes`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from hoprep.synth.shapes import (bottle_parts, make_description, mug_parts, object_mesh,
                                 part)

__all__ = ["YCB_CLASSES", "ycb_description", "ycb_mesh", "vertex_normals", "spherical_uv"]

# DexYCB class ids 1..21 (docs/datasets-format.md#dexycb-classes); index 0 is class 1.
YCB_CLASSES = (
    "002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can",
    "006_mustard_bottle", "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box",
    "010_potted_meat_can", "011_banana", "019_pitcher_base", "021_bleach_cleanser",
    "024_bowl", "025_mug", "035_power_drill", "036_wood_block", "037_scissors",
    "040_large_marker", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick",
)

_BOXES = {  # half extents (m)
    "003_cracker_box": (0.080, 0.107, 0.032), "004_sugar_box": (0.045, 0.088, 0.019),
    "008_pudding_box": (0.055, 0.045, 0.0175), "009_gelatin_box": (0.045, 0.035, 0.014),
    "010_potted_meat_can": (0.050, 0.0255, 0.042), "036_wood_block": (0.0425, 0.0425, 0.100),
    "037_scissors": (0.100, 0.040, 0.007), "051_large_clamp": (0.055, 0.075, 0.016),
    "052_extra_large_clamp": (0.080, 0.100, 0.018), "061_foam_brick": (0.025, 0.0375, 0.025),
}
_CANS = {  # radius, half height (m)
    "002_master_chef_can": (0.051, 0.070), "005_tomato_soup_can": (0.033, 0.051),
    "007_tuna_fish_can": (0.043, 0.0165), "024_bowl": (0.080, 0.027),
}


def _drill_parts():
    """Box body with a cylinder handle below it, entering the body by 2 cm (closed-form overlap)."""
    body_hz, r, hh, depth = 0.035, 0.02, 0.06, 0.02
    z_c = -body_hz + depth - hh
    parts = [part("box", half_x_m=0.09, half_y_m=0.03, half_z_m=body_hz),
             part("cylinder", _translation((0.03, 0.0, z_c)), radius_m=r, half_height_m=hh)]
    return parts, float(np.pi * r**2 * depth)


def _translation(t) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = t
    return pose


@lru_cache(maxsize=32)
def ycb_description(class_id: int) -> dict:
    """Description of the stand-in for DexYCB class ``class_id`` (1..21)."""
    if not 1 <= class_id <= len(YCB_CLASSES):
        raise ValueError(f"YCB class id must be in 1..21, got {class_id}")
    name = YCB_CLASSES[class_id - 1]
    overlap = 0.0
    if name in _BOXES:
        hx, hy, hz = _BOXES[name]
        parts = [part("box", half_x_m=hx, half_y_m=hy, half_z_m=hz)]
    elif name in _CANS:
        r, h = _CANS[name]
        parts = [part("cylinder", radius_m=r, half_height_m=h)]
    elif name == "011_banana":
        parts = [part("arc_capsule", major_radius_m=0.10, minor_radius_m=0.018, half_angle_rad=0.8)]
    elif name == "040_large_marker":
        parts = [part("capsule", radius_m=0.009, half_length_m=0.05)]
    elif name in ("006_mustard_bottle", "021_bleach_cleanser"):
        dims = (0.032, 0.07, 0.012, 0.035) if name[:3] == "006" else (0.045, 0.095, 0.015, 0.04)
        parts, overlap = bottle_parts(*dims)
    elif name in ("025_mug", "019_pitcher_base"):
        dims = (0.04, 0.045, 0.022, 0.0065) if name[:3] == "025" else (0.065, 0.115, 0.05, 0.012)
        parts, overlap = mug_parts(*dims)
    else:
        parts, overlap = _drill_parts()
    return make_description(name, parts, overlap)


@lru_cache(maxsize=32)
def ycb_mesh(class_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Rest-frame mesh ``(vertices (V, 3) float64 m, faces (F, 3) int64)`` of a class."""
    return object_mesh(ycb_description(class_id))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], cross)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(norm > 0, norm, 1.0)


def spherical_uv(vertices: np.ndarray) -> np.ndarray:
    """(V, 2) texture coordinates in [0, 1] from the vertices' direction about the origin."""
    v = vertices / np.maximum(np.linalg.norm(vertices, axis=1, keepdims=True), 1e-12)
    u = 0.5 + np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi)
    return np.stack([u, 0.5 + np.arcsin(np.clip(v[:, 2], -1, 1)) / np.pi], axis=1)
