"""Reading the gSDF release's checkpoints (``hogsdf import-release``, ``predict --weights X.pth.tar``).

The release saves ``torch.save({"network": ..., "optimizer": ..., "epoch": ...})`` where
``network`` is the state dict of its DDP-wrapped model (every key starts with ``module.``). Its
SDF-stage model (``playground/hsdf_osdf_2net_pa/net.py``) has the same layers as ``GSDFNet`` for
the ``paper-*`` configurations under other module names; its pose-stage model
(``playground/pose_kpt/net.py``) is the pose network alone. :data:`SDF_STAGE_PARTS` and
:data:`POSE_STAGE_PARTS` are the tables from the release's module names to ours (facts about the
release's attribute names: ``pose_model``, ``backbone``, ``neck``, ``volume_head``,
``backbone_2_sdf``, ``sdf_encoder``, ``hand_sdf_head``, ``obj_sdf_head``; ``ResNetBackbone`` in
torchvision's layer names, ``UNet.deconv_layers``, ``ConvHead.layers``, ``SDFHead.lin0..4`` with
``nn.utils.weight_norm``'s ``weight_g`` / ``weight_v``). The import is strict: every tensor of
the file is used, every parameter of ours is filled, every shape checked; the first key that
does not fit is one error line naming the file.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from hoprep.errors import HoprepError, InputError
from hogsdf.config import GsdfConfig
from hogsdf.networks import from_torchvision_resnet18

# (release prefix, our prefix, how the rest of the key is renamed). Longest prefixes first.
SDF_STAGE_PARTS = (
    ("pose_model.backbone.", "pose_backbone.", "resnet"),
    ("pose_model.neck.deconv_layers.", "hand_head.up.", "same"),          # UNet(512, 256, 3)
    ("pose_model.volume_head.layers.0.", "hand_head.out.", "same"),       # ConvHead([256, 21 * 64])
    ("backbone_2_sdf.deconv_layers.", "neck.", "same"),                   # UNet(512, 256, 1)
    ("backbone.", "shape_backbone.", "resnet"),
    ("neck.deconv_layers.", "center_head.up.", "same"),                   # UNet(512, 256, 3)
    ("volume_head.layers.0.", "center_head.out.", "same"),                # ConvHead([256, 64])
    ("sdf_encoder.", "encoder.", "same"),                                 # Linear(260, 256)
    ("hand_sdf_head.", "hand_decoder.", "sdf_head"),
    ("obj_sdf_head.", "obj_decoder.", "sdf_head"),
)
POSE_STAGE_PARTS = (
    ("backbone.", "pose_backbone.", "resnet"),
    ("neck.deconv_layers.", "hand_head.up.", "same"),
    ("volume_head.layers.0.", "hand_head.out.", "same"),
)
# SDFHead leaves: lin{i} -> layers.{i}; weight norm's magnitude / direction -> the
# parametrisation's original0 / original1; the part classifier -> cls.
_WEIGHT_NORM = {"weight_g": "parametrizations.weight.original0", "weight_v": "parametrizations.weight.original1"}


def _sdf_head_key(rest: str) -> str:
    m = re.fullmatch(r"lin(\d+)\.(.+)", rest)
    if m:
        return f"layers.{m.group(1)}.{_WEIGHT_NORM.get(m.group(2), m.group(2))}"
    if rest.startswith("classifier_head."):
        return "cls." + rest[len("classifier_head."):]
    raise KeyError(rest)


def _resnet_key(rest: str) -> str:
    renamed = from_torchvision_resnet18({rest: None})      # KeyError for a key it does not know
    if len(renamed) != 1:                                  # fc.*: the release's trunk has none
        raise KeyError(rest)
    return next(iter(renamed))


_RENAME = {"same": lambda rest: rest, "resnet": _resnet_key, "sdf_head": _sdf_head_key}


def our_key(key: str, parts=SDF_STAGE_PARTS) -> str:
    """Our state-dict key of a release key (``module.`` stripped); ``KeyError`` if none."""
    key = key[len("module."):] if key.startswith("module.") else key
    for theirs, ours, how in parts:
        if key.startswith(theirs):
            try:
                return ours + _RENAME[how](key[len(theirs):])
            except KeyError:
                break
    raise KeyError(key)


def read_checkpoint(path: str | Path) -> dict:
    """The ``network`` state dict of a release checkpoint file."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError, EOFError) as exc:
        raise InputError(path, f"cannot be read as a torch checkpoint ({str(exc).splitlines()[0]})") from exc
    if not is_release_checkpoint(ckpt):
        raise InputError(path, "not a gSDF release checkpoint (no 'network' state dict)")
    return ckpt["network"]


