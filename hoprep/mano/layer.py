"""The MANO hand layer in numpy: pose -> vertices, joints, transforms, batched.

Forward kinematics and linear blend skinning, vectorised over a batch of B hands: shape blend
shapes, joint regression, Rodrigues, pose blend shapes (``lrotmin``: the 15 non-root
``R - I`` flattened), the kinematic chain level by level, and skinning as matrix products.
Metres in, metres out (manopth multiplies by 1000; this layer does not).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoprep.mano.loader import ManoModel

# 16 MANO joints + 5 tips (thumb, index, middle, ring, little) -> wrist, thumb1-4, index1-4,
# middle1-4, ring1-4, pinky1-4 (the order of ObMan, DexYCB and gSDF).
JOINT_REORDER_21 = np.array([0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19,
                             7, 8, 9, 20])
# gSDF's layer returns the 16 global frames as wrist, thumb1-3, index1-3, middle1-3, ring1-3,
# little1-3: ``transforms[:, GSDF_TRANSFORM_ORDER]`` gives that order.
GSDF_TRANSFORM_ORDER = np.array([0, 13, 14, 15, 1, 2, 3, 4, 5, 6, 10, 11, 12, 7, 8, 9])
CHUNK = 32   # hands per vectorised pass (intermediates stay in cache)
JOINT_NAMES_21 = ("wrist",) + tuple(f"{f}{k}" for f in ("thumb", "index", "middle", "ring", "pinky")
                                    for k in range(1, 5))


@dataclass(frozen=True)
class ManoOutput:
    """Output of :class:`ManoLayer` for B hands (metres).

    Attributes
    ----------
    vertices : (B, 778, 3) float64
    joints : (B, 21, 3) float64, in ``JOINT_NAMES_21`` order
    full_pose : (B, 48) float64, axis-angle: global rotation then joints 1-15
    transforms : (B, 16, 4, 4) float64
        Global frame of each MANO joint: rotation, and the posed joint position as translation
        (after centring and ``trans``). The skinning transform of joint j is
        ``transforms[:, j] @ [[I, -J_rest_j], [0, 1]]``.
    """

    vertices: np.ndarray
    joints: np.ndarray
    full_pose: np.ndarray
    transforms: np.ndarray


def rodrigues(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) (radians).

    Exact at zero: the coefficients switch to their Taylor series below 1e-4 rad.
    """
    w = np.asarray(axis_angle, dtype=np.float64)
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joints grouped by depth in the tree (root first), so each level is one batched product."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        if parents[j] >= j or parents[j] < 0:
            raise ValueError("kintree parents must precede their children")
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(1, depth.max() + 1)]


