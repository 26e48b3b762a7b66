"""Network blocks: ResNet-18 and a tiny CNN backbone, the volumetric pose head with
soft-argmax, the upsampling neck, the feature transformer and the SDF decoder.

ResNet-18 is written out here (basic blocks [2, 2, 2, 2], widths w, 2w, 4w, 8w; w = 64 is
the standard network) so that torchvision is not needed; weights start from scratch or from a
local file in torchvision's key layout (:func:`from_torchvision_resnet18`).
Backbones return a dict of feature maps at strides 8 (``s8``) and 32 (``s32``).
"""

from __future__ import annotations

import torch
from torch import nn


def _conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, relu: bool = True) -> nn.Sequential:
    layers = [nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projected) shortcut."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.body = nn.Sequential(_conv_bn(cin, cout, 3, stride), _conv_bn(cout, cout, 3, 1, relu=False))
        self.short = None if (stride == 1 and cin == cout) else _conv_bn(cin, cout, 1, stride, relu=False)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x):
        s = x if self.short is None else self.short(x)
        return self.relu(self.body(x) + s)


class ResNet18(nn.Module):
    """ResNet-18 trunk (no classifier): 7x7/2 stem, max-pool, 4 stages of 2 basic blocks."""

    def __init__(self, width: int = 64):
        super().__init__()
        w = width
        self.stem = nn.Sequential(nn.Conv2d(3, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        chans = [w, w, 2 * w, 4 * w, 8 * w]
        self.stages = nn.ModuleList(
            nn.Sequential(BasicBlock(chans[i], chans[i + 1], 1 if i == 0 else 2),
                          BasicBlock(chans[i + 1], chans[i + 1]))
            for i in range(4))
        self.channels = {"s8": 2 * w, "s32": 8 * w}
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        return _stage_maps(self.stages, self.stem(x), s8_stage=1)


class TinyCNN(nn.Module):
    """Five stride-2 conv stages (w, 2w, 4w, 4w, 8w channels): a backbone for CPU training."""

    def __init__(self, width: int = 16):
        super().__init__()
        w = width
        chans = [3, w, 2 * w, 4 * w, 4 * w, 8 * w]
        self.stages = nn.ModuleList(
            nn.Sequential(_conv_bn(chans[i], chans[i + 1], 3, 2), _conv_bn(chans[i + 1], chans[i + 1]))
            for i in range(5))
        self.channels = {"s8": 4 * w, "s32": 8 * w}

    def forward(self, x):
        return _stage_maps(self.stages, x, s8_stage=2)


def _stage_maps(stages: nn.ModuleList, x: torch.Tensor, s8_stage: int) -> dict:
    """Run ``stages`` in order; keep the stride-8 map (after ``s8_stage``) and the last one."""
    out = {}
    for i, stage in enumerate(stages):
        x = stage(x)
        if i == s8_stage:
            out["s8"] = x
    out["s32"] = x
    return out


def make_backbone(name: str, width: int) -> nn.Module:
    return ResNet18(width) if name == "resnet18" else TinyCNN(width)


class VolumeHead(nn.Module):
    """x2 deconvolutions to stride 4 (three from stride 32, one from stride 8), then ``J * D``
    heatmap channels."""

    def __init__(self, cin: int, num_joints: int, depth: int, mid: int, num_up: int = 3):
        super().__init__()
        self.up = deconv_stack(cin, mid, num_up)
        self.out = nn.Conv2d(mid, num_joints * depth, 1)
        self.num_joints, self.depth = num_joints, depth

    def forward(self, feat):
        """(B, C, h, w) -> soft-argmax coordinates (B, J, 3) in heatmap cells (x, y, depth)."""
        return soft_argmax(self.out(self.up(feat)), self.num_joints)


def soft_argmax(heatmaps: torch.Tensor, num_joints: int) -> torch.Tensor:
    """Integral of a softmax-normalised volume: (B, J * D, H, W) -> (B, J, 3) in cells."""
    b, _, h, w = heatmaps.shape
    d = heatmaps.shape[1] // num_joints
    prob = torch.softmax(heatmaps.reshape(b, num_joints, -1), -1).reshape(b, num_joints, d, h, w)
    ar = lambda n: torch.arange(n, dtype=prob.dtype, device=prob.device)  # noqa: E731
    x = (prob.sum((2, 3)) * ar(w)).sum(-1)
    y = (prob.sum((2, 4)) * ar(h)).sum(-1)
    z = (prob.sum((3, 4)) * ar(d)).sum(-1)
    return torch.stack([x, y, z], -1)


def _cell_offset(conventions: str) -> float:
    """Where a heatmap cell's coordinate sits within the cell: 0.5 (its centre, ours) or 0
    (its corner, the release's ``common/utils/pose_utils.py`` ``decode_volume``)."""
    if conventions not in ("ours", "release"):
        raise ValueError(f"unknown conventions {conventions!r}")
    return 0.0 if conventions == "release" else 0.5


def decode_volume(cells: torch.Tensor, k: torch.Tensor, root_depth: torch.Tensor, stride: int,
                  depth_cells: int, depth_range_m: float, conventions: str = "ours") -> torch.Tensor:
    """Heatmap cells (B, J, 3) -> camera-frame points (B, J, 3) metres.

    ``ours``: pixel = (cell + 0.5) * stride - 0.5 and depth = root depth + ((cell + 0.5) / D
    * 2 - 1) * ``depth_range_m`` (cell centres); ``release``: pixel = cell * stride and depth =
    root depth + (cell / D * 2 - 1) * ``depth_range_m`` (cell corners: +(stride - 1) / 2 px
    and ``depth_range_m / D`` m from ours for the same heatmaps). Back-projection with K (B, 3, 3).
    """
    o = _cell_offset(conventions)
    uv = (cells[..., :2] + o) * stride - o
    z = root_depth[:, None] + ((cells[..., 2] + o) / depth_cells * 2 - 1) * depth_range_m
    fx, fy, cx, cy = k[:, 0, 0, None], k[:, 1, 1, None], k[:, 0, 2, None], k[:, 1, 2, None]
    return torch.stack([(uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z], -1)


class UpNeck(nn.Module):
    """Upsample the stride-32 map to stride 8 and fuse it with the stride-8 map (U-Net step)."""

    def __init__(self, c8: int, c32: int, cout: int):
        super().__init__()
        self.lat = _conv_bn(c8, cout, 1)
        self.top = _conv_bn(c32, cout, 1)
        self.fuse = _conv_bn(cout, cout, 3)

    def forward(self, feats):
        top = nn.functional.interpolate(self.top(feats["s32"]), size=feats["s8"].shape[-2:],
                                        mode="bilinear", align_corners=False)
        return self.fuse(top + self.lat(feats["s8"]))


class FeatureTransformer(nn.Module):
    """Self-attention over feature-map cells (and over frames for a clip); returns the
    refined map of the middle frame.

    Input (B, T, C, h, w); output (B, C, h, w). Learned embeddings of cell position and frame.
    """

    def __init__(self, channels: int, cells: int, frames: int, layers: int, heads: int):
        super().__init__()
        self.pos = nn.Parameter(torch.zeros(1, 1, cells, channels))
        self.frame = nn.Parameter(torch.zeros(1, frames, 1, channels))
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(self.frame, std=0.02)
        layer = nn.TransformerEncoderLayer(channels, heads, 2 * channels, dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

    def forward(self, maps):
        b, t, c, h, w = maps.shape
        tokens = maps.flatten(3).transpose(2, 3) + self.pos + self.frame[:, :t]
        out = self.encoder(tokens.reshape(b, t * h * w, c)).reshape(b, t, h * w, c)
        return out[:, t // 2].transpose(1, 2).reshape(b, c, h, w)


class SDFDecoder(nn.Module):
    """MLP from [visual latent, point feature] to an SDF value (and part logits).

    DeepSDF-style: ReLU layers of ``dims``, the input concatenated again at the middle
    layer, dropout after each hidden layer. Output (..., 1 + num_classes).
    """

    def __init__(self, cin: int, dims: list, dropout: float = 0.0, num_classes: int = 0):
        super().__init__()
        self.skip = len(dims) // 2
        layers, prev = [], cin
        for i, d in enumerate(dims):
            layers.append(nn.Linear(prev + (cin if i == self.skip else 0), d))
            prev = d
        self.layers = nn.ModuleList(layers)
        self.out = nn.Linear(prev, 1 + num_classes)
        # Start near zero: the clamped L1 loss has no gradient where |prediction| > clamp,
        # so a decoder that starts out there would never learn.
        nn.init.normal_(self.out.weight, std=1e-3)
        nn.init.zeros_(self.out.bias)
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x):
        h = x
        for i, layer in enumerate(self.layers):
            if i == self.skip:
                h = torch.cat([h, x], -1)
            h = self.drop(torch.relu(layer(h)))
        return self.out(h)


def deconv_stack(cin: int, cout: int, num_up: int) -> nn.Sequential:
    """``num_up`` x2 transposed convolutions (4x4, stride 2, no bias), each with BN and ReLU."""
    layers = []
    for i in range(num_up):
        layers += [nn.ConvTranspose2d(cin if i == 0 else cout, cout, 4, 2, 1, bias=False),
                   nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class DeepSDFDecoder(nn.Module):
    """The release's SDF head: DeepSDF layers with weight norm, dropout and a tanh output.

    Layer widths ``[cin] + dims + [1]``; the input is concatenated again before layer
    ``len(dims) // 2`` (so the layer before it outputs ``dims[i] - cin``); weight norm and
    ReLU + dropout on every hidden layer; ``tanh`` on the output. With ``num_classes`` a
    linear classifier reads the last hidden layer. Output (..., 1 + num_classes).
    """

    def __init__(self, cin: int, dims: list, dropout: float = 0.2, num_classes: int = 0):
        super().__init__()
        widths = [cin] + list(dims) + [1]
        self.skip = len(dims) // 2
        layers = []
        for i in range(len(widths) - 1):
            out = widths[i + 1] - cin if i + 1 == self.skip else widths[i + 1]
            lin = nn.Linear(widths[i], out)
            layers.append(nn.utils.parametrizations.weight_norm(lin) if i < len(dims) else lin)
        self.layers = nn.ModuleList(layers)
        self.cls = nn.Linear(widths[-2], num_classes) if num_classes else None
        self.dropout = dropout

    def forward(self, x):
        h = x
        for i, layer in enumerate(self.layers[:-1]):
            if i == self.skip:
                h = torch.cat([h, x], -1)
            h = nn.functional.dropout(torch.relu(layer(h)), self.dropout, self.training)
        sdf = torch.tanh(self.layers[-1](h))
        return sdf if self.cls is None else torch.cat([sdf, self.cls(h)], -1)


# torchvision's ResNet-18 names -> this module's: stem conv/bn, then layerS.B.{conv1, bn1,
# conv2, bn2, downsample.0, downsample.1} -> stages.(S-1).B.{body.0.0, body.0.1, body.1.0,
# body.1.1, short.0, short.1}.
_TV_BLOCK = {"conv1": "body.0.0", "bn1": "body.0.1", "conv2": "body.1.0", "bn2": "body.1.1",
             "downsample.0": "short.0", "downsample.1": "short.1"}


def from_torchvision_resnet18(state: dict) -> dict:
    """A torchvision ResNet-18 state dict (``conv1.weight``, ``layer1.0.bn1.running_mean``,
    ...; ``fc.*`` dropped) renamed for :class:`ResNet18`. Raises ``KeyError`` naming an
    unknown key."""
    out = {}
    for key, value in state.items():
        if key.startswith("fc."):
            continue
        if key.startswith(("conv1.", "bn1.")):
            mod, _, leaf = key.partition(".")
            out[f"stem.{0 if mod == 'conv1' else 1}.{leaf}"] = value
            continue
        parts = key.split(".")
        if not (parts[0].startswith("layer") and parts[0][5:].isdigit()):
            raise KeyError(f"not a torchvision ResNet-18 key: {key!r}")
        stage, block, rest = int(parts[0][5:]) - 1, parts[1], parts[2:]
        name = ".".join(rest[:2]) if rest[0] == "downsample" else rest[0]
        leaf = rest[2:] if rest[0] == "downsample" else rest[1:]
        if name not in _TV_BLOCK:
            raise KeyError(f"not a torchvision ResNet-18 key: {key!r}")
        out[".".join([f"stages.{stage}.{block}", _TV_BLOCK[name], *leaf])] = value
    return out


class DistBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are taken over every process of the default
    group (``torch.distributed``), differentiably: SyncBatchNorm for the CPU (gloo), where
    ``nn.SyncBatchNorm`` refuses to run. Every process must hold the same number of items."""

    def forward(self, x):
        import warnings

        import torch.distributed as dist
        from torch.distributed.nn.functional import all_reduce

        if not (self.training and dist.is_available() and dist.is_initialized()):
            return super().forward(x)
        world = dist.get_world_size()
        n = x.numel() // x.shape[1] * world
        with warnings.catch_warnings():  # deprecated, but the differentiable all-reduce we need
            warnings.simplefilter("ignore", FutureWarning)
            stats = all_reduce(torch.stack([x.mean((0, 2, 3)), (x * x).mean((0, 2, 3))])) / world
        mean, sq = stats[0], stats[1]
        var = sq - mean * mean
        with torch.no_grad():
            m = self.momentum
            self.running_mean.mul_(1 - m).add_(m * mean)
            self.running_var.mul_(1 - m).add_(m * var * n / max(n - 1, 1))
            self.num_batches_tracked.add_(1)
        y = (x - mean[None, :, None, None]) / torch.sqrt(var[None, :, None, None] + self.eps)
        return y * self.weight[None, :, None, None] + self.bias[None, :, None, None]


def convert_dist_batchnorm(module: nn.Module) -> nn.Module:
    """Replace every BatchNorm2d of ``module`` by a :class:`DistBatchNorm2d` with its state."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d) and not isinstance(child, DistBatchNorm2d):
            new = DistBatchNorm2d(child.num_features, child.eps, child.momentum).to(child.weight.device)
            new.load_state_dict(child.state_dict())
            new.weight.requires_grad_(child.weight.requires_grad)
            new.bias.requires_grad_(child.bias.requires_grad)
            new.train(child.training)
            setattr(module, name, new)
        else:
            convert_dist_batchnorm(child)
    return module


class _PreNormBlock(nn.Module):
    """Pre-norm transformer layer: ``x + attn(LN(x))``, then ``x + mlp(LN(x))``; attention with
    ``heads`` heads of width ``head_dim`` (q, k, v without bias), GELU MLP."""

    def __init__(self, dim: int, heads: int, head_dim: int, mlp: int):
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * heads * head_dim, bias=False)
        self.proj = nn.Linear(heads * head_dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp), nn.GELU(), nn.Linear(mlp, dim))

    def forward(self, x):
        b, n, _ = x.shape
        q, k, v = self.qkv(self.norm1(x)).reshape(b, n, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        att = nn.functional.scaled_dot_product_attention(q, k, v)
        x = x + self.proj(att.transpose(1, 2).reshape(b, n, -1))
        return x + self.mlp(self.norm2(x))


class _PreNormEncoder(nn.Module):
    def __init__(self, dim: int, depth: int, heads: int, head_dim: int, mlp: int):
        super().__init__()
        self.layers = nn.ModuleList(_PreNormBlock(dim, heads, head_dim, mlp) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x):
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)


class VideoTransformer(nn.Module):
    """The release's video transformer (``hsdf_osdf_2net_video_pa``): each cell of each
    frame's map embedded linearly, plus a learned position embedding shared by the frames; a
    spatial encoder over the cells of each frame, then a temporal encoder over the frames of
    each cell (``depth`` pre-norm layers each, ``heads`` heads of width ``head_dim``, MLP
    ``4 x dim``, a final LayerNorm). Input (B, T, C, h, w); output the middle frame's refined
    map (B, dim, h, w)."""

    def __init__(self, channels: int, cells: int, dim: int = 256, depth: int = 8, heads: int = 4,
                 head_dim: int = 256):
        super().__init__()
        self.embed = nn.Linear(channels, dim)
        self.pos = nn.Parameter(torch.randn(1, 1, cells, dim))
        self.spatial = _PreNormEncoder(dim, depth, heads, head_dim, 4 * dim)
        self.temporal = _PreNormEncoder(dim, depth, heads, head_dim, 4 * dim)

    def forward(self, maps):
        b, t, c, h, w = maps.shape
        x = self.embed(maps.flatten(3).transpose(2, 3)) + self.pos                  # (B, T, hw, d)
        x = self.spatial(x.flatten(0, 1)).reshape(b, t, h * w, -1)
        x = self.temporal(x.transpose(1, 2).flatten(0, 1)).reshape(b, h * w, t, -1)
        return x[:, :, t // 2].transpose(1, 2).reshape(b, -1, h, w)
