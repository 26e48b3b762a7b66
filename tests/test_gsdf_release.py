"""The ``paper-obman`` / ``paper-dexycb`` recipes against the gSDF release
(``playground/hsdf_osdf_2net_pa``): layer sizes, decoder, losses, augmentation, reconstruction,
and the pretrained-backbone loader (torchvision's ResNet-18 key layout)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

import torch.nn.functional as F  # noqa: E402

from hoprep.errors import InputError  # noqa: E402
from hogsdf import losses as L  # noqa: E402
from hogsdf.config import get_config  # noqa: E402
from hogsdf.networks import DeepSDFDecoder  # noqa: E402

# Parameter counts of the release's modules, from their layer shapes (random weights).
RESNET18 = 11_689_512 - (512 * 1000 + 1000)                      # torchvision ResNet-18 without fc
UNET3 = (512 * 256 * 16 + 512) + 2 * (256 * 256 * 16 + 512)        # UNet(512, 256, 3): deconv + BN
UNET1 = 512 * 256 * 16 + 512                                      # backbone_2_sdf = UNet(512, 256, 1)


def _decoder(cin):  # SDFHead(256, 6, [512] * 4, latent_in [2]), weight norm adds one g per row
    return (cin * 512 + 2 * 512) + (512 * (512 - cin) + 2 * (512 - cin)) + 2 * (512 * 512 + 2 * 512) + 513


@pytest.mark.parametrize("name", ["paper-obman", "paper-dexycb"])
def test_paper_parameter_counts_equal_the_release(name):
    from hogsdf.train import build_model, count_parameters

    c = count_parameters(build_model(get_config(name)))
    want = {"pose_backbone": RESNET18, "hand_head": UNET3 + 256 * 21 * 64 + 21 * 64,
            "shape_backbone": RESNET18, "center_head": UNET3 + 256 * 64 + 64, "neck": UNET1,
            "encoder": 260 * 256 + 256, "hand_decoder": _decoder(262), "obj_decoder": _decoder(262)}
    assert c["parts"] == want
    assert c["total"] == 34_852_074
    assert c["trainable"]["sdf"] == 19_134_314
    assert c["trainable"]["pose"] == 34_852_074 - 19_134_314


def test_paper_recipes_carry_the_release_values():
    ob, dex = get_config("paper-obman"), get_config("paper-dexycb")
    assert (ob.recon_scale, dex.recon_scale) == (7.0, 6.2)
    assert (ob.trans_aug, dex.trans_aug) == (0.0, 0.1)
    assert (ob.sdf_add_epoch, ob.epochs, ob.lr_decay_epochs, ob.batch_size) == (1201, 1600, [600, 1200], 64)
    assert (ob.hand_feature_dim, ob.obj_feature_dim, ob.num_classes, ob.w_cls) == (6, 6, 0, 0.0)
    assert get_config("paper").to_dict() == {**ob.to_dict()}
    # The paper's Eq. 3 / 5 encodings stay selectable.
    assert get_config("paper-obman", hand_feature="kine", obj_feature="kine").hand_feature_dim == 51


def test_deepsdf_decoder_layout_dropout_and_tanh():
    torch.manual_seed(0)
    dec = DeepSDFDecoder(262, [512] * 4, 0.2)
    shapes = [tuple(layer.weight.shape) for layer in dec.layers]
    assert shapes == [(512, 262), (250, 512), (512, 512), (512, 512), (1, 512)]
    assert all(hasattr(layer, "parametrizations") for layer in dec.layers[:4])
    assert not hasattr(dec.layers[4], "parametrizations")
    x = torch.randn(64, 262) * 50
    dec.train()
    a, b = dec(x), dec(x)
    assert not torch.equal(a, b)                              # dropout in training
    dec.eval()
    assert torch.equal(dec(x), dec(x)) and dec(x).abs().max() <= 1   # tanh output


def test_release_ordinal_loss_is_zero_when_orders_agree_and_grows_when_a_pair_flips():
    g = torch.Generator().manual_seed(0)
    views = L.hemisphere_views(20, g)
    assert views.shape == (21, 3) and torch.equal(views[0], torch.tensor([0.0, 0.0, 1.0]))
    assert torch.allclose(views.norm(dim=1), torch.ones(21)) and (views[:, 2] >= 0).all()
    joints = torch.randn(2, 21, 3, generator=g)
    assert L.hand_ordinal_loss(joints, joints, views, g) == 0
    assert L.hand_ordinal_loss(joints * 1.5, joints, views, g) == 0          # orders kept
    assert L.hand_ordinal_loss(-joints, joints, views, g) > 0.1


def test_source_masks_keep_each_decoder_on_its_own_file_before_sdf_add_epoch():
    cfg = get_config("paper-obman")
    n = 8
    target = torch.zeros(1, n)
    wrong_on_obj_half = torch.cat([torch.zeros(1, 4), torch.full((1, 4), 0.03)], 1)
    hm, om = L.source_masks(n, 1200, cfg)
    assert hm.tolist() == [True] * 4 + [False] * 4 and om.tolist() == [False] * 4 + [True] * 4
    before = L.masked_sdf_l1(wrong_on_obj_half, target, cfg.clamp_dist, hm[None], one_sided=False)
    assert before == 0
    assert L.source_masks(n, 1201, cfg) == (None, None)
    after = L.masked_sdf_l1(wrong_on_obj_half, target, cfg.clamp_dist, None, one_sided=False)
    assert after == pytest.approx(0.015)
    # The release's form clamps the prediction: no gradient beyond the clamp.
    p = torch.tensor([[0.2]], requires_grad=True)
    L.masked_sdf_l1(p, torch.tensor([[-0.01]]), 0.05, None, one_sided=False).backward()
    assert p.grad.item() == 0


def test_center_loss_in_metres_is_the_mean_squared_error():
    cfg = get_config("paper-obman")
    wrist = torch.zeros(1, 3)
    batch = {"wrist": wrist, "joints": torch.zeros(1, 21, 3), "center": torch.zeros(1, 3)}
    out = {"joints": torch.zeros(1, 21, 3), "center": torch.tensor([[0.03, 0.0, 0.0]])}
    _, terms = L.gsdf_loss(out, batch, cfg, stage="sdf")
    assert set(terms) == {"center", "total"}
    assert terms["center"] == pytest.approx(0.03 ** 2 / 3)
    assert terms["total"] == pytest.approx(0.5 * 0.03 ** 2 / 3)


def test_release_rotation_draws():
    from hoprep.seeding import rng_for
    from hogsdf.data import draw_geometry_aug

    cfg = get_config("paper-dexycb")
    draws = [draw_geometry_aug(cfg, rng_for(0, f"t/{i}")) for i in range(4000)]
    rot = np.array([d[0] for d in draws])
    shift = np.array([d[1] for d in draws])
    assert abs((rot == 0).mean() - 0.4) < 0.03 and np.abs(rot).max() <= 90
    assert np.abs(shift).max() <= 0.1 and shift.std() > 0.05


def _sphere_volume(res, centers_radii, lo=-1.0, step=None):
    from hogsdf.reconstruct import grid_points

    x = grid_points(res, lo, step)
    d = np.min([np.linalg.norm(x - c, axis=1) - r for c, r in centers_radii], axis=0)
    return d.reshape((res,) * 3)


def test_two_pass_box_and_largest_component():
    from hogsdf.reconstruct import refined_box, surface

    res = 24
    balls = [(np.array([0.2, -0.1, 0.0]), 0.3), (np.array([-0.7, 0.6, 0.6]), 0.12)]
    vol = _sphere_volume(res, balls)
    lo, step = refined_box([vol, np.ones_like(vol)], res)
    inside = np.argwhere(vol < 0)
    coarse = 2 / (res - 1)
    np.testing.assert_allclose(lo, (inside.min(0) - 2) * coarse - 1)
    assert step == pytest.approx(((inside.max(0) - inside.min(0)).max() + 4) * coarse / (res - 1))
    fine = _sphere_volume(res, balls, lo, step)
    whole = surface(fine, np.zeros(3), 2.0, lo, step)
    big = surface(fine, np.zeros(3), 2.0, lo, step, keep_largest=True)
    assert len(whole.split(only_watertight=False)) == 2
    # recon_scale 2: network units are metres; the kept part is the larger ball.
    np.testing.assert_allclose(big.vertices.mean(0), balls[0][0], atol=0.02)
    np.testing.assert_allclose(np.linalg.norm(big.vertices - balls[0][0], axis=1), 0.3, atol=0.02)
    assert refined_box([np.ones_like(vol)], res) is None


def _tv_resnet18_state(seed=0):
    """A torchvision ResNet-18 state dict (its key names and shapes), random values."""
    g = torch.Generator().manual_seed(seed)
    sd = {}

    def bn(prefix, c):
        sd[f"{prefix}.weight"] = torch.rand(c, generator=g) + 0.5
        sd[f"{prefix}.bias"] = torch.randn(c, generator=g) * 0.1
        sd[f"{prefix}.running_mean"] = torch.randn(c, generator=g) * 0.1
        sd[f"{prefix}.running_var"] = torch.rand(c, generator=g) + 0.5
        sd[f"{prefix}.num_batches_tracked"] = torch.tensor(7)

    def conv(key, cout, cin, k):
        sd[key] = torch.randn(cout, cin, k, k, generator=g) * (2 / (cin * k * k)) ** 0.5

    conv("conv1.weight", 64, 3, 7)
    bn("bn1", 64)
    cin = 64
    for layer, c in enumerate([64, 128, 256, 512], start=1):
        for block in range(2):
            p = f"layer{layer}.{block}"
            conv(f"{p}.conv1.weight", c, cin if block == 0 else c, 3)
            bn(f"{p}.bn1", c)
            conv(f"{p}.conv2.weight", c, c, 3)
            bn(f"{p}.bn2", c)
            if block == 0 and layer > 1:
                conv(f"{p}.downsample.0.weight", c, cin, 1)
                bn(f"{p}.downsample.1", c)
        cin = c
    sd["fc.weight"], sd["fc.bias"] = torch.randn(1000, 512, generator=g), torch.zeros(1000)
    return sd


def _tv_forward(sd, x):
    """torchvision's ResNet-18 trunk written out with the functional API."""
    def bn(x, p):
        return F.batch_norm(x, sd[f"{p}.running_mean"], sd[f"{p}.running_var"], sd[f"{p}.weight"],
                            sd[f"{p}.bias"], False)

    x = F.max_pool2d(F.relu(bn(F.conv2d(x, sd["conv1.weight"], stride=2, padding=3), "bn1")), 3, 2, 1)
    for layer in range(1, 5):
        for block in range(2):
            p = f"layer{layer}.{block}"
            stride = 2 if (block == 0 and layer > 1) else 1
            h = F.relu(bn(F.conv2d(x, sd[f"{p}.conv1.weight"], stride=stride, padding=1), f"{p}.bn1"))
            h = bn(F.conv2d(h, sd[f"{p}.conv2.weight"], padding=1), f"{p}.bn2")
            if f"{p}.downsample.0.weight" in sd:
                x = bn(F.conv2d(x, sd[f"{p}.downsample.0.weight"], stride=stride), f"{p}.downsample.1")
            x = F.relu(h + x)
    return x