class ManoLayer:
    """Batched MANO forward pass (numpy).

    Parameters
    ----------
    model : ManoModel
        From :func:`hoprep.mano.load_mano`.
    use_pca : bool
        Pose given as 3 global axis-angle values + ``ncomps`` PCA coefficients; otherwise 48
        axis-angle values.
    ncomps : int
        Number of PCA components used (1-45).
    flat_hand_mean : bool
        If False, ``hands_mean`` is added to the 45 finger values (both modes, as manopth).
    center_idx : int or None
        If set, vertices, joints and transforms are translated so that joint ``center_idx`` of
        the 21-joint order is at the origin, before ``trans`` is added.
    """

    def __init__(self, model: ManoModel, use_pca: bool = True, ncomps: int = 45,
                 flat_hand_mean: bool = True, center_idx: int | None = None):
        if not 1 <= ncomps <= 45:
            raise ValueError(f"ncomps must be in 1..45, got {ncomps}")
        if center_idx is not None and not 0 <= center_idx < 21:
            raise ValueError(f"center_idx must be in 0..20 or None, got {center_idx}")
        self.model, self.use_pca, self.ncomps = model, use_pca, ncomps
        self.flat_hand_mean, self.center_idx = flat_hand_mean, center_idx
        self.n_pose = 3 + ncomps if use_pca else 48
        self._mean = np.zeros(45) if flat_hand_mean else np.asarray(model.hands_mean)
        self._components = np.asarray(model.hands_components)[:ncomps]
        n_verts = model.v_template.shape[0]
        self._posedirs = np.asarray(model.posedirs).reshape(n_verts * 3, -1)
        self._shapedirs = np.asarray(model.shapedirs).reshape(n_verts * 3, -1)
        self._levels = _depth_levels(model.parents)
        # Joints are linear in the betas: regress the template and each shape direction once.
        regressor = np.asarray(model.J_regressor)
        self._joints_template = regressor @ np.asarray(model.v_template)
        self._joints_shapedirs = np.einsum("jv,vck->jck", regressor, np.asarray(model.shapedirs)
                                           ).reshape(-1, self._shapedirs.shape[1])

    def full_pose(self, pose: np.ndarray) -> np.ndarray:
        """The (B, 48) axis-angle pose of a (B, n_pose) layer input."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.ndim != 2 or pose.shape[1] != self.n_pose:
            raise ValueError(f"pose must be (B, {self.n_pose}), got {pose.shape}")
        fingers = pose[:, 3:] @ self._components if self.use_pca else pose[:, 3:]
        return np.concatenate([pose[:, :3], self._mean + fingers], axis=1)

    def __call__(self, pose, betas=None, trans=None) -> ManoOutput:
        """Pose B hands.

        Parameters
        ----------
        pose : (B, 3 + ncomps) or (B, 48) float
            Radians (axis-angle) / PCA coefficients.
        betas : (B, n_betas) or (n_betas,) float, optional
            Shape coefficients (MANO: 10); zeros if omitted.
        trans : (B, 3) or (3,) float, optional
            Translation, metres, added last.

        Returns
        -------
        ManoOutput
            Vertices, 21 joints, full pose and 16 global joint frames (metres).
        """
        full = self.full_pose(pose)
        batch = len(full)
        betas = self._per_hand(betas, batch, "betas", self._shapedirs.shape[1])
        trans = self._per_hand(trans, batch, "trans", 3)
        n_verts, n_joints = self.model.v_template.shape[0], len(self.model.parents)
        out = ManoOutput(vertices=np.empty((batch, n_verts, 3)), joints=np.empty((batch, 21, 3)),
                         full_pose=full, transforms=np.empty((batch, n_joints, 4, 4)))
        # Chunks keep the (chunk, 778, 3, 4) skinning intermediates small and in cache; each
        # chunk writes straight into its slice of the output.
        for i in range(0, batch, CHUNK):
            part = slice(i, i + CHUNK)
            self._forward(full[part], None if betas is None else betas[part],
                          None if trans is None else trans[part],
                          out.vertices[part], out.joints[part], out.transforms[part])
        return out

    @staticmethod
    def _per_hand(values, batch: int, name: str, width: int) -> np.ndarray | None:
        """(batch, k) float64 from (k,) or (1, k) or (batch, k); k <= width (k == 3 for trans)."""
        if values is None:
            return None
        values = np.atleast_2d(np.asarray(values, dtype=np.float64))
        ok = values.ndim == 2 and len(values) in (1, batch)
        ok = ok and (values.shape[1] <= width if name == "betas" else values.shape[1] == width)
        if not ok:
            raise ValueError(f"{name} must be ({batch}, {'<= ' if name == 'betas' else ''}{width}), "
                             f"got {values.shape}")
        return np.broadcast_to(values, (batch, values.shape[1]))

    def _forward(self, full: np.ndarray, betas: np.ndarray | None, trans: np.ndarray | None,
                 verts: np.ndarray, joints: np.ndarray, transforms: np.ndarray) -> None:
        """One chunk: fill ``verts`` (b, 778, 3), ``joints`` (b, 21, 3), ``transforms``."""
        batch = len(full)
        model = self.model
        n_verts = model.v_template.shape[0]
        v_shaped = np.broadcast_to(model.v_template, (batch, n_verts, 3))
        rest_joints = np.broadcast_to(self._joints_template, (batch, len(model.parents), 3))
        if betas is not None:
            k = betas.shape[1]
            v_shaped = v_shaped + (betas @ self._shapedirs[:, :k].T).reshape(batch, n_verts, 3)
            joint_shift = betas @ self._joints_shapedirs[:, :k].T
            rest_joints = rest_joints + joint_shift.reshape(batch, len(model.parents), 3)
        rot = rodrigues(full.reshape(batch, len(model.parents), 3))
        lrotmin = (rot[:, 1:] - np.eye(3)).reshape(batch, self._posedirs.shape[1])
        # Homogeneous posed vertices: one contiguous contraction below applies the transforms.
        v_posed = np.empty((batch, n_verts, 4))
        v_posed[..., :3] = v_shaped + (lrotmin @ self._posedirs.T).reshape(batch, n_verts, 3)
        v_posed[..., 3] = 1.0
        glob = self._chain(rot, rest_joints)
        # Skinning transforms: undo the rest joint position, then apply the global frame.
        skin = glob[:, :, :3, :].copy()
        skin[:, :, :, 3] -= np.einsum("bjrc,bjc->bjr", glob[:, :, :3, :3], rest_joints)
        blended = (model.weights @ skin.reshape(batch, len(model.parents), 12)).reshape(batch, n_verts, 3, 4)
        np.einsum("bvrc,bvc->bvr", blended, v_posed, out=verts)
        tips = verts[:, model.tip_vertex_ids]
        joints[:] = np.concatenate([glob[:, :, :3, 3], tips], axis=1)[:, JOINT_REORDER_21]
        offset = np.zeros((batch, 1, 3))
        if self.center_idx is not None:
            offset = offset - joints[:, self.center_idx: self.center_idx + 1]
        if trans is not None:
            offset = offset + trans[:, None]
        if self.center_idx is not None or trans is not None:
            verts += offset
            joints += offset
            glob[:, :, :3, 3] += offset
        transforms[:] = glob

    def _chain(self, rot: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Global joint frames (B, 16, 4, 4) from local rotations and rest joint positions."""
        batch, n = rot.shape[:2]
        parents = self.model.parents
        local = np.zeros((batch, n, 4, 4))
        local[:, :, :3, :3] = rot
        local[:, :, 3, 3] = 1.0
        local[:, 0, :3, 3] = joints[:, 0]
        local[:, 1:, :3, 3] = joints[:, 1:] - joints[:, parents[1:]]
        glob = local.copy()
        for level in self._levels:
            glob[:, level] = glob[:, parents[level]] @ local[:, level]
        return glob