def is_release_checkpoint(obj) -> bool:
    """Whether a loaded file is a release checkpoint (a dict with a ``network`` state dict)."""
    return isinstance(obj, dict) and isinstance(obj.get("network"), dict) and "model" not in obj


def is_sdf_stage(network: dict) -> bool:
    """An SDF-stage model (it holds the pose network as ``pose_model.*``), else a pose-stage one."""
    return any(k.removeprefix("module.").startswith("pose_model.") for k in network)


def map_state(network: dict, target: dict, path: str | Path, parts=SDF_STAGE_PARTS) -> dict:
    """Rename ``network`` (release keys) into ``target``'s keys (our state dict, or the part
    of it the release file covers); strict: every tensor used, every target key filled (batch
    norm's ``num_batches_tracked`` counters may be absent), every shape equal."""
    out = {}
    for key, value in network.items():
        try:
            mine = our_key(key, parts)
        except KeyError:
            raise InputError(path, f"release key {key!r} has no place in the network") from None
        if mine not in target:
            raise InputError(path, f"release key {key!r} (ours: {mine!r}) has no place in this configuration")
        if tuple(value.shape) != tuple(target[mine].shape):
            raise InputError(path, f"release key {key!r}: shape {tuple(value.shape)}, ours {mine!r} has "
                                   f"{tuple(target[mine].shape)}")
        out[mine] = value
    missing = [k for k in target if k not in out and not k.endswith("num_batches_tracked")]
    if missing:
        raise InputError(path, f"the file lacks our {missing[0]!r} ({len(missing)} tensors missing)")
    return out


def load_into(model, network: dict, path: str | Path) -> None:
    """Load a release SDF-stage state dict into ``model`` (a ``GSDFNet``), strictly."""
    cfg = model.cfg
    if cfg.transformer_layers or cfg.sdf_neck != "unet" or cfg.decoder != "deepsdf":
        raise HoprepError(f"{path}: release checkpoints fit the single-frame paper-* configurations, "
                          f"not {cfg.name!r}")
    if not is_sdf_stage(network):
        raise InputError(path, "a pose-stage checkpoint (no pose_model.*): use it as --pose-weights "
                               "of an sdf-stage run")
    mapped = map_state(network, model.state_dict(), path)
    model.load_state_dict(mapped, strict=False)


def pose_state(network: dict, model, path: str | Path) -> dict:
    """Our pose-network keys (``pose_backbone.*``, ``hand_head.*``) from a release checkpoint,
    of either stage (the SDF stage's ``pose_model.*`` or a pose-stage model)."""
    target = {k: v for name, part in model.pose_parts().items() for k, v in
              ((f"{name}.{leaf}", t) for leaf, t in part.state_dict().items())}
    if is_sdf_stage(network):
        network = {k: v for k, v in network.items() if k.removeprefix("module.").startswith("pose_model.")}
        return map_state(network, target, path, SDF_STAGE_PARTS)
    return map_state(network, target, path, POSE_STAGE_PARTS)


def release_config(cfg: GsdfConfig) -> GsdfConfig:
    """``cfg`` with the release's conventions (what its weights were trained with)."""
    return GsdfConfig.from_dict({**cfg.to_dict(), "conventions": "release"})


def import_release(path: str | Path, cfg: GsdfConfig, out: str | Path, mano_root=None) -> Path:
    """Convert a release SDF-stage checkpoint into a ``model.pt`` of ``cfg`` (conventions
    ``release``); return ``out``."""
    from hogsdf.train import build_model, export_weights

    model = build_model(release_config(cfg), mano_root)
    load_into(model, read_checkpoint(path), path)
    return export_weights(model, Path(out))
