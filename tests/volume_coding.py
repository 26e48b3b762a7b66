"""The inverse of ``hogsdf.networks.decode_volume``, written from its formula: the reference
the decoding tests check against (camera points -> heatmap cells)."""

from __future__ import annotations

import torch


def encode_volume(points: torch.Tensor, k: torch.Tensor, root_depth: torch.Tensor, stride: int,
                  depth_cells: int, depth_range_m: float, conventions: str = "ours") -> torch.Tensor:
    """Camera points (B, J, 3) -> cells (B, J, 3): pixel ``(cell + o) * stride - o`` and depth
    ``((cell + o) / depth_cells * 2 - 1) * depth_range_m + root``, with ``o`` 0.5 (a cell's
    centre, ours) or 0 (its corner, the release's)."""
    o = 0.0 if conventions == "release" else 0.5
    uvw = torch.einsum("bij,bnj->bni", k, points)
    uv = uvw[..., :2] / uvw[..., 2:]
    dz = (points[..., 2] - root_depth[:, None]) / depth_range_m
    return torch.cat([(uv + o) / stride - o, ((dz + 1) / 2 * depth_cells - o)[..., None]], -1)
