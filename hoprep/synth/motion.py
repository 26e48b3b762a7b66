"""Short grasping videos for the DexYCB layout: the hand moves smoothly into a grasp and lifts.

World frame: the table is the plane z = 0 (z up, metres). The grasp of
:func:`hoprep.synth.scene.make_grasp` is turned so that the back of the hand faces up, then put
on the table so the object rests on it. Over the frames the hand comes from above and behind
(position interpolated, rotation slerped, fingers closing from a flatter pose) until the grasp
frame (60 % of the video), then hand and object lift together by up to 8 cm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hoprep.synth.grasp import pca_from_full
from hoprep.synth.scene import Grasp

__all__ = ["Motion", "grasp_on_table", "resting_pose", "hand_track", "hand_frames", "smoothstep"]

GRASP_AT = 0.6       # share of the video at which the grasp is reached
LIFT_M = 0.08        # lift after the grasp
APPROACH_M = 0.12    # start height of the hand above its grasp position
OPEN_SHARE = 0.3     # finger pose at frame 0, as a share of the grasp's finger pose


def smoothstep(t):
    """3t^2 - 2t^3 on [0, 1] (clipped): zero velocity at both ends."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass
class Motion:
    """Per-frame world-frame hand and grasped-object motion of one video (F frames).

    Attributes
    ----------
    rot : (F, 3, 3) hand root rotation (world)
    finger : (F, 45) finger axis-angles (not PCA)
    wrist : (F, 3) wrist (MANO root) position, metres
    obj_lift : (F, 3) translation added to the grasped object's table pose
    """

    rot: np.ndarray
    finger: np.ndarray
    wrist: np.ndarray
    obj_lift: np.ndarray


def _pose(rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, trans
    return T


def grasp_on_table(rng: np.random.Generator, grasp: Grasp, normal: np.ndarray,
                   obj_verts: np.ndarray, xy_range: float = 0.08) -> np.ndarray:
    """(4, 4) grasp frame -> world: back of the hand up, object resting on z = 0.

    ``normal`` is the palm normal in the grasp frame; ``obj_verts`` the object's rest-frame
    vertices.
    """
    up, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [-np.asarray(normal)])
    yaw = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi))
    rot = (yaw * up).as_matrix()
    obj_world = (obj_verts @ grasp.obj_rot.T + grasp.obj_trans) @ rot.T
    centre = rot @ grasp.obj_trans
    trans = np.array([rng.uniform(-xy_range, xy_range) - centre[0],
                      rng.uniform(-xy_range, xy_range) - centre[1], -obj_world[:, 2].min()])
    return _pose(rot, trans)


def resting_pose(rng: np.random.Generator, verts: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(4, 4) rest -> world pose of an object lying on the table at ``xy``, random yaw."""
    rot = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
    world = verts @ rot.T
    return _pose(rot, np.array([xy[0], xy[1], -world[:, 2].min()]))


def hand_track(rng: np.random.Generator, grasp: Grasp, to_world: np.ndarray,
               num_frames: int) -> Motion:
    """The hand's approach-grasp-lift motion over ``num_frames`` frames (module docstring)."""
    f = np.arange(num_frames, dtype=np.float64)
    f_grasp = max(1.0, GRASP_AT * (num_frames - 1))
    p = smoothstep(f / f_grasp)
    lift = LIFT_M * smoothstep((f - f_grasp) / max(1.0, num_frames - 1 - f_grasp))
    rot_grasp = Rotation.from_matrix(to_world[:3, :3]) * Rotation.from_rotvec(grasp.global_rot)
    rot_start = Rotation.from_rotvec(rng.normal(0.0, 0.25, 3)) * rot_grasp
    slerp = Slerp([0.0, 1.0], Rotation.concatenate([rot_start, rot_grasp]))
    wrist_grasp = to_world[:3, :3] @ grasp.joints[0] + to_world[:3, 3]
    offset = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), APPROACH_M])
    finger_grasp = grasp.full_pose[3:]
    finger = (OPEN_SHARE + (1 - OPEN_SHARE) * p)[:, None] * finger_grasp[None]
    up = np.array([0.0, 0.0, 1.0])
    return Motion(rot=slerp(p).as_matrix(), finger=finger,
                  wrist=wrist_grasp + (1 - p)[:, None] * offset + lift[:, None] * up,
                  obj_lift=lift[:, None] * up)


def hand_frames(motion: Motion, model, layer, betas: np.ndarray):
    """World-frame MANO output per frame: ``(vertices (F,778,3), joints (F,21,3), J0 (3,))``.

    ``J0`` is the rest root joint for ``betas``: the global rotation turns about it, so the
    hand with translation ``trans`` has its wrist at ``J0 + trans``.
    """
    n = len(motion.rot)
    pca = np.stack([pca_from_full(model, fp, flat_hand_mean=True) for fp in motion.finger])
    pose = np.concatenate([Rotation.from_matrix(motion.rot).as_rotvec(), pca], axis=1)
    out = layer(pose, betas=np.broadcast_to(betas, (n, len(betas))))
    j0 = out.joints[0, 0].copy()
    shift = motion.wrist - out.joints[:, 0]
    return out.vertices + shift[:, None], out.joints + shift[:, None], j0
