"""Point features of gSDF: kinematic (Eq. 2-5) and visual (global and geometry-aligned local).

All point coordinates here are in the *network frame*: camera-frame metres relative to the
wrist, times ``recon_scale / 2`` (docs/sample-format.md#how-loaders-read-them). Joint positions and the object centre
are given in that frame too; rotations are frame-independent.

Hand feature (51 = 3 + 16 x 3): the point and its coordinates ``R_j^T (x - t_j)`` in each of
the 16 MANO joint frames (global rotation ``R_j``, posed joint position ``t_j``), listed
wrist first, then the finger bases, the middle and the distal joints (so that the wrist-only
ablation is the first 6 values). Object feature (72 = 3 + 3 + 21 x 3 + 3): the point, the
point relative to the object centre, relative to each of the 21 joints, and in the wrist
frame. Ablations (Tables 1-2): ``none`` (the point only), ``wrist`` (hand: point + wrist
frame), ``center`` (object: point + relative to the centre), ``center_joints`` (69).
The 51 / 72 features are the paper's (Eq. 3 / 5); the release's yaml files train with
``hkine6`` / ``okine6``, which are ``wrist`` and ``center`` here (the ``paper-*`` recipes).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# MANO joints by level: wrist, bases (index, middle, little, ring, thumb), middles, distals.
FRAME_ORDER = [0, 1, 4, 7, 10, 13, 2, 5, 8, 11, 14, 3, 6, 9, 12, 15]


def in_frames(x: torch.Tensor, rots: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Coordinates of points in joint frames.

    Parameters
    ----------
    x : (B, N, 3) points.
    rots : (B, J, 3, 3) global rotations.
    pos : (B, J, 3) frame origins.

    Returns
    -------
    (B, N, J, 3): ``R_j^T (x_n - t_j)``.
    """
    d = x[:, :, None, :] - pos[:, None]
    return torch.einsum("bjdc,bnjd->bnjc", rots, d)


def hand_features(x: torch.Tensor, rots: torch.Tensor, pos: torch.Tensor, variant: str = "kine") -> torch.Tensor:
    """Hand kinematic feature (B, N, 3 | 6 | 51), Eq. (2)-(3)."""
    if variant == "none":
        return x
    order = [0] if variant == "wrist" else FRAME_ORDER
    if variant not in ("wrist", "kine"):
        raise ValueError(f"unknown hand feature variant {variant!r}")
    local = in_frames(x, rots[:, order], pos[:, order])
    return torch.cat([x, local.flatten(2)], -1)


def obj_features(x: torch.Tensor, center: torch.Tensor, joints: torch.Tensor, rots: torch.Tensor,
                 pos: torch.Tensor, variant: str = "kine") -> torch.Tensor:
    """Object kinematic feature (B, N, 3 | 6 | 69 | 72), Eq. (4)-(5).

    Parameters
    ----------
    x : (B, N, 3) points; center : (B, 3) object centre; joints : (B, 21, 3);
    rots, pos : (B, 16, 3, 3), (B, 16, 3) hand joint frames (only the wrist is used).
    """
    if variant == "none":
        return x
    parts = [x, x - center[:, None]]
    if variant in ("center_joints", "kine"):
        parts.append((x[:, :, None] - joints[:, None]).flatten(2))
    if variant == "kine":
        parts.append(in_frames(x, rots[:, :1], pos[:, :1]).flatten(2))
    elif variant not in ("center", "center_joints"):
        raise ValueError(f"unknown object feature variant {variant!r}")
    return torch.cat(parts, -1)


def to_camera(x_net: torch.Tensor, wrist_cam: torch.Tensor, recon_scale: float) -> torch.Tensor:
    """Network frame (B, N, 3) -> camera frame metres, given the wrist (B, 3) in metres."""
    return x_net * (2.0 / recon_scale) + wrist_cam[:, None]


def project(x_cam: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Pinhole projection of camera-frame points (B, N, 3) with K (B, 3, 3) -> pixels (B, N, 2)."""
    uvw = torch.einsum("bij,bnj->bni", k, x_cam)
    return uvw[..., :2] / uvw[..., 2:].clamp_min(1e-6)


def sample_local(feat: torch.Tensor, uv: torch.Tensor, image_size: int, conventions: str = "ours") -> torch.Tensor:
    """Bilinear sampling of a feature map at pixel positions.

    Parameters
    ----------
    feat : (B, C, h, w) feature map covering the whole (image_size x image_size) crop.
    uv : (B, N, 2) pixel coordinates (pixel centres at integers).
    image_size : int
    conventions : ``"ours"``: the grid ``(uv + 0.5) / image_size * 2 - 1`` with
        ``align_corners=False`` (a map cell covers its pixels); ``"release"``
        (``common/utils/sdf_utils.py`` ``pixel_align``): ``uv / image_size * 2 - 1`` with
        ``align_corners=True`` (the map's corner cells centred on the crop's corners).

    Returns
    -------
    (B, N, C); zero for points projecting outside the crop.
    """
    if conventions == "release":
        grid, corners = uv / image_size * 2.0 - 1.0, True
    elif conventions == "ours":
        grid, corners = (uv + 0.5) / image_size * 2.0 - 1.0, False
    else:
        raise ValueError(f"unknown conventions {conventions!r}")
    out = F.grid_sample(feat, grid[:, :, None, :], mode="bilinear", padding_mode="zeros", align_corners=corners)
    return out[..., 0].transpose(1, 2)


def visual_features(feat: torch.Tensor, x_net: torch.Tensor, wrist_cam: torch.Tensor, k: torch.Tensor,
                    recon_scale: float, image_size: int, local: bool = True, conventions: str = "ours") -> torch.Tensor:
    """Per-point visual feature: the global (average-pooled) feature, or the local one.

    The local variant appends the point's depth (m) and unit viewing direction, as in the
    reference's pixel-aligned branch, giving (B, N, C + 4); the global one is (B, N, C).
    ``conventions``: the sampling grid of :func:`sample_local`.
    """
    b, n = x_net.shape[:2]
    if not local:
        return feat.mean(dim=(2, 3))[:, None].expand(b, n, -1)
    x_cam = to_camera(x_net, wrist_cam, recon_scale)
    sampled = sample_local(feat, project(x_cam, k), image_size, conventions)
    view = F.normalize(x_cam, dim=-1)
    return torch.cat([sampled, x_cam[..., 2:], view], -1)