def test_backbone_weights_from_a_torchvision_layout_file(tmp_path):
    from hogsdf.train import build_model, load_backbone_weights

    sd = _tv_resnet18_state()
    path = tmp_path / "resnet18.pth"
    torch.save(sd, path)
    cfg = get_config("tiny", backbone="resnet18", backbone_width=64, sdf_latent=16, decoder_dims=[16, 16])
    model = build_model(cfg)
    assert load_backbone_weights(model, path) == ["pose_backbone", "shape_backbone"]
    own = model.pose_backbone.state_dict()
    assert torch.equal(own["stem.0.weight"], sd["conv1.weight"])
    assert torch.equal(own["stages.1.0.short.1.running_mean"], sd["layer2.0.downsample.1.running_mean"])
    assert torch.equal(own["stages.3.1.body.1.0.weight"], sd["layer4.1.conv2.weight"])
    assert torch.equal(model.shape_backbone.state_dict()["stem.1.bias"], sd["bn1.bias"])
    # Every tensor of the file (fc aside) is in the backbone, and the forward pass is torchvision's.
    values = list(own.values())
    assert all(any(v.shape == t.shape and torch.equal(v, t) for v in values)
               for k, t in sd.items() if not k.startswith("fc."))
    x = torch.rand(1, 3, 64, 64)
    model.pose_backbone.eval()
    with torch.no_grad():
        np.testing.assert_allclose(model.pose_backbone(x)["s32"].numpy(), _tv_forward(sd, x).numpy(),
                                   rtol=1e-4, atol=1e-5)
    sd["layer9.0.conv1.weight"] = torch.zeros(1)
    torch.save(sd, path)
    with pytest.raises(InputError, match="resnet18.pth"):
        load_backbone_weights(model, path)


