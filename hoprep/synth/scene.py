"""One hand-object grasp in a hand-aligned frame, and its placement in front of a camera.

Shared by the ObMan and DexYCB writers. The *grasp frame* is MANO's output frame for the
sampled global rotation and zero translation; a translation ``T`` then moves the whole pair
(hand and object rigidly) into the camera frame, so MANO's ``trans`` is ``T`` itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoprep.errors import HoprepError
from hoprep.synth import grasp as G

__all__ = ["Grasp", "make_grasp", "place_in_view"]


@dataclass
class Grasp:
    """A hand and an object in the grasp frame (metres).

    Attributes
    ----------
    side : str
    global_rot : (3,) float64, axis-angle of MANO's root
    pca : (45,) float64, flat_hand_mean=True PCA coefficients
    full_pose : (48,) float64, axis-angle (global + 15 joints)
    verts : (778, 3) float64, joints : (21, 3) float64
    obj_rot : (3, 3), obj_trans : (3,)
        Object rest frame -> grasp frame.
    gap_mode : str, gap_target_m : float, gap_m : float
        Contact mode and the target / reached contact gap (:mod:`hoprep.synth.grasp`).
    """

    side: str
    global_rot: np.ndarray
    pca: np.ndarray
    full_pose: np.ndarray
    verts: np.ndarray
    joints: np.ndarray
    obj_rot: np.ndarray
    obj_trans: np.ndarray
    gap_mode: str
    gap_target_m: float
    gap_m: float


def make_grasp(rng: np.random.Generator, desc: dict, obj_verts: np.ndarray, mano_root: Path,
               side: str, opts: G.GraspOptions, betas: np.ndarray | None = None) -> Grasp:
    """Draw a hand pose and place the object (rest-frame vertices ``obj_verts``) against it.

    ``betas`` (10,) is the hand shape (None: MANO's mean shape).
    """
    model, layer = G.mano_layer(mano_root, side)
    mode, target = G.sample_gap(rng, opts)
    hand = G.sample_hand_pose(rng, model, opts)
    out = layer(np.concatenate([hand.global_rot, hand.pca])[None],
                betas=None if betas is None else np.asarray(betas)[None])
    verts, joints = out.vertices[0], out.joints[0]
    centre, normal = G.palm_frame(joints, G.palm_sign(mano_root, side))
    radius = float(np.linalg.norm(obj_verts, axis=1).max())
    rot, trans, gap = G.place_object(rng, desc, radius, verts, centre, normal, target)
    return Grasp(side=side, global_rot=hand.global_rot, pca=hand.pca, full_pose=out.full_pose[0],
                 verts=verts, joints=joints, obj_rot=rot, obj_trans=trans, gap_mode=mode,
                 gap_target_m=target, gap_m=gap)


def place_in_view(rng: np.random.Generator, points: np.ndarray, anchor: np.ndarray,
                  K: np.ndarray, width: int, height: int, depth_range=(0.4, 0.7),
                  margin_px: float = 4.0) -> np.ndarray:
    """Translation (3,) that puts ``points`` wholly in view, ``anchor`` at a drawn depth.

    The anchor's depth is uniform in ``depth_range`` (metres); the points' bounding-box
    centre is aimed at a pixel near the image centre. Pairs too large to fit at that depth
    are moved away in 5 cm steps until every point projects ``margin_px`` inside the image.
    """
    pts = np.asarray(points, dtype=np.float64)
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    target_px = np.array([K[0, 2], K[1, 2]]) + rng.uniform(-0.08, 0.08, 2) * [width, height]
    z = rng.uniform(*depth_range)
    for _ in range(40):
        t_z = z - anchor[2]
        ray = (target_px - [K[0, 2], K[1, 2]]) / [K[0, 0], K[1, 1]]
        trans = np.array([0.0, 0.0, t_z])
        trans[:2] = ray * (centre[2] + t_z) - centre[:2]
        cam = pts + trans
        if (cam[:, 2] > 0.05).all():
            uvw = cam @ K.T
            uv = uvw[:, :2] / uvw[:, 2:3]
            inside = ((uv >= margin_px) & (uv <= [width - 1 - margin_px, height - 1 - margin_px]))
            if inside.all():
                return trans
        z += 0.05
    raise HoprepError("could not fit the hand-object pair in the camera's view")
