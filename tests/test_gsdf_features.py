"""Kinematic and visual point features, volumetric heads and losses of hogsdf."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)   # tiny tensors: threads only add contention on a shared machine

from hogsdf import features as F  # noqa: E402
from hogsdf.kinematics import rodrigues  # noqa: E402
from hogsdf.losses import clamped_l1, ordinal_depth_loss, part_loss, random_rotations  # noqa: E402
from hogsdf.networks import ResNet18, SDFDecoder, decode_volume, soft_argmax  # noqa: E402
from volume_coding import encode_volume  # noqa: E402

G = torch.Generator().manual_seed(0)


def _frames(b=2):
    rots = rodrigues(torch.randn(b, 16, 3, generator=G, dtype=torch.float64))
    pos = torch.randn(b, 16, 3, generator=G, dtype=torch.float64) * 0.3
    return rots, pos


def test_feature_sizes_match_the_paper():
    x = torch.randn(2, 7, 3, dtype=torch.float64, generator=G)
    rots, pos = _frames()
    joints, center = torch.randn(2, 21, 3, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64)
    sizes = {v: F.hand_features(x, rots, pos, v).shape[-1] for v in ("none", "wrist", "kine")}
    assert sizes == {"none": 3, "wrist": 6, "kine": 51}
    sizes = {v: F.obj_features(x, center, joints, rots, pos, v).shape[-1]
             for v in ("none", "center", "center_joints", "kine")}
    assert sizes == {"none": 3, "center": 6, "center_joints": 69, "kine": 72}
    with pytest.raises(ValueError):
        F.hand_features(x, rots, pos, "bogus")


def test_hand_feature_is_point_in_each_joint_frame():
    x = torch.randn(2, 5, 3, dtype=torch.float64, generator=G)
    rots, pos = _frames()
    feat = F.hand_features(x, rots, pos)
    for slot, j in enumerate(F.FRAME_ORDER):
        local = feat[..., 3 + 3 * slot: 6 + 3 * slot]
        # Going back to the original frame gives the point again.
        back = torch.einsum("bcd,bnd->bnc", rots[:, j], local) + pos[:, j, None]
        assert torch.allclose(back, x, atol=1e-12)
    assert torch.equal(feat[..., :3], x)


def test_kinematic_features_are_invariant_to_a_common_rigid_motion():
    x = torch.randn(1, 6, 3, dtype=torch.float64, generator=G)
    rots, pos = _frames(1)
    joints, center = torch.randn(1, 21, 3, dtype=torch.float64), torch.randn(1, 3, dtype=torch.float64)
    q = rodrigues(torch.tensor([[0.4, -0.3, 1.1]], dtype=torch.float64))
    t = torch.tensor([[0.1, 0.2, -0.3]], dtype=torch.float64)
    mv = lambda p: torch.einsum("cd,bnd->bnc", q[0], p) + t[:, None]  # noqa: E731
    h0 = F.hand_features(x, rots, pos)[..., 3:]
    h1 = F.hand_features(mv(x), q[:, None] @ rots, mv(pos))[..., 3:]
    assert torch.allclose(h0, h1, atol=1e-12)
    o0 = F.obj_features(x, center, joints, rots, pos)
    o1 = F.obj_features(mv(x), mv(center[:, None])[:, 0], mv(joints), q[:, None] @ rots, mv(pos))
    assert torch.allclose(o0[..., -3:], o1[..., -3:], atol=1e-12)          # wrist frame: invariant
    rel = o0[..., 3:-3].reshape(1, 6, 22, 3)
    rel1 = o1[..., 3:-3].reshape(1, 6, 22, 3)                               # offsets: rotate along
    assert torch.allclose(torch.einsum("cd,bnjd->bnjc", q[0], rel), rel1, atol=1e-12)


def test_local_features_sample_the_projected_pixel():
    s = 32
    u = torch.arange(s, dtype=torch.float64)
    ramp = torch.stack([u[None].expand(s, s), u[:, None].expand(s, s)])[None]   # channels: u, v
    k = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]]], dtype=torch.float64)
    x_cam = torch.tensor([[[0.02, -0.03, 0.5], [0.0, 0.0, 0.4], [0.1, 0.05, 0.6]]], dtype=torch.float64)
    uv = F.project(x_cam, k)
    np.testing.assert_allclose(uv[0, 1].numpy(), [15.5, 15.5])
    got = F.sample_local(ramp, uv, s)
    assert torch.allclose(got, uv, atol=1e-9)                 # bilinear is exact on a linear map
    wrist = torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64)
    x_net = (x_cam - wrist[:, None]) * 3.25
    vis = F.visual_features(ramp, x_net, wrist, k, 6.5, s, local=True)
    assert torch.allclose(vis[..., :2], uv, atol=1e-9)
    assert torch.allclose(vis[..., 2], x_cam[..., 2], atol=1e-12)
    glob = F.visual_features(ramp, x_net, wrist, k, 6.5, s, local=False)
    assert torch.allclose(glob, ramp.mean((2, 3))[:, None].expand(1, 3, 2))


def test_soft_argmax_and_volume_coding():
    hm = torch.full((1, 2 * 8, 8, 8), -50.0)
    hm[0, 0 * 8 + 5, 2, 6] = 50.0      # joint 0: depth 5, y 2, x 6
    hm[0, 1 * 8 + 1, 7, 0] = 50.0
    cells = soft_argmax(hm, 2)
    assert torch.allclose(cells, torch.tensor([[[6.0, 2, 5], [0, 7, 1]]]), atol=1e-4)
    k = torch.tensor([[[100.0, 0, 16], [0, 110.0, 15], [0, 0, 1]]])
    pts = torch.tensor([[[0.01, 0.02, 0.55], [-0.03, 0.0, 0.48]]])
    root = torch.tensor([0.5])
    enc = encode_volume(pts, k, root, 4, 8, 0.28)
    assert torch.allclose(decode_volume(enc, k, root, 4, 8, 0.28), pts, atol=1e-6)


def test_resnet18_has_the_standard_parameter_count():
    net = ResNet18(64)
    # torchvision's resnet18 has 11,689,512 parameters, of which the classifier has 513,000.
    assert sum(p.numel() for p in net.parameters()) == 11_689_512 - 513_000
    out = net(torch.zeros(1, 3, 64, 64))
    assert out["s32"].shape == (1, 512, 2, 2) and out["s8"].shape == (1, 128, 8, 8)


def test_decoder_output_and_skip():
    dec = SDFDecoder(10, [16, 16, 16, 16], num_classes=6)
    assert dec(torch.zeros(3, 5, 10)).shape == (3, 5, 7)
    assert dec.layers[2].in_features == 16 + 10


def test_losses_analytic():
    pred = torch.tensor([0.2, -0.01, 0.03, 0.3, -0.3], requires_grad=True)
    tgt = torch.tensor([0.04, -0.2, 0.0, 0.2, -0.02])
    # target clamped to 0.05; the prediction only towards a saturated target:
    # |0.2-0.04| + |-0.01+0.05| + |0.03-0| + |0.05-0.05| + |-0.3+0.02| = 0.51
    loss = clamped_l1(pred, tgt, 0.05)
    assert torch.isclose(loss, torch.tensor(0.51 / 5))
    loss.backward()
    # No gradient where both are saturated on the same side; a pull back everywhere else.
    assert torch.equal(pred.grad, torch.tensor([1.0, 1.0, 1.0, 0.0, -1.0]) / 5)
    rots = random_rotations(5, torch.Generator().manual_seed(0))
    assert torch.allclose(rots @ rots.transpose(1, 2), torch.eye(3).expand(5, 3, 3), atol=1e-5)
    joints = torch.randn(2, 21, 3, generator=G)
    good = ordinal_depth_loss(joints, joints, rots)
    flipped = ordinal_depth_loss(-joints, joints, rots)
    assert good < 0.05 * flipped
    logits = torch.zeros(4, 6)
    logits[torch.arange(4), torch.tensor([0, 1, 2, 3])] = 10.0
    assert part_loss(logits, torch.tensor([0, 1, 2, 3])) < 1e-3
    assert part_loss(logits, torch.tensor([-1, -1, -1, -1])) == 0
    assert part_loss(logits, torch.tensor([5, -1, -1, -1])) > 5


def test_configs_validate():
    from hoprep.errors import HoprepError
    from hogsdf.config import GsdfConfig, get_config

    paper = get_config("paper")
    assert (paper.image_size, paper.heatmap_size, paper.num_points, paper.lr) == (256, 64, 2000, 1e-4)
    assert get_config("tiny", epochs=3).epochs == 3
    with pytest.raises(HoprepError, match="heatmap_size"):
        get_config("tiny", heatmap_size=8)
    with pytest.raises(HoprepError, match="unknown"):
        GsdfConfig.from_dict({"bogus": 1})
    with pytest.raises(HoprepError, match="unknown gsdf config"):
        get_config("huge")


@pytest.mark.parametrize("source, trains_pose, trains_shape", [
    ("shape", False, True), ("pose", True, False), ("pose_detached", False, False)])
def test_center_backbone_decides_which_backbone_the_centre_loss_trains(source, trains_pose, trains_shape):
    from hogsdf.config import get_config
    from hogsdf.train import build_model

    torch.manual_seed(0)
    cfg = get_config("tiny", backbone_width=8, sdf_latent=16, decoder_dims=[16, 16], center_backbone=source)
    model = build_model(cfg)
    k = torch.tensor([[[60.0, 0, 31.5], [0, 60.0, 31.5], [0, 0, 1]]])
    state = model.encode(torch.rand(1, 3, 64, 64), k, torch.tensor([0.5]))
    state["center"].sum().backward()
    grad = lambda m: any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.parameters())  # noqa: E731
    assert grad(model.center_head)
    assert grad(model.pose_backbone) == trains_pose
    assert grad(model.shape_backbone) == trains_shape


def test_center_map_picks_the_map_and_its_upsampling():
    from hogsdf.config import get_config
    from hogsdf.train import build_model

    small = dict(backbone_width=8, sdf_latent=16, decoder_dims=[16, 16])
    deconvs = lambda m: sum(isinstance(x, torch.nn.ConvTranspose2d) for x in m.center_head.up)  # noqa: E731
    assert deconvs(build_model(get_config("tiny", **small))) == 1          # pose_map s8
    assert deconvs(build_model(get_config("tiny", center_map="s32", **small))) == 3
