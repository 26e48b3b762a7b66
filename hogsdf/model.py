"""The gSDF network: pose stage, kinematic and visual point features, two SDF decoders.

Backbone sharing (Sec. 3.5): ``single`` - one backbone feeds the pose heads and the SDF
features (its stride-32 map); ``symmetric`` - a pose backbone and a shape backbone of the
same kind, the SDF features from the shape backbone's stride-32 map; ``asymmetric`` - as
symmetric, but the shape branch fuses its stride-8 and stride-32 maps (an upsampling neck),
so that the geometry-aligned local features come from a finer map. ``sdf_neck="unet"`` (the
release) makes the SDF map one x2 deconvolution of the shape backbone's stride-32 map instead.
The pose network (pose backbone and joint head, :meth:`GSDFNet.pose_parts`) can be frozen
(:meth:`GSDFNet.freeze_pose`) for the release's second training stage.

The joint heatmaps give 2.5-D coordinates; depth is relative to the wrist's depth
(``root_depth``), which the reference takes from the ground truth at test time too. The
object-centre heatmap is decoded the same way from the map named by ``center_map`` of the
backbone named by ``center_backbone`` (``pose_detached``: the pose backbone's map with the
gradient stopped, so that the centre loss trains the head only).
"""

from __future__ import annotations

import torch
from torch import nn

from hogsdf import features as feats
from hogsdf.config import GsdfConfig
from hogsdf.kinematics import TorchMano, inverse_kinematics
from hogsdf.networks import (DeepSDFDecoder, FeatureTransformer, SDFDecoder, UpNeck, VideoTransformer,
                             VolumeHead, _conv_bn, decode_volume, deconv_stack, make_backbone)

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