def test_describe_through_both_command_names(capsys):
    from cli.hoeval_main import main as hoeval_main
    from cli.hogsdf_main import main as hogsdf_main

    assert hogsdf_main(["describe", "--config", "paper-obman"]) == 0
    text = capsys.readouterr().out
    assert "34,852,074" in text and "trainable in the sdf stage: 19,134,314" in text
    assert hoeval_main(["gsdf", "describe", "--config", "paper-obman"]) == 0
    assert capsys.readouterr().out == text


def test_metrics_and_pipeline_do_not_import_the_model():
    import subprocess
    import sys

    code = ("import sys, hoeval.metrics, hoeval.score, hoprep.pipeline.build; "
            "print(sorted(m for m in sys.modules if m.startswith('hogsdf') or m == 'torch'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_train_refuses_inconsistent_options(tmp_path):
    from hoprep.errors import HoprepError
    from hogsdf.train import train

    cfg = get_config("tiny")
    with pytest.raises(HoprepError, match="--device cuda"):
        train(tmp_path, cfg, tmp_path / "run", amp=True)
    with pytest.raises(HoprepError, match="pose-weights"):
        train(tmp_path, cfg, tmp_path / "run", stage="sdf")
    with pytest.raises(HoprepError, match="pose-weights"):
        train(tmp_path, cfg, tmp_path / "run", stage="pose", pose_weights=tmp_path / "p.pt")
    with pytest.raises(HoprepError, match="stage"):
        train(tmp_path, cfg, tmp_path / "run", stage="both")


def _encoder(dim=256, depth=8, inner=1024, mlp=1024):  # pre-norm layers + the final LayerNorm
    layer = 2 * dim + dim * 3 * inner + (inner * dim + dim) + 2 * dim + (dim * mlp + mlp) + (mlp * dim + dim)
    return depth * layer + 2 * dim


@pytest.mark.parametrize("frames", [3, 5])
def test_video_recipes_have_the_release_transformer(frames, tmp_path):
    from hogsdf.train import build_model, count_parameters, export_weights, load_init_weights

    cfg = get_config(f"paper-dexycb-video{frames}")
    assert (cfg.num_frames, cfg.batch_size, cfg.recon_scale) == (frames, 16, 6.2)
    model = build_model(cfg)
    c = count_parameters(model)
    # VideoTransformer(image_size 16, depth 8, heads 4, dim_head 256): embedding, position, two encoders.
    assert c["parts"]["transformer"] == (256 * 256 + 256) + 256 * 256 + 2 * _encoder()
    assert c["total"] == 34_852_074 + c["parts"]["transformer"]
    # Initialised from a single-frame model: everything but the transformer.
    single = export_weights(build_model(get_config("paper-dexycb")), tmp_path / "single.pt")
    assert load_init_weights(model, single) == ["transformer"]
    with pytest.raises(InputError, match="single.pt"):
        load_init_weights(build_model(get_config("paper-obman", sdf_latent=128)), single)


def test_video_transformer_refines_the_middle_frame_from_its_neighbours():
    from hogsdf.networks import VideoTransformer

    torch.manual_seed(0)
    vt = VideoTransformer(8, 16, dim=8, depth=2, heads=2, head_dim=4).eval()
    clip = torch.randn(2, 3, 8, 4, 4)
    out = vt(clip)
    assert out.shape == (2, 8, 4, 4)
    other = clip.clone()
    other[:, 0] += 1.0
    assert not torch.allclose(vt(other), out)
    assert torch.allclose(vt(clip[:1]), out[:1], atol=1e-6)        # items do not mix
