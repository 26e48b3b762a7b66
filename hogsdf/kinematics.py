"""MANO forward kinematics in torch, and inverse kinematics from 21 joints.

The forward pass follows the numpy layer of ``hoprep.mano`` (linear blend skinning with shape
and pose blend shapes, fingertips appended from vertices, 21-joint order) so that gradients
and GPUs are available; its arrays come from ``hoprep.mano``'s model object.

Inverse kinematics turns 21 joints into the 16 MANO rotations using the template's limb
lengths: the wrist rotation is the least-squares (Kabsch) rotation of the template palm onto
the predicted palm, then each finger bone's template direction is rotated onto the predicted
direction, composing rotations down each chain. The twist about each bone is not observable
from joints; the solver returns the minimal (twist-free) rotation.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hoprep.mano import JOINT_REORDER_21

# MANO 16 order: 0 wrist, 1-3 index, 4-6 middle, 7-9 little, 10-12 ring, 13-15 thumb.
# 21 order: wrist, thumb1-4, index1-4, middle1-4, ring1-4, pinky1-4; 16..20 of the
# concatenation [16 joints, 5 tips (thumb, index, middle, ring, little)] are the tips
# (hoprep.mano.JOINT_REORDER_21).
TO_21 = [int(i) for i in JOINT_REORDER_21]
# For every MANO joint 1..15: the 21-index of the joint and of its child along the finger.
_MANO_TO_21 = {m: i for i, m in enumerate(TO_21) if m < 16}
_CHILD_21 = {
    1: 6, 2: 7, 3: 8, 4: 10, 5: 11, 6: 12, 7: 18, 8: 19, 9: 20,
    10: 14, 11: 15, 12: 16, 13: 2, 14: 3, 15: 4,
}
# Palm: the wrist and the bases of index, middle, little and ring (MANO 1, 4, 7, 10); the
# release's ``common/mano/inverse_kinematics.py`` (``ik_solver_mano``) adds the thumb base (13).
_PALM_MANO = [1, 4, 7, 10]
_PALM_MANO_RELEASE = [1, 4, 7, 10, 13]


def rodrigues(aa: torch.Tensor) -> torch.Tensor:
    """Axis-angle (..., 3) radians -> rotation matrices (..., 3, 3); smooth at zero."""
    theta2 = (aa * aa).sum(-1, keepdim=True)[..., None]
    small = theta2 < 1e-12
    # R = I + sin(t)/t [aa]x + (1 - cos t)/t^2 [aa]x^2, with Taylor terms near zero so that
    # both the value and the gradient stay finite there.
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(t2)
    a = torch.where(small, 1 - theta2 / 6, torch.sin(t) / t)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(t)) / t2)
    x, y, z = aa.unbind(-1)
    zeros = torch.zeros_like(x)
    k = torch.stack([zeros, -z, y, z, zeros, -x, -y, x, zeros], -1).reshape(aa.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def matrix_to_axis_angle(rot: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi]."""
    # Through the quaternion: stable near 0 and pi, unlike acos((trace - 1) / 2) alone.
    m = rot
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack([
        1 + tr, 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
        1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
    ], -1)
    best = cands.argmax(-1, keepdim=True)
    r = torch.sqrt(cands.clamp_min(1e-12))
    w_, x_, y_, z_ = [0.5 * r[..., i] for i in range(4)]
    qs = torch.stack([
        torch.stack([w_, (m[..., 2, 1] - m[..., 1, 2]) / (4 * w_), (m[..., 0, 2] - m[..., 2, 0]) / (4 * w_),
                     (m[..., 1, 0] - m[..., 0, 1]) / (4 * w_)], -1),
        torch.stack([(m[..., 2, 1] - m[..., 1, 2]) / (4 * x_), x_, (m[..., 0, 1] + m[..., 1, 0]) / (4 * x_),
                     (m[..., 0, 2] + m[..., 2, 0]) / (4 * x_)], -1),
        torch.stack([(m[..., 0, 2] - m[..., 2, 0]) / (4 * y_), (m[..., 0, 1] + m[..., 1, 0]) / (4 * y_), y_,
                     (m[..., 1, 2] + m[..., 2, 1]) / (4 * y_)], -1),
        torch.stack([(m[..., 1, 0] - m[..., 0, 1]) / (4 * z_), (m[..., 0, 2] + m[..., 2, 0]) / (4 * z_),
                     (m[..., 1, 2] + m[..., 2, 1]) / (4 * z_), z_], -1),
    ], -2)
    q = torch.take_along_dim(qs, best[..., None].expand(best.shape[:-1] + (1, 4)), -2)[..., 0, :]
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0)      # w >= 0: angle in [0, pi]
    vec = q[..., 1:]
    sin_half = vec.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, q[..., :1])
    return vec / sin_half.clamp_min(1e-12) * angle


