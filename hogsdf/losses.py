"""Training losses of gSDF (Eq. 10): clamped L1 SDF losses for hand and object, the joint
loss (L2 plus the ordinal depth loss over random virtual views), the object-centre loss and
the hand-part classification loss.

Joint and centre errors are measured in the network frame (wrist-relative metres times
``recon_scale / 2``), the same units as the SDF values.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def clamped_l1(pred: torch.Tensor, target: torch.Tensor, clamp: float) -> torch.Tensor:
    """Clamped L1 (DeepSDF) that keeps a gradient where the prediction sits on the wrong side.

    The target is clamped to [-clamp, clamp]. The prediction is clamped only towards a
    saturated target (``min(pred, clamp)`` where the target is >= clamp, ``max(pred, -clamp)``
    where it is <= -clamp): this equals ``|clamp(pred) - clamp(target)|`` wherever that has a
    gradient, but a prediction beyond the clamp on the far side (say +0.1 for an inside
    point) is still pulled back, where the plain form gives it no gradient at all and a
    decoder that drifts there never recovers.
    """
    t = target.clamp(-clamp, clamp)
    p = torch.where(t >= clamp, pred.clamp(max=clamp), torch.where(t <= -clamp, pred.clamp(min=-clamp), pred))
    return (p - t).abs().mean()


def random_rotations(n: int, generator: torch.Generator | None = None, dtype=torch.float32) -> torch.Tensor:
    """(n, 3, 3) rotations drawn uniformly (normalised Gaussian quaternions)."""
    q = torch.randn(n, 4, generator=generator, dtype=dtype)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1).reshape(n, 3, 3)


def ordinal_depth_loss(pred: torch.Tensor, target: torch.Tensor, rotations: torch.Tensor,
                       tie: float = 0.01, sharpness: float = 20.0) -> torch.Tensor:
    """Ordinal depth loss over virtual views.

    For every view (a rotation of the joints about the wrist) and every joint pair, a
    logistic ranking loss ``log(1 + exp(-r * k * (z_i - z_j)))`` where the ground truth
    orders the pair (``r`` = sign of the true depth difference, ``k`` the sharpness), and
    ``(z_i - z_j)^2`` where the true difference is below ``tie``.

    Parameters
    ----------
    pred, target : (B, J, 3) wrist-relative joints (network frame).
    rotations : (V, 3, 3) virtual views.
    """
    zp = torch.einsum("vc,bjc->bvj", rotations[:, 2], pred)
    zt = torch.einsum("vc,bjc->bvj", rotations[:, 2], target)
    dp = zp[..., :, None] - zp[..., None, :]
    dt = zt[..., :, None] - zt[..., None, :]
    ordered = dt.abs() >= tie
    rank = F.softplus(-torch.sign(dt) * sharpness * dp) / sharpness
    loss = torch.where(ordered, rank, dp ** 2)
    j = pred.shape[1]
    return loss.sum((-1, -2)).mean() / (j * (j - 1))


def part_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over hand parts; labels -1 (far from the hand) are ignored."""
    if not (labels >= 0).any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1).long(), ignore_index=-1)


def gsdf_loss(out: dict, batch: dict, cfg, generator: torch.Generator | None = None) -> tuple:
    """Total loss of Eq. (10) and its named terms (floats, for logging).

    ``out`` holds the network's ``hand_sdf``, ``hand_cls``, ``obj_sdf``, ``joints``, ``center``;
    ``batch`` the targets ``hand_sdf``, ``obj_sdf``, ``labels`` (at the same points), ``joints``, ``center``,
    ``wrist`` (camera metres) as produced by :mod:`hogsdf.data`.
    """
    s = cfg.recon_scale / 2
    wrist = batch["wrist"][:, None]
    pj, tj = (out["joints"] - wrist) * s, (batch["joints"] - wrist) * s
    terms = {
        "joints": ((pj - tj) ** 2).sum(-1).mean(),
        "center": ((out["center"] - batch["center"]) * s).pow(2).sum(-1).mean(),
    }
    if "hand_sdf" in out:  # absent in the pose warm-up (model.forward(pose_only=True))
        terms.update(hand_sdf=clamped_l1(out["hand_sdf"], batch["hand_sdf"], cfg.clamp_dist),
                     obj_sdf=clamped_l1(out["obj_sdf"], batch["obj_sdf"], cfg.clamp_dist),
                     cls=part_loss(out["hand_cls"], batch["labels"]))
    if cfg.w_ordinal > 0 and cfg.ordinal_views > 0:
        rots = random_rotations(cfg.ordinal_views, generator).to(pj)
        terms["ordinal"] = ordinal_depth_loss(pj - pj[:, :1], tj - tj[:, :1], rots)
    weights = {"hand_sdf": cfg.w_hand_sdf, "obj_sdf": cfg.w_obj_sdf, "cls": cfg.w_cls,
               "joints": cfg.w_joints, "center": cfg.w_center, "ordinal": cfg.w_ordinal}
    total = sum(weights[k] * v for k, v in terms.items())
    logged = {k: float(v.detach()) for k, v in terms.items()}
    logged["total"] = float(total.detach())
    if not math.isfinite(logged["total"]):
        raise FloatingPointError(f"non-finite loss: {logged}")
    return total, logged
