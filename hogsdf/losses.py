"""Training losses of gSDF (Eq. 10): clamped L1 SDF losses for hand and object, the joint
loss (L2 plus an ordinal loss over random virtual views), the object-centre loss and the
hand-part classification loss.

Joint errors are measured in the network frame (wrist-relative metres times
``recon_scale / 2``), the same units as the SDF values, summed over xyz (``joint_loss=
"net_sum"``), or, as in the release's pose stage (``"mse_m"``), as the mean squared error in
metres with the ordinal loss on the joints in metres; the centre error in the network frame
summed over xyz (``center_loss="net_sum"``) or, as in the release, as the mean squared error
in metres (``"mse_m"``). Which terms a step has depends on the training stage: ``pose`` (the
pose network alone: joints and ordinal), ``sdf`` (the pose network frozen: SDF and centre
losses) or ``joint`` (everything).
"""

from __future__ import annotations

import itertools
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


def masked_sdf_l1(pred: torch.Tensor, target: torch.Tensor, clamp: float, mask: torch.Tensor | None,
                  one_sided: bool = True) -> torch.Tensor:
    """Mean clamped L1 over the points where ``mask`` is true (all points when None).

    ``one_sided``: :func:`clamped_l1`'s form; else the release's ``|clamp(pred) - clamp(target)|``
    (no gradient where the prediction is beyond the clamp).
    """
    if mask is not None:
        pred, target = pred[mask], target[mask]
    if one_sided:
        return clamped_l1(pred, target, clamp)
    return (pred.clamp(-clamp, clamp) - target.clamp(-clamp, clamp)).abs().mean()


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


# MANO joint order: wrist, then four joints per finger; each bone runs parent -> joint.
_PARENTS = [0, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19]
_JOINT_PAIRS = torch.tensor(list(itertools.combinations(range(21), 2)))
_BONE_PAIRS = torch.tensor(list(itertools.combinations(range(20), 2)))


def hemisphere_views(n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(n + 1, 3) unit view directions: the camera's (0, 0, 1), then ``n`` drawn uniformly on
    the front hemisphere (z = u, u uniform in [0, 1))."""
    theta = torch.rand(n, generator=generator) * 2 * math.pi
    u = torch.rand(n, generator=generator)
    r = torch.sqrt(1 - u * u)
    return torch.cat([torch.tensor([[0.0, 0.0, 1.0]]), torch.stack([r * theta.cos(), r * theta.sin(), u], -1)])


def hand_ordinal_loss(pred: torch.Tensor, target: torch.Tensor, views: torch.Tensor,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """The release's joint- and part-level ordinal loss (``HandOrdLoss``).

    Joint level: for a random third of the 210 joint pairs and every view ``v``, the relation
    ``(p_i - p_j) . v``; the loss ``log(1 + relu(-sign(true) * predicted))``, averaged. Part
    level: the same for a random third of the 190 pairs of the 20 bones with the relation
    ``(b_i x b_j) . v`` and ``relu(-sign(true) * predicted)``. The sum of the two.

    Parameters
    ----------
    pred, target : (B, 21, 3) joints.
    views : (V, 3) view directions (:func:`hemisphere_views`).
    """
    v = views.to(pred)
    jp = _JOINT_PAIRS[torch.randperm(len(_JOINT_PAIRS), generator=generator)[: len(_JOINT_PAIRS) // 3]]
    bp = _BONE_PAIRS[torch.randperm(len(_BONE_PAIRS), generator=generator)[: len(_BONE_PAIRS) // 3]]

    def joint_rel(j):
        return torch.einsum("bpc,vc->bpv", j[:, jp[:, 0]] - j[:, jp[:, 1]], v)

    def part_rel(j):
        bones = (j - j[:, _PARENTS])[:, 1:]
        return torch.einsum("bpc,vc->bpv", torch.cross(bones[:, bp[:, 0]], bones[:, bp[:, 1]], dim=-1), v)

    joint = torch.log1p(F.relu(-torch.sign(joint_rel(target)) * joint_rel(pred))).mean()
    part = F.relu(-torch.sign(part_rel(target)) * part_rel(pred)).mean()
    return joint + part


def part_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over hand parts; labels -1 (far from the hand) are ignored."""
    if not (labels >= 0).any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1).long(), ignore_index=-1)


def source_masks(n: int, epoch: int, cfg, device=None) -> tuple:
    """Points of the hand (first ``n // 2``) and object files seen by each decoder's loss:
    ``(hand_mask, obj_mask)`` (N,) before ``cfg.sdf_add_epoch``, ``(None, None)`` (all) from it."""
    if epoch >= cfg.sdf_add_epoch:
        return None, None
    hand = torch.arange(n, device=device) < n // 2
    return hand, ~hand


def gsdf_loss(out: dict, batch: dict, cfg, generator: torch.Generator | None = None, epoch: int = 0,
              stage: str = "joint") -> tuple:
    """Total loss of Eq. (10) and its named terms (floats, for logging).

    ``out`` holds the network's ``hand_sdf``, ``hand_cls``, ``obj_sdf``, ``joints``, ``center``;
    ``batch`` the targets ``hand_sdf``, ``obj_sdf``, ``labels`` (at the same points), ``joints``, ``center``,
    ``wrist`` (camera metres) as produced by :mod:`hogsdf.data`. ``epoch`` (0-based) decides the
    SDF losses' points (:func:`source_masks`); ``stage`` which terms there are (module docstring).
    """
    s = cfg.recon_scale / 2
    wrist = batch["wrist"][:, None]
    if cfg.joint_loss == "mse_m":   # the release's pose stage: camera-frame metres
        pj, tj = out["joints"], batch["joints"]
    else:
        pj, tj = (out["joints"] - wrist) * s, (batch["joints"] - wrist) * s
    terms = {}
    if stage != "sdf":  # the frozen pose network has nothing to learn
        err = (pj - tj) ** 2
        terms["joints"] = err.mean() if cfg.joint_loss == "mse_m" else err.sum(-1).mean()
    if stage != "pose":
        err = out["center"] - batch["center"]
        terms["center"] = (err.pow(2).mean() if cfg.center_loss == "mse_m" else (err * s).pow(2).sum(-1).mean())
    if "hand_sdf" in out:  # absent in the pose warm-up (model.forward(pose_only=True))
        hm, om = source_masks(out["hand_sdf"].shape[1], epoch, cfg, out["hand_sdf"].device)
        one_sided = cfg.sdf_loss == "one_sided"
        terms.update(hand_sdf=masked_sdf_l1(out["hand_sdf"], batch["hand_sdf"], cfg.clamp_dist,
                                            None if hm is None else hm.expand_as(out["hand_sdf"]), one_sided),
                     obj_sdf=masked_sdf_l1(out["obj_sdf"], batch["obj_sdf"], cfg.clamp_dist,
                                           None if om is None else om.expand_as(out["obj_sdf"]), one_sided))
        if cfg.num_classes and cfg.w_cls > 0:
            terms["cls"] = part_loss(out["hand_cls"], batch["labels"])
    if stage != "sdf" and cfg.w_ordinal > 0 and cfg.ordinal_views > 0:
        if cfg.ordinal == "release":
            views = hemisphere_views(cfg.ordinal_views, generator)
            terms["ordinal"] = hand_ordinal_loss(pj, tj, views, generator)
        else:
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