class TorchMano(nn.Module):
    """Differentiable MANO layer (full 48-value axis-angle pose, metres).

    Parameters
    ----------
    model : hoprep.mano model
        The loaded model (``load_mano``); its template, blend shapes, regressor, skinning
        weights, kinematic tree and fingertip vertex ids are copied into buffers.
    """

    def __init__(self, model):
        super().__init__()
        jreg = model.J_regressor
        jreg = jreg.toarray() if hasattr(jreg, "toarray") else np.asarray(jreg)
        parents = np.asarray(model.parents, dtype=np.int64)
        tips = np.asarray(model.tip_vertex_ids, dtype=np.int64)
        f32 = torch.float32
        # Not persistent: checkpoints must never carry MANO arrays (licensed data).
        reg = lambda n, t: self.register_buffer(n, t, persistent=False)  # noqa: E731
        reg("v_template", torch.tensor(np.array(model.v_template), dtype=f32))
        sd = np.asarray(model.shapedirs)
        reg("shapedirs", torch.tensor(sd.reshape(sd.shape[0], 3, -1)[..., :10], dtype=f32))
        reg("posedirs", torch.tensor(np.array(model.posedirs), dtype=f32))
        reg("j_regressor", torch.tensor(np.array(jreg), dtype=f32))
        reg("weights", torch.tensor(np.array(model.weights), dtype=f32))
        reg("parents", torch.tensor(parents))
        reg("tips", torch.tensor(tips))

    def rest(self, betas: torch.Tensor | None = None):
        """Rest vertices (B, 778, 3) and rest joints (B, 16, 3) for ``betas`` (B, 10) or zeros."""
        if betas is None:
            betas = torch.zeros(1, 10, dtype=self.v_template.dtype, device=self.v_template.device)
        v = self.v_template + torch.einsum("vck,bk->bvc", self.shapedirs, betas)
        return v, torch.einsum("jv,bvc->bjc", self.j_regressor, v)

    def forward(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                trans: torch.Tensor | None = None) -> dict:
        """Pose the hand.

        Parameters
        ----------
        pose : (B, 48) axis-angle, MANO joint order.
        betas : (B, 10) or None.
        trans : (B, 3) metres or None.

        Returns
        -------
        dict with ``vertices`` (B, 778, 3), ``joints`` (B, 21, 3), ``rotations`` (B, 16, 3, 3)
        global joint rotations and ``positions`` (B, 16, 3) posed joint positions.
        """
        b = pose.shape[0]
        v_shaped, j_rest = self.rest(betas)
        v_shaped, j_rest = v_shaped.expand(b, -1, -1), j_rest.expand(b, -1, -1)
        rots_local = rodrigues(pose.reshape(b, 16, 3))
        eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
        pose_feat = (rots_local[:, 1:] - eye).reshape(b, -1)
        v_posed = v_shaped + torch.einsum("vck,bk->bvc", self.posedirs, pose_feat)
        rots, pos = forward_chain(rots_local, j_rest, self.parents.tolist())
        # Skinning transforms: rotate about the rest joint, then move it to its posed place.
        t_skin = pos - torch.einsum("bjcd,bjd->bjc", rots, j_rest)
        w = self.weights
        r_v = torch.einsum("vj,bjcd->bvcd", w, rots)
        t_v = torch.einsum("vj,bjc->bvc", w, t_skin)
        verts = torch.einsum("bvcd,bvd->bvc", r_v, v_posed) + t_v
        joints = torch.cat([pos, verts[:, self.tips]], 1)[:, TO_21]
        if trans is not None:
            verts, joints, pos = verts + trans[:, None], joints + trans[:, None], pos + trans[:, None]
        return {"vertices": verts, "joints": joints, "rotations": rots, "positions": pos}


def forward_chain(rots_local: torch.Tensor, j_rest: torch.Tensor, parents: list[int]):
    """Compose local rotations (B, 16, 3, 3) down the tree; return global rotations and posed joints."""
    rots = [rots_local[:, 0]]
    pos = [j_rest[:, 0]]
    for j in range(1, len(parents)):
        p = parents[j]
        rots.append(rots[p] @ rots_local[:, j])
        pos.append(pos[p] + torch.einsum("bcd,bd->bc", rots[p], j_rest[:, j] - j_rest[:, p]))
    return torch.stack(rots, 1), torch.stack(pos, 1)


