"""Model and training configurations: ``tiny``, ``small``, ``paper-obman``, ``paper-dexycb``.

Plain dataclasses (no torch), so that the CLI can list and validate a configuration before
torch is imported. ``paper-obman`` and ``paper-dexycb`` are the gSDF release's recipe
(``playground/hsdf_osdf_2net_pa``, yaml ``*_presnet18_sresnet18_hkine6_okine6``), item by item
(docs/gsdf.md has the table): ResNet-18 pose and shape backbones, 256 x 256 crops, 64^3 joint
heatmaps over +- 0.28 m, the SDF feature map from one x2 deconvolution of the stride-32 map
(16 x 16 x 256), SDF latent 256, DeepSDF decoders (5 layers 512 wide, weight norm, dropout 0.2,
skip at layer 2, tanh), point encodings ``hkine6`` / ``okine6`` (``hand_feature="wrist"``,
``obj_feature="center"``), no part classification, 2000 points per pair, ``clamp_dist`` 0.05,
Adam lr 1e-4 halved at epochs 600 and 1200 of 1600, 64 pairs per GPU, cross-supervision from
epoch 1201, SDF loss weights 0.5 / 0.5, centre loss 0.5 x MSE in metres; the pose network is
trained first (``--stage pose``, the release's ``pose_kpt`` recipe: :data:`RELEASE_POSE_STAGE`)
and frozen. ``paper`` is ``paper-obman``;
``paper-dexycb-video3`` / ``-video5`` add the release's video transformer
(``hsdf_osdf_2net_video_pa``).
``tiny`` keeps every stage but shrinks all sizes so that it trains on 2 CPU cores.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from hoprep.errors import InputError

HAND_FEATURES = {"none": 3, "wrist": 6, "kine": 51}
OBJ_FEATURES = {"none": 3, "center": 6, "center_joints": 69, "kine": 72}
BACKBONES = ("tiny_cnn", "resnet18")
SHARING = ("single", "symmetric", "asymmetric")
SDF_NECKS = ("", "unet")
DECODERS = ("plain", "deepsdf")
CENTER_LOSSES = ("net_sum", "mse_m")
SDF_LOSSES = ("one_sided", "clamped")
ORDINALS = ("views", "release")
ROT_AUGS = ("uniform", "gauss")
TRANSFORMERS = ("cells", "video")
CENTER_BACKBONES = ("shape", "pose", "pose_detached")
# Coordinate conventions (docs/gsdf.md, "The release, item by item", items 1-4): "ours" or the
# release's ("release": corner-anchored heatmap cells, align_corners sampling, the 5-bone
# Kabsch without reflection fix, the wrist frame at the network origin in training).
CONVENTIONS = ("ours", "release")
JOINT_LOSSES = ("net_sum", "mse_m")
# The release's pose stage (playground/pose_kpt: config.py and experiments/*_hand.yaml), which
# ``get_config(paper-*, stage="pose")`` applies: 100 epochs, lr x0.5 at 40 and 80, 32 pairs per
# GPU, joints MSE in metres + the ordinal loss in metres, heatmap depth +- 0.20 m.
RELEASE_POSE_STAGE = {"epochs": 100, "lr_decay_epochs": [40, 80], "batch_size": 32,
                      "joint_loss": "mse_m", "pose_depth_range_m": 0.20, "save_every": 5}


@dataclass
class GsdfConfig:
    """Every size and hyper-parameter of one gSDF model and its training run.

    Lengths are metres unless named otherwise; ``recon_scale`` maps metres to the network
    frame (``(x - wrist) * recon_scale / 2``).
    """

    name: str = "tiny"
    # --- model ---
    backbone: str = "tiny_cnn"
    backbone_width: int = 16            # channels of the first stage
    sharing: str = "asymmetric"         # single | symmetric | asymmetric
    image_size: int = 64                # square crop, pixels
    heatmap_size: int = 16              # H = W = D of the volumetric joint heatmaps
    depth_range_m: float = 0.28         # heatmap depth covers root depth +- this
    # Depth range of the joint heatmaps alone (0: depth_range_m). The release's pose stage
    # trains with 0.20 while its SDF stage decodes that network with 0.28 (kept under
    # conventions "release"; "ours" decodes with the pose run's own range).
    pose_depth_range_m: float = 0.0
    conventions: str = "ours"           # ours | release (CONVENTIONS)
    pose_map: str = "s32"               # backbone map feeding the joint / centre heads: s32 | s8
    center_map: str = ""                # map feeding the object-centre head: s32 | s8 | "" (= pose_map)
    # Backbone feeding the object-centre head: "shape" (the shape backbone, trained by the
    # centre loss too), "pose" (the pose backbone, trained by it too) or "pose_detached" (the
    # pose backbone's map without gradient: the centre loss trains the head only).
    center_backbone: str = "shape"
    sdf_latent: int = 64                # visual latent fed to the decoders
    decoder_dims: list = field(default_factory=lambda: [128, 128, 128, 128])
    decoder_dropout: float = 0.0
    num_classes: int = 6                # hand parts (docs/sample-format.md#reference-part-table column 0); 0: no part classification
    hand_feature: str = "kine"          # none | wrist | kine
    obj_feature: str = "kine"           # none | center | center_joints | kine
    local_features: bool = True         # geometry-aligned (pixel-aligned) visual features
    transformer_layers: int = 0         # 0: no feature refinement
    transformer_heads: int = 4
    num_frames: int = 1                 # 3 or 5 for the video variant (DexYCB layout)
    # "cells": one encoder over the cells of all frames (FeatureTransformer); "video": the
    # release's spatial-then-temporal VideoTransformer (heads of width 256).
    transformer: str = "cells"
    # SDF feature map: "" = by ``sharing`` (asymmetric: stride-8 + stride-32 fused, at stride 8;
    # else a 1x1 conv of the stride-32 map); "unet" = the release's UNet(C32, C32/2, 1): one x2
    # deconvolution of the stride-32 map (stride 16).
    sdf_neck: str = ""
    # Decoder: "plain" (ReLU MLP, skip = concatenation at the middle layer, linear output) or
    # "deepsdf" (the release's SDFHead: weight norm on the hidden layers, dropout on every
    # hidden layer, the layer before the skip outputs width - input width, tanh output).
    decoder: str = "plain"
    detach_center: bool = True          # object centre detached in the object encoding (release: not)
    # --- samples ---
    num_points: int = 512               # per pair, half hand branch, half object branch
    clamp_dist: float = 0.05            # SDF clamp (normalised units for labels, network units for the loss)
    recon_scale: float = 6.5
    # --- augmentation ---
    rot_aug_deg: float = 0.0            # in-plane rotation range +- (degrees)
    # "uniform": angle uniform in +- rot_aug_deg; "gauss" (release): clip(randn, -2, 2) x
    # rot_aug_deg with probability rot_aug_prob, else 0.
    rot_aug: str = "uniform"
    rot_aug_prob: float = 1.0
    color_aug: float = 0.2              # per-channel factor in [1 - c, 1 + c]
    trans_aug: float = 0.0              # crop box shift, uniform +- this fraction of its size per axis
    # --- training ---
    epochs: int = 40
    pose_warmup: float = 0.0            # fraction of the epochs that train the pose/centre heads only
    batch_size: int = 8
    lr: float = 3e-4
    lr_decay_epochs: list = field(default_factory=lambda: [30])
    lr_decay_factor: float = 0.5
    w_hand_sdf: float = 0.5
    w_obj_sdf: float = 0.5
    w_cls: float = 0.05
    w_joints: float = 0.5
    w_center: float = 0.5
    w_ordinal: float = 0.1
    ordinal_views: int = 4
    # "views": logistic ranking of joint depths over ``ordinal_views`` random rotations;
    # "release": joint- and part-level ordinal loss over ``ordinal_views`` random views of the
    # front hemisphere plus the camera view, a random third of the pairs (HandOrdLoss).
    ordinal: str = "views"
    center_loss: str = "net_sum"        # net_sum: squared error in network units summed over xyz;
                                        # mse_m: mean squared error in metres (release)
    sdf_loss: str = "one_sided"         # one_sided: see losses.clamped_l1; clamped: release's plain form
    # net_sum: joints squared error in network units summed over xyz, the ordinal loss on
    # network-frame joints; mse_m (the release's pose stage): MSE in metres, ordinal in metres.
    joint_loss: str = "net_sum"
    # Epoch (0-based) from which each decoder is supervised by the points of both sample
    # files; before it, the hand decoder sees the hand file's points only and the object
    # decoder the object file's (release: 1201). 0 = both from the start.
    sdf_add_epoch: int = 0
    kine_source: str = "pred"           # pred | gt: which joints build the kinematic features in training
    save_every: int = 1                 # epochs between checkpoints
    seed: int = 0
    # --- reconstruction ---
    mesh_resolution: int = 64           # grid points per axis
    point_chunk: int = 65536            # points per decoder call in reconstruction
    recon_refine: bool = False          # second pass over the box of negative voxels (release)
    keep_largest: bool = False          # keep the largest connected component by area (release)

    def validate(self) -> "GsdfConfig":
        """Raise ``HoprepError`` when a field is out of range; return ``self``."""
        checks = [
            (self.backbone in BACKBONES, f"backbone must be one of {BACKBONES}"),
            (self.sharing in SHARING, f"sharing must be one of {SHARING}"),
            (self.pose_map in ("s32", "s8"), "pose_map must be 's32' or 's8'"),
            (self.center_map in ("", "s32", "s8"), "center_map must be 's32', 's8' or '' (pose_map)"),
            (self.center_backbone in CENTER_BACKBONES, f"center_backbone must be one of {CENTER_BACKBONES}"),
            (self.hand_feature in HAND_FEATURES, f"hand_feature must be one of {sorted(HAND_FEATURES)}"),
            (self.obj_feature in OBJ_FEATURES, f"obj_feature must be one of {sorted(OBJ_FEATURES)}"),
            (self.image_size % 32 == 0 and self.image_size >= 32, "image_size must be a multiple of 32"),
            (self.heatmap_size * 4 == self.image_size, "heatmap_size must be image_size / 4 (stride-4 heatmaps)"),
            (self.num_points >= 4 and self.num_points % 4 == 0, "num_points must be a multiple of 4"),
            (self.num_frames in (1, 3, 5), "num_frames must be 1, 3 or 5"),
            (self.transformer in TRANSFORMERS, f"transformer must be one of {TRANSFORMERS}"),
            (self.kine_source in ("pred", "gt"), "kine_source must be 'pred' or 'gt'"),
            (self.mesh_resolution >= 8, "mesh_resolution must be >= 8"),
            (0.0 <= self.pose_warmup < 1.0, "pose_warmup must be a fraction in [0, 1)"),
            (self.sdf_neck in SDF_NECKS, f"sdf_neck must be one of {SDF_NECKS}"),
            (self.decoder in DECODERS, f"decoder must be one of {DECODERS}"),
            (self.center_loss in CENTER_LOSSES, f"center_loss must be one of {CENTER_LOSSES}"),
            (self.sdf_loss in SDF_LOSSES, f"sdf_loss must be one of {SDF_LOSSES}"),
            (self.joint_loss in JOINT_LOSSES, f"joint_loss must be one of {JOINT_LOSSES}"),
            (self.conventions in CONVENTIONS, f"conventions must be one of {CONVENTIONS}"),
            (self.pose_depth_range_m >= 0, "pose_depth_range_m must be >= 0 (0: depth_range_m)"),
            (self.ordinal in ORDINALS, f"ordinal must be one of {ORDINALS}"),
            (self.rot_aug in ROT_AUGS, f"rot_aug must be one of {ROT_AUGS}"),
            (0.0 <= self.rot_aug_prob <= 1.0, "rot_aug_prob must be in [0, 1]"),
            (0.0 <= self.trans_aug < 0.5, "trans_aug must be in [0, 0.5)"),
            (self.sdf_add_epoch >= 0, "sdf_add_epoch must be >= 0"),
            (self.num_frames == 1 or self.transformer_layers > 0,
             "the video variant (num_frames 3) needs transformer_layers > 0"),
        ]
        for ok, msg in checks:
            if not ok:
                raise InputError(None, f"gsdf config {self.name!r}: {msg}")
        return self

    @property
    def pose_warmup_epochs(self) -> int:
        """Number of leading epochs without SDF losses (``round(pose_warmup * epochs)``)."""
        return int(round(self.pose_warmup * self.epochs))

    @property
    def pose_depth_m(self) -> float:
        """Depth range (m) the joint heatmaps decode with (``pose_depth_range_m``, else
        ``depth_range_m``)."""
        return self.pose_depth_range_m or self.depth_range_m

    @property
    def center_map_name(self) -> str:
        """Backbone map of the object-centre head (``center_map``, else ``pose_map``)."""
        return self.center_map or self.pose_map

    @property
    def hand_feature_dim(self) -> int:
        return HAND_FEATURES[self.hand_feature]

    @property
    def obj_feature_dim(self) -> int:
        return OBJ_FEATURES[self.obj_feature]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "GsdfConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(None, f"gsdf config: unknown fields {unknown}")
        return cls(**d).validate()


def _tiny() -> GsdfConfig:
    # Pose warm-up (the reference pre-trains the pose network): the kinematic features are
    # built from the predicted joints, useless before the pose head has learnt something;
    # 30 of 150 epochs. The heads read the stride-8 map (8 x 8 cells at 64 px, not 2 x 2), and
    # in-plane rotations multiply the 280 training views. The centre head reads the pose
    # backbone's map without training it: on the shape backbone it over-fitted the 280 pairs
    # and the SDF objects were no better than a sphere (docs/validation.md).
    return GsdfConfig(epochs=150, pose_warmup=0.2, lr_decay_epochs=[135], pose_map="s8", rot_aug_deg=180.0,
                      center_backbone="pose_detached")


def _small() -> GsdfConfig:
    return GsdfConfig(
        name="small", backbone="resnet18", backbone_width=32, image_size=128, heatmap_size=32,
        sdf_latent=128, decoder_dims=[256] * 4, num_points=1000, transformer_layers=1,
        epochs=100, batch_size=16, lr=2e-4, lr_decay_epochs=[60, 85], rot_aug_deg=0.0,
        mesh_resolution=96,
    )


def _paper(dataset: str) -> GsdfConfig:
    # The release (playground/hsdf_osdf_2net_pa, config.py and the two yaml files); its pose
    # stage (playground/pose_kpt) is RELEASE_POSE_STAGE, applied by get_config(stage="pose").
    return GsdfConfig(
        name=f"paper-{dataset}", backbone="resnet18", backbone_width=64, sharing="symmetric",
        image_size=256, heatmap_size=64, depth_range_m=0.28, pose_map="s32", center_map="s32",
        center_backbone="shape", sdf_latent=256, decoder_dims=[512] * 4, decoder_dropout=0.2,
        decoder="deepsdf", sdf_neck="unet", num_classes=0, detach_center=False,
        hand_feature="wrist", obj_feature="center", local_features=True, transformer_layers=0,
        num_points=2000, clamp_dist=0.05, recon_scale=7.0 if dataset == "obman" else 6.2,
        rot_aug_deg=45.0, rot_aug="gauss", rot_aug_prob=0.6, color_aug=0.2,
        trans_aug=0.0 if dataset == "obman" else 0.1,
        epochs=1600, batch_size=64, lr=1e-4, lr_decay_epochs=[600, 1200], lr_decay_factor=0.5,
        w_hand_sdf=0.5, w_obj_sdf=0.5, w_cls=0.0, w_joints=1.0, w_center=0.5, w_ordinal=1.0,
        ordinal_views=20, ordinal="release", center_loss="mse_m", sdf_loss="clamped",
        sdf_add_epoch=1201, save_every=100, mesh_resolution=128, point_chunk=2 ** 18,
        recon_refine=True, keep_largest=True,
    )


def _paper_video(frames: int) -> GsdfConfig:
    # playground/hsdf_osdf_2net_video_pa (yaml dexycbs0_{3,5}frames_*): the DexYCB recipe with
    # a VideoTransformer(image_size 16, depth 8, dim_head 256) over the frames' SDF maps and
    # 16 pairs per GPU.
    cfg = _paper("dexycb")
    return dataclasses.replace(cfg, name=f"paper-dexycb-video{frames}", num_frames=frames, transformer="video",
                               transformer_layers=8, transformer_heads=4, batch_size=16)


CONFIGS = {"tiny": _tiny, "small": _small, "paper-obman": lambda: _paper("obman"),
           "paper-dexycb": lambda: _paper("dexycb"), "paper": lambda: _paper("obman"),
           "paper-dexycb-video3": lambda: _paper_video(3), "paper-dexycb-video5": lambda: _paper_video(5)}


def get_config(name: str, stage: str | None = None, **overrides) -> GsdfConfig:
    """Return the named configuration with ``overrides`` applied and validated.

    Parameters
    ----------
    name : str
        ``tiny``, ``small``, ``paper-obman``, ``paper-dexycb`` (``paper`` = ``paper-obman``).
    stage : str or None
        ``"pose"``: a ``paper-*`` configuration gets the release's pose-stage recipe
        (:data:`RELEASE_POSE_STAGE`) before the overrides; other stages and configurations
        are unchanged.
    **overrides
        Field values replacing the defaults (e.g. ``epochs=2``, ``recon_scale=7.0``).
    """
    if name not in CONFIGS:
        raise InputError(None, f"unknown gsdf config {name!r}; choose one of {sorted(CONFIGS)}")
    cfg = CONFIGS[name]()
    d = cfg.to_dict()
    if stage == "pose" and name.startswith("paper"):
        d.update(RELEASE_POSE_STAGE)
    d.update({k: v for k, v in overrides.items() if v is not None})
    return GsdfConfig.from_dict(d)