class GSDFNet(nn.Module):
    """gSDF for one configuration; ``mano`` supplies the template for inverse kinematics."""

    def __init__(self, cfg: GsdfConfig, mano: TorchMano):
        super().__init__()
        self.cfg = cfg.validate()
        self.mano = mano
        self.pose_backbone = make_backbone(cfg.backbone, cfg.backbone_width)
        self.shape_backbone = (None if cfg.sharing == "single"
                               else make_backbone(cfg.backbone, cfg.backbone_width))
        ch = self.pose_backbone.channels
        mid = max(32, ch["s32"] // 2)
        # The tiny backbone's stride-32 map of a 64-px crop is 2 x 2 cells: too coarse to
        # localise joints (its heads predicted the mean wrist), hence pose_map "s8".
        # The centre head may read another map (``center_map``) than the joint head, and the
        # pose or the shape backbone (``center_backbone``; see encode).
        pm, cm = cfg.pose_map, cfg.center_map_name
        self.hand_head = VolumeHead(ch[pm], 21, cfg.heatmap_size, mid, 3 if pm == "s32" else 1)
        self.center_head = VolumeHead(ch[cm], 1, cfg.heatmap_size, mid, 3 if cm == "s32" else 1)
        cmap = ch["s32"] // 2
        if cfg.sdf_neck == "unet":
            self.neck, self.map_stride = deconv_stack(ch["s32"], cmap, 1), 16
        elif cfg.sharing == "asymmetric":
            self.neck, self.map_stride = UpNeck(ch["s8"], ch["s32"], cmap), 8
        else:
            self.neck, self.map_stride = _conv_bn(ch["s32"], cmap, 1), 32
        cells = (cfg.image_size // self.map_stride) ** 2
        if not cfg.transformer_layers:
            self.transformer = None
        elif cfg.transformer == "video":
            self.transformer = VideoTransformer(cmap, cells, cmap, cfg.transformer_layers, cfg.transformer_heads)
        else:
            self.transformer = FeatureTransformer(cmap, cells, cfg.num_frames, cfg.transformer_layers,
                                                  cfg.transformer_heads)
        self.encoder = nn.Linear(cmap + (4 if cfg.local_features else 0), cfg.sdf_latent)
        decoder = DeepSDFDecoder if cfg.decoder == "deepsdf" else SDFDecoder
        self.hand_decoder = decoder(cfg.sdf_latent + cfg.hand_feature_dim, cfg.decoder_dims,
                                    cfg.decoder_dropout, cfg.num_classes)
        self.obj_decoder = decoder(cfg.sdf_latent + cfg.obj_feature_dim, cfg.decoder_dims,
                                   cfg.decoder_dropout, 0)
        self.pose_frozen = False
        self.register_buffer("mean", torch.tensor(_MEAN).reshape(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).reshape(1, 3, 1, 1), persistent=False)

    def pose_parts(self) -> dict:
        """The pose network (the release's ``pose_model``): pose backbone and joint head."""
        return {"pose_backbone": self.pose_backbone, "hand_head": self.hand_head}

    def parts(self) -> dict:
        """Every named part of the network (for parameter counts and freezing)."""
        names = ("pose_backbone", "hand_head", "shape_backbone", "center_head", "neck", "transformer",
                 "encoder", "hand_decoder", "obj_decoder")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}

    def freeze_pose(self) -> None:
        """Freeze the pose network: no gradient, batch-norm statistics fixed (eval mode), run
        under ``no_grad`` (the SDF stage of the release)."""
        if self.shape_backbone is None:
            raise ValueError("sharing 'single' has one backbone: the pose network cannot be frozen alone")
        for part in self.pose_parts().values():
            part.requires_grad_(False)
            part.eval()
        self.pose_frozen = True

    def train(self, mode: bool = True):
        super().train(mode)
        if self.pose_frozen:
            for part in self.pose_parts().values():
                part.eval()
        return self

    def encode(self, images: torch.Tensor, k: torch.Tensor, root_depth: torch.Tensor) -> dict:
        """Run the backbones and the pose heads.

        Parameters
        ----------
        images : (B, 3, S, S) or (B, T, 3, S, S) float in [0, 1] (T frames, middle = target).
        k : (B, 3, 3) crop intrinsics, pixels.
        root_depth : (B,) wrist depth, metres.

        Returns
        -------
        dict: ``joints`` (B, 21, 3) and ``center`` (B, 3) camera frame metres, ``map``
        (B, C, h, w) the SDF feature map.
        """
        if images.ndim == 4:
            images = images[:, None]
        b, t = images.shape[:2]
        flat = (images.flatten(0, 1) - self.mean) / self.std
        mid = flat.reshape(b, t, *flat.shape[1:])[:, t // 2]
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.pose_frozen):
            pose_feats = self.pose_backbone(mid)
            hand_cells = self.hand_head(pose_feats[self.cfg.pose_map])
        if self.shape_backbone is None:
            shape_feats = pose_feats if t == 1 else self.pose_backbone(flat)
        else:
            shape_feats = self.shape_backbone(flat)
        fmap = self.neck(shape_feats if isinstance(self.neck, UpNeck) else shape_feats["s32"])
        fmap = fmap.reshape(b, t, *fmap.shape[1:])
        fmap = self.transformer(fmap) if self.transformer is not None else fmap[:, t // 2]
        stride, d, rng, conv = 4, self.cfg.heatmap_size, self.cfg.depth_range_m, self.cfg.conventions
        cm = self.cfg.center_map_name
        joints = decode_volume(hand_cells, k, root_depth, stride, d, self.cfg.pose_depth_m, conv)
        if self.cfg.center_backbone == "pose":
            center_src = pose_feats[cm]
        elif self.cfg.center_backbone == "pose_detached":
            center_src = pose_feats[cm].detach()
        else:
            center_src = shape_feats[cm].reshape(b, t, *shape_feats[cm].shape[1:])[:, t // 2]
        center = decode_volume(self.center_head(center_src), k, root_depth, stride, d, rng, conv)[:, 0]
        return {"joints": joints, "center": center, "map": fmap, "k": k}

    def hand_frames(self, joints_cam: torch.Tensor, origin: torch.Tensor) -> dict:
        """Joint frames for the kinematic features, in the network frame around ``origin``.

        Inverse kinematics (template limb lengths) from the detached joints. The frames'
        positions: conventions ``ours`` re-anchor them at the wrist of ``joints_cam``;
        ``release`` puts the wrist frame at ``origin`` (the release's ``ManoLayer(center_idx=0)``
        zeroes the wrist translation of ``global_trans``, so its frame origin is the network
        origin: the ground-truth wrist in training).
        """
        s = self.cfg.recon_scale / 2
        j = joints_cam.detach()
        conv = self.cfg.conventions
        with torch.no_grad():
            fk = self.mano(inverse_kinematics(self.mano, j.float(), conventions=conv))
        anchor = origin[:, None] if conv == "release" else j[:, :1]
        pos_cam = fk["positions"] - fk["positions"][:, :1] + anchor
        return {"joints": (j - origin[:, None]) * s, "rots": fk["rotations"],
                "pos": (pos_cam - origin[:, None]) * s}

    def decode(self, state: dict, origin: torch.Tensor, points: torch.Tensor,
               kine_joints: torch.Tensor | None = None) -> dict:
        """Hand and object SDF values at the same network-frame points.

        Parameters
        ----------
        state : the dict from :meth:`encode`.
        origin : (B, 3) the wrist that defines the network frame, camera metres.
        points : (B, N, 3) network-frame points.
        kine_joints : (B, 21, 3) or None
            Joints for the kinematic features (default: the predicted ones).

        Returns
        -------
        dict: ``hand_sdf`` (B, N), ``hand_cls`` (B, N, classes), ``obj_sdf`` (B, N), in
        network units (metres x recon_scale / 2), negative inside.
        """
        cfg = self.cfg
        fr = self.hand_frames(state["joints"] if kine_joints is None else kine_joints, origin)
        center = state["center"].detach() if cfg.detach_center else state["center"]
        center = (center - origin) * (cfg.recon_scale / 2)
        vis = self.encoder(feats.visual_features(state["map"], points, origin, state["k"], cfg.recon_scale,
                                                 cfg.image_size, cfg.local_features, cfg.conventions))
        kin_h = feats.hand_features(points, fr["rots"], fr["pos"], cfg.hand_feature)
        kin_o = feats.obj_features(points, center, fr["joints"], fr["rots"], fr["pos"], cfg.obj_feature)
        raw = self.hand_decoder(torch.cat([vis, kin_h], -1))
        return {"hand_sdf": raw[..., 0], "hand_cls": raw[..., 1:],
                "obj_sdf": self.obj_decoder(torch.cat([vis, kin_o], -1))[..., 0]}

    def joints(self, images: torch.Tensor, k: torch.Tensor, root_depth: torch.Tensor) -> torch.Tensor:
        """The pose network alone (``--stage pose``): (B, 21, 3) camera-frame joints, metres."""
        if images.ndim == 5:
            images = images[:, images.shape[1] // 2]
        feats = self.pose_backbone((images - self.mean) / self.std)
        cells = self.hand_head(feats[self.cfg.pose_map])
        return decode_volume(cells, k, root_depth, 4, self.cfg.heatmap_size, self.cfg.pose_depth_m,
                             self.cfg.conventions)

    def forward(self, batch: dict, pose_only: bool = False, joints_only: bool = False) -> dict:
        """Training pass: encode, then decode the batch's points around the true wrist.

        ``pose_only`` (the pose warm-up) skips the decoders: only ``joints`` and ``center``;
        ``joints_only`` (the pose stage) runs the pose network alone: only ``joints``.
        """
        if joints_only:
            return {"joints": self.joints(batch["image"], batch["k"], batch["root_depth"])}
        state = self.encode(batch["image"], batch["k"], batch["root_depth"])
        if pose_only:
            return {"joints": state["joints"], "center": state["center"]}
        kine = batch["joints"] if self.cfg.kine_source == "gt" else None
        out = self.decode(state, batch["wrist"], batch["points"], kine)
        out.update(joints=state["joints"], center=state["center"])
        return out