def _kabsch(src: torch.Tensor, dst: torch.Tensor, reflection_fix: bool = True) -> torch.Tensor:
    """Rotation R (B, 3, 3) minimising sum |R src_k - dst_k|^2 for (B, K, 3) vectors.

    ``reflection_fix``: where the unconstrained fit ``V U^T`` is a reflection (det -1), flip
    the axis of the smallest singular value (the proper rotation closest to the fit); without
    it (the release), such an item gets the identity.
    """
    h = src.transpose(1, 2) @ dst
    u, _, vt = torch.linalg.svd(h)
    fit = vt.transpose(1, 2) @ u.transpose(1, 2)
    d = torch.sign(torch.linalg.det(fit))
    if not reflection_fix:
        eye = torch.eye(3, dtype=fit.dtype, device=fit.device).expand_as(fit)
        return torch.where((d > 0)[:, None, None], fit, eye)
    diag = torch.ones_like(h[:, 0])
    diag = torch.stack([diag[:, 0], diag[:, 1], d], -1)
    return vt.transpose(1, 2) @ torch.diag_embed(diag) @ u.transpose(1, 2)


def wrist_rotation(rest21: torch.Tensor, joints: torch.Tensor, conventions: str = "ours") -> torch.Tensor:
    """The wrist's global rotation (B, 3, 3): Kabsch of the template palm bones (wrist to
    finger bases, ``rest21`` (B, 21, 3)) onto those of ``joints`` (B, 21, 3).

    ``ours``: the index, middle, little and ring bases, reflection-corrected; ``release``: the
    five bases including the thumb's, and the identity where the fit is a reflection.
    """
    if conventions not in ("ours", "release"):
        raise ValueError(f"unknown conventions {conventions!r}")
    palm = [_MANO_TO_21[m] for m in (_PALM_MANO_RELEASE if conventions == "release" else _PALM_MANO)]
    return _kabsch(rest21[:, palm] - rest21[:, :1], joints[:, palm] - joints[:, :1],
                   reflection_fix=conventions == "ours")


def _align(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Minimal axis-angle (B, 3) rotating unit direction ``u`` onto ``v`` (both (B, 3))."""
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    axis = torch.cross(u, v, dim=-1)
    s = axis.norm(dim=-1, keepdim=True)
    angle = torch.atan2(s, (u * v).sum(-1, keepdim=True))
    return axis / s.clamp_min(1e-9) * angle


def inverse_kinematics(mano: TorchMano, joints: torch.Tensor, betas: torch.Tensor | None = None,
                       conventions: str = "ours") -> torch.Tensor:
    """Solve the 48-value MANO pose whose bone directions match ``joints``.

    Parameters
    ----------
    mano : TorchMano
    joints : (B, 21, 3) float, metres, 21-joint order (any frame; translation is ignored).
    betas : (B, 10) or None
        Shape whose rest limb lengths are used (template when None).
    conventions : ``"ours"`` or ``"release"``: the wrist rotation's fit (:func:`wrist_rotation`).

    Returns
    -------
    (B, 48) axis-angle pose. Forward kinematics of it reproduces the bone directions of
    ``joints`` exactly and their positions up to the template's limb lengths.
    """
    if joints.ndim != 3 or joints.shape[1:] != (21, 3):
        raise ValueError(f"joints must be (B, 21, 3), got {tuple(joints.shape)}")
    b = joints.shape[0]
    v_rest, j_rest = mano.rest(betas)
    rest21 = torch.cat([j_rest, v_rest[:, mano.tips]], 1)[:, TO_21].expand(b, -1, -1)
    r0 = wrist_rotation(rest21, joints, conventions)
    parents = mano.parents.tolist()
    glob = {0: r0}
    pose = [matrix_to_axis_angle(r0)]
    for j in range(1, 16):
        i, c = _MANO_TO_21[j], _CHILD_21[j]
        rp = glob[parents[j]]
        target = torch.einsum("bdc,bd->bc", rp, joints[:, c] - joints[:, i])   # R_p^T d
        aa = _align(rest21[:, c] - rest21[:, i], target)
        glob[j] = rp @ rodrigues(aa)
        pose.append(aa)
    return torch.cat(pose, -1)
