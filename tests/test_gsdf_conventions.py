"""``--conventions release|ours``, ``--recon-center``, the release's checkpoints and pose recipe.

Each of the release's conventions is checked against a direct evaluation of its formula
(``common/utils/pose_utils.py``, ``common/utils/sdf_utils.py``, ``common/mano/inverse_kinematics.py``,
``playground/hsdf_osdf_2net_pa/net.py`` and ``recon.py``), written out here with plain torch /
numpy. The import test builds a state dict with the release's key names and layer shapes
(random values), independently of our key table, and evaluates the release's network from it
functionally.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

import torch.nn.functional as F  # noqa: E402
import trimesh  # noqa: E402

from hoprep.errors import InputError  # noqa: E402
from hogsdf import features as feats  # noqa: E402
from hogsdf.config import get_config  # noqa: E402
from hogsdf.kinematics import TorchMano, wrist_rotation  # noqa: E402
from hogsdf.networks import decode_volume  # noqa: E402
from volume_coding import encode_volume  # noqa: E402
from test_gsdf_pipeline import IDS, data_dir  # noqa: E402,F401 - the pipeline's data directory fixture
from test_gsdf_release import _tv_forward, _tv_resnet18_state  # noqa: E402

K256 = torch.tensor([[[480.0, 0.0, 128.0], [0.0, 480.0, 128.0], [0.0, 0.0, 1.0]]])


def _template21(mano_root):
    from hoprep.mano import load_mano

    tm = TorchMano(load_mano(mano_root)).double()
    return tm, tm(torch.zeros(1, 48, dtype=torch.float64))["joints"]


# --- 1. decoding the heatmaps -------------------------------------------------------------

def test_release_decoding_puts_a_cell_at_its_corner():
    cells = torch.tensor([[[10.0, 20.0, 32.0], [0.0, 63.0, 0.0], [31.25, 7.5, 50.5]]])
    root = torch.tensor([0.6])
    rel = decode_volume(cells, K256, root, 4, 64, 0.28, "release")
    # pose_utils.decode_volume: u = cell * (256 // 64), z = (c / 64 * 2 - 1) * depth_dim + root.
    u, v = cells[..., 0] * 4, cells[..., 1] * 4
    z = (cells[..., 2] / 64 * 2 - 1) * 0.28 + root
    want = torch.stack([(u - 128) / 480 * z, (v - 128) / 480 * z, z], -1)
    torch.testing.assert_close(rel, want, rtol=0, atol=1e-7)
    ours = decode_volume(cells, K256, root, 4, 64, 0.28)
    # The same heatmaps: ours is +1.5 px and +4.375 mm from the release's.
    assert torch.allclose(ours[..., 2] - rel[..., 2], torch.tensor(0.28 / 64), atol=1e-7)
    uv = lambda p: (p[..., :2] / p[..., 2:] * 480 + 128)  # noqa: E731
    torch.testing.assert_close(uv(ours) - uv(rel), torch.full_like(uv(rel), 1.5), rtol=0, atol=1e-4)
    torch.testing.assert_close(encode_volume(rel, K256, root, 4, 64, 0.28, "release"), cells, rtol=0, atol=1e-4)


# --- 2. the sampling grid of the pixel-aligned features -----------------------------------

def test_release_sampling_grid_is_align_corners_over_the_crop():
    s, w = 256, 16
    ramp = torch.arange(w, dtype=torch.float32).expand(1, 1, w, w).contiguous()   # value = column
    uv = torch.tensor([[[0.0, 100.0], [64.0, 10.0], [200.5, 30.0], [256.0, 5.0]]])
    rel = feats.sample_local(ramp, uv, s, "release")[0, :, 0]
    # sdf_utils.pixel_align: grid uv / 256 * 2 - 1, align_corners=True -> column uv / 256 * (w - 1).
    torch.testing.assert_close(rel, uv[0, :, 0] / s * (w - 1), rtol=0, atol=1e-5)
    ours = feats.sample_local(ramp, uv[:, :3], s)[0, :, 0]
    want = ((uv[0, :3, 0] + 0.5) / s * w - 0.5).clamp(0, w - 1)   # align_corners=False, border cells
    torch.testing.assert_close(ours, want, rtol=0, atol=1e-5)
    # The release reads at uv the value ours reads at uv * 15 / 16 + 7.5: +7.5 px at the left
    # edge of the crop, -8.5 px at the right one.
    inner = torch.tensor([[[40.0, 40.0], [128.0, 40.0], [220.0, 40.0]]])
    same = feats.sample_local(ramp, inner * 15 / 16 + 7.5, s)
    torch.testing.assert_close(feats.sample_local(ramp, inner, s, "release"), same, rtol=0, atol=1e-5)


# --- 3. the wrist rotation --------------------------------------------------------------

def _release_kabsch(template21: np.ndarray, joints21: np.ndarray) -> np.ndarray:
    """inverse_kinematics.ik_solver_mano: H = T_0 P_0^T over the 5 palm bones, R = V U^T,
    left at the identity where det R = -1."""
    bones = [1, 5, 9, 13, 17]
    t0 = (template21[bones] - template21[0]).T
    p0 = (joints21[bones] - joints21[0]).T
    u, _, vt = np.linalg.svd(t0 @ p0.T)
    r = vt.T @ u.T
    return r if abs(np.linalg.det(r) + 1) > 1e-6 else np.eye(3)


def test_release_kabsch_uses_five_bones_and_no_reflection_fix():
    rng = np.random.default_rng(4)
    t = rng.normal(0, 0.05, (21, 3))                    # a template whose palm is not flat
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    moved = t @ rot.T
    moved[1] += np.array([0.01, -0.02, 0.015])          # the thumb base off the template
    mirrored = t * np.array([-1.0, 1.0, 1.0])           # a reflected hand: the best fit has det -1
    joints = torch.from_numpy(np.stack([moved, mirrored]))
    rest = torch.from_numpy(t)[None].expand(2, -1, -1)
    rel = wrist_rotation(rest, joints, "release").numpy()
    for i in range(2):
        np.testing.assert_allclose(rel[i], _release_kabsch(t, joints[i].numpy()), atol=1e-10)
    np.testing.assert_allclose(rel[1], np.eye(3), atol=0)
    ours = wrist_rotation(rest, joints).numpy()
    np.testing.assert_allclose(ours[0], rot, atol=1e-10)          # the 4 bones ignore the thumb
    assert np.abs(rel[0] - rot).max() > 1e-3                       # the thumb base moves the release's
    assert np.linalg.det(ours[1]) == pytest.approx(1.0) and np.abs(ours[1] - np.eye(3)).max() > 0.1


# --- 4. the frame origin in training ----------------------------------------------------------

def test_release_keeps_the_wrist_frame_at_the_network_origin(mano_root):
    from hogsdf.train import build_model

    torch.manual_seed(0)
    _, rest = _template21(mano_root)
    pred = (rest.float() + torch.tensor([0.01, -0.02, 0.5]))        # the predicted joints
    gt_wrist = pred[:, 0] + torch.tensor([[0.02, 0.01, -0.03]])     # the network origin
    s = 6.5 / 2
    for conv in ("ours", "release"):
        model = build_model(get_config("tiny", conventions=conv), mano_root)
        fr = model.hand_frames(pred, gt_wrist)
        want = (pred[:, 0] - gt_wrist) * s if conv == "ours" else torch.zeros(1, 3)
        torch.testing.assert_close(fr["pos"][:, 0], want, rtol=0, atol=1e-6)
        torch.testing.assert_close(fr["joints"], (pred - gt_wrist[:, None]) * s)
        # hkine6: [x, R_0^T (x - t_0)]: the release's wrist-frame coordinates of a point x
        # are R_0^T x (kinematic_embedding with global_trans[:, 0] = [R_0 | 0]).
        x = torch.tensor([[[0.1, -0.2, 0.3]]])
        h = feats.hand_features(x, fr["rots"], fr["pos"], "wrist")[0, 0, 3:]
        r0 = fr["rots"][0, 0]
        torch.testing.assert_close(h, r0.T @ (x[0, 0] - want[0]), rtol=0, atol=1e-6)


# --- import of a release checkpoint, and the network under the release's conventions -----

def _bn(sd, prefix, c, g):
    sd[f"{prefix}.weight"] = torch.rand(c, generator=g) + 0.5
    sd[f"{prefix}.bias"] = torch.randn(c, generator=g) * 0.1
    sd[f"{prefix}.running_mean"] = torch.randn(c, generator=g) * 0.1
    sd[f"{prefix}.running_var"] = torch.rand(c, generator=g) + 0.5
    sd[f"{prefix}.num_batches_tracked"] = torch.tensor(3)


def _unet(sd, prefix, cin, stages, g):            # UNet(cin, 256, stages).deconv_layers
    for i in range(stages):
        c = cin if i == 0 else 256
        sd[f"{prefix}.deconv_layers.{3 * i}.weight"] = torch.randn(c, 256, 4, 4, generator=g) / math.sqrt(c * 4)
        _bn(sd, f"{prefix}.deconv_layers.{3 * i + 1}", 256, g)


def _sdf_head(sd, prefix, g, cin=262):             # SDFHead(256, 6, [512] * 4, latent_in [2])
    dims = [cin, 512, 512, 512, 512, 1]
    for i in range(5):
        out = dims[i + 1] - cin if i + 1 == 2 else dims[i + 1]
        v = torch.randn(out, dims[i], generator=g) / math.sqrt(dims[i])
        if i < 4:
            sd[f"{prefix}.lin{i}.weight_g"] = torch.rand(out, 1, generator=g) + 0.5
            sd[f"{prefix}.lin{i}.weight_v"] = v
        else:
            sd[f"{prefix}.lin{i}.weight"] = v
        sd[f"{prefix}.lin{i}.bias"] = torch.randn(out, generator=g) * 0.1


def release_network(seed=0) -> dict:
    """The release's SDF-stage state dict (``playground/hsdf_osdf_2net_pa/net.py``, the DDP
    model: keys ``module.*``) with random values."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for prefix in ("pose_model.backbone", "backbone"):
        tv = _tv_resnet18_state(seed + len(prefix))
        sd.update({f"{prefix}.{k}": v for k, v in tv.items() if not k.startswith("fc.")})
    _unet(sd, "pose_model.neck", 512, 3, g)
    sd["pose_model.volume_head.layers.0.weight"] = torch.randn(21 * 64, 256, 1, 1, generator=g) / 16
    sd["pose_model.volume_head.layers.0.bias"] = torch.randn(21 * 64, generator=g) * 0.1
    _unet(sd, "neck", 512, 3, g)
    sd["volume_head.layers.0.weight"] = torch.randn(64, 256, 1, 1, generator=g) / 16
    sd["volume_head.layers.0.bias"] = torch.randn(64, generator=g) * 0.1
    _unet(sd, "backbone_2_sdf", 512, 1, g)
    sd["sdf_encoder.weight"] = torch.randn(256, 260, generator=g) / math.sqrt(260)
    sd["sdf_encoder.bias"] = torch.randn(256, generator=g) * 0.1
    _sdf_head(sd, "hand_sdf_head", g)
    _sdf_head(sd, "obj_sdf_head", g)
    return {f"module.{k}": v for k, v in sd.items()}


def _strip(sd, prefix):
    return {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}


def _rel_unet(sd, prefix, x, stages):
    for i in range(stages):
        x = F.conv_transpose2d(x, sd[f"{prefix}.deconv_layers.{3 * i}.weight"], stride=2, padding=1)
        b = f"{prefix}.deconv_layers.{3 * i + 1}"
        x = F.relu(F.batch_norm(x, sd[f"{b}.running_mean"], sd[f"{b}.running_var"], sd[f"{b}.weight"],
                                sd[f"{b}.bias"], False))
    return x


def _rel_soft_argmax(hm, joints):                  # pose_utils.soft_argmax
    b, _, h, w = hm.shape
    d = hm.shape[1] // joints
    p = F.softmax(hm.reshape(b, joints, -1), 2).reshape(b, joints, d, h, w)
    return torch.stack([(p.sum((2, 3)) * torch.arange(w)).sum(-1), (p.sum((2, 4)) * torch.arange(h)).sum(-1),
                        (p.sum((3, 4)) * torch.arange(d)).sum(-1)], -1)


def _rel_decode(c, center3d, k):                   # pose_utils.decode_volume (256 px, 64^3, 0.28)
    u, v = c[..., 0] * 4, c[..., 1] * 4
    z = (c[..., 2] / 64 * 2 - 1) * 0.28 + center3d[:, 2:]
    return torch.stack([(u - k[:, 0, 2:]) / k[:, 0, :1] * z, (v - k[:, 1, 2:]) / k[:, 1, 1:2] * z, z], -1)


def _rel_sdf_head(sd, prefix, x):                  # SDFHead.forward in eval mode
    h = x
    for i in range(5):
        if i == 2:
            h = torch.cat([h, x], -1)
        if i < 4:
            v = sd[f"{prefix}.lin{i}.weight_v"]
            weight = sd[f"{prefix}.lin{i}.weight_g"] * v / v.norm(dim=1, keepdim=True)
        else:
            weight = sd[f"{prefix}.lin{i}.weight"]
        h = F.linear(h, weight, sd[f"{prefix}.lin{i}.bias"])
        if i < 4:
            h = F.relu(h)
    return torch.tanh(h)


def release_forward(sd, image, k, hand_center, pts, template21, recon_scale=7.0):
    """The release's test-time network (net.py, recon.py, sdf_utils, ik_solver_mano), evaluated
    from its state dict: joints, centre, hand and object SDF at network-frame points."""
    sd = _strip(sd, "module.")
    pose_feat = _tv_forward(_strip(sd, "pose_model.backbone."), image)
    hm = F.conv2d(_rel_unet(sd, "pose_model.neck", pose_feat, 3), sd["pose_model.volume_head.layers.0.weight"],
                  sd["pose_model.volume_head.layers.0.bias"])
    joints = _rel_decode(_rel_soft_argmax(hm, 21), hand_center, k)
    shape_feat = _tv_forward(_strip(sd, "backbone."), image)
    chm = F.conv2d(_rel_unet(sd, "neck", shape_feat, 3), sd["volume_head.layers.0.weight"],
                   sd["volume_head.layers.0.bias"])
    center = _rel_decode(_rel_soft_argmax(chm, 1), hand_center, k)[:, 0]
    r0 = torch.from_numpy(_release_kabsch(template21.double().numpy(), joints[0].double().numpy())).float()
    fmap = _rel_unet(sd, "backbone_2_sdf", shape_feat, 1)
    xyz = pts * 2 / recon_scale + hand_center[:, None]                      # pixel_align
    uvw = torch.einsum("bij,bnj->bni", k, xyz)
    grid = (uvw[..., :2] / uvw[..., 2:]) / 256 * 2 - 1
    sampled = F.grid_sample(fmap, grid[:, :, None], align_corners=True)[..., 0].transpose(1, 2)
    vis = torch.cat([sampled, xyz[..., 2:], F.normalize(xyz, dim=-1)], -1)
    lat = F.linear(vis, sd["sdf_encoder.weight"], sd["sdf_encoder.bias"])
    hand_in = torch.cat([lat, pts, pts @ r0], -1)                            # [x, R_0^T x]
    c_net = (center - hand_center) * recon_scale / 2
    obj_in = torch.cat([lat, pts, pts - c_net[:, None]], -1)
    return {"joints": joints, "center": center, "hand_sdf": _rel_sdf_head(sd, "hand_sdf_head", hand_in)[..., 0],
            "obj_sdf": _rel_sdf_head(sd, "obj_sdf_head", obj_in)[..., 0]}


@pytest.fixture(scope="module")
def imported(mano_root):
    """Our paper-obman model (conventions release) with a release state dict imported."""
    from hogsdf import release
    from hogsdf.train import build_model

    net = release_network()
    model = build_model(release.release_config(get_config("paper-obman")), mano_root)
    release.load_into(model, net, "release.pth.tar")
    return model.eval(), net


def test_every_release_tensor_lands_where_the_table_says(imported):
    from hogsdf.release import our_key

    model, net = imported
    ours = model.state_dict()
    assert len(net) == 316
    targets = {our_key(k) for k in net}
    assert targets == set(ours)                                  # one to one
    for key, value in net.items():
        assert torch.equal(ours[our_key(key)], value), key
    # A few places by hand (the release's module names -> ours).
    pairs = {"module.pose_model.backbone.layer2.0.downsample.1.running_var":
             "pose_backbone.stages.1.0.short.1.running_var",
             "module.pose_model.neck.deconv_layers.6.weight": "hand_head.up.6.weight",
             "module.volume_head.layers.0.bias": "center_head.out.bias",
             "module.backbone_2_sdf.deconv_layers.1.running_mean": "neck.1.running_mean",
             "module.hand_sdf_head.lin1.weight_v": "hand_decoder.layers.1.parametrizations.weight.original1",
             "module.obj_sdf_head.lin3.weight_g": "obj_decoder.layers.3.parametrizations.weight.original0",
             "module.obj_sdf_head.lin4.weight": "obj_decoder.layers.4.weight",
             "module.backbone.conv1.weight": "shape_backbone.stem.0.weight"}
    for theirs, mine in pairs.items():
        assert torch.equal(ours[mine], net[theirs]), theirs


def _unflatten_palm(mano: TorchMano) -> None:
    """Move the vertices of the stand-in thumb base out of its (flat) palm's plane by 8 mm, so
    that the 5-bone Kabsch fit is well-posed (MANO's palm is not flat; with a flat one the sign
    of the fit's third axis, hence the release's identity fallback, is float noise)."""
    rest = mano(torch.zeros(1, 48))["joints"][0].double()
    bones = rest[[1, 5, 9, 13, 17]] - rest[0]
    normal = torch.linalg.svd(bones)[2][-1].float()
    thumb = mano.j_regressor[13] > 0                       # MANO joint 13: the thumb base
    mano.v_template[thumb] += 0.008 * normal


def test_network_under_release_conventions_is_the_release_formulas(imported):
    model, net = imported
    saved_template = model.mano.v_template.clone()
    _unflatten_palm(model.mano)
    try:
        _check_release_formulas(model, net)
    finally:
        model.mano.v_template.copy_(saved_template)


def _check_release_formulas(model, net):
    rest = model.mano(torch.zeros(1, 48))["joints"]
    bones = (rest[0, [1, 5, 9, 13, 17]] - rest[0, 0]).double()
    assert torch.linalg.svd(bones)[1][-1] > 1e-3                # a palm that is not flat
    g = torch.Generator().manual_seed(1)
    image = torch.rand(1, 3, 256, 256, generator=g)
    hand_center = torch.tensor([[0.02, -0.01, 0.55]])                       # the ground-truth wrist
    pts = (torch.rand(1, 48, 3, generator=g) * 2 - 1) * 0.6
    with torch.no_grad():
        want = release_forward(net, (image - model.mean) / model.std, K256, hand_center, pts, rest[0])
        state = model.encode(image, K256, hand_center[:, 2])
        got = model.decode(state, hand_center, pts)
        torch.testing.assert_close(state["joints"], want["joints"], rtol=0, atol=1e-5)
        torch.testing.assert_close(state["center"], want["center"], rtol=0, atol=1e-5)
        # float32 noise of the wrist rotation (ours goes through axis-angle and forward kinematics)
        torch.testing.assert_close(got["hand_sdf"], want["hand_sdf"], rtol=0, atol=5e-5)
        torch.testing.assert_close(got["obj_sdf"], want["obj_sdf"], rtol=0, atol=5e-5)
        # Under our conventions the same weights give other outputs.
        saved = model.cfg
        model.cfg = get_config("paper-obman")
        try:
            other = model.decode(model.encode(image, K256, hand_center[:, 2]), hand_center, pts)
        finally:
            model.cfg = saved
    assert (other["hand_sdf"] - want["hand_sdf"]).abs().max() > 1e-3


@pytest.mark.slow   # three 139 MB files and two paper-size reconstructions: ~25 s
def test_release_checkpoint_files_import_and_predict(imported, data_dir, mano_root, tmp_path, capsys):  # noqa: F811
    from cli.hogsdf_main import main
    from hogsdf import release
    from hogsdf.reconstruct import load_model

    model, net = imported
    ckpt = tmp_path / "snapshot_1600.pth.tar"
    torch.save({"network": net, "optimizer": {"state": {}, "param_groups": []}, "epoch": 1600}, ckpt)
    out = tmp_path / "model.pt"
    assert main(["import-release", str(ckpt), "--config", "paper-obman", "--out", str(out),
                 "--mano-root", str(mano_root)]) == 0
    back = load_model(out, mano_root=mano_root)
    assert back.cfg.conventions == "release" and back.cfg.name == "paper-obman"
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in back.state_dict().items())
    # predict straight from the release file, and from the imported model.pt: the same meshes.
    for name, weights, extra in (("direct", ckpt, ["--config", "paper-obman", "--conventions", "release"]),
                                 ("imported", out, [])):
        assert main(["predict", "--weights", str(weights), "--data", str(data_dir), "--out",
                     str(tmp_path / name), "--resolution", "10", "--limit", "1", "--mano-root",
                     str(mano_root), *extra]) == 0
        record = json.loads((tmp_path / name / "prediction.json").read_text())
        assert record["conventions"] == "release" and record["recon_center"] == "gt-wrist"
    a, b = (json.loads((tmp_path / n / "hand_pose" / f"{IDS[0]}.json").read_text()) for n in ("direct", "imported"))
    assert a == b
    # A key the table does not know, a wrong shape, a missing tensor: one line naming the file.
    bad = dict(net)
    bad["module.rot_head.fc.weight"] = torch.zeros(3, 3)
    torch.save({"network": bad, "epoch": 1}, ckpt)
    capsys.readouterr()
    assert main(["import-release", str(ckpt), "--config", "paper-obman", "--out", str(tmp_path / "x.pt"),
                 "--mano-root", str(mano_root)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "snapshot_1600.pth.tar" in err[0] and "'module.rot_head.fc.weight'" in err[0]
    assert not (tmp_path / "x.pt").exists()
    bad = {k: v for k, v in net.items() if "obj_sdf_head.lin4.bias" not in k}
    with pytest.raises(InputError, match="x.pth.tar.*obj_decoder.layers.4.bias"):
        release.load_into(model, bad, "x.pth.tar")
    bad = dict(net)
    bad["module.sdf_encoder.weight"] = torch.zeros(256, 256)
    with pytest.raises(InputError, match=r"x.pth.tar.*sdf_encoder.weight.*\(256, 256\)"):
        release.load_into(model, bad, "x.pth.tar")
    with pytest.raises(InputError, match="pose-stage"):
        release.load_into(model, {k: v for k, v in net.items() if "pose_model" not in k}, "x.pth.tar")


def test_pose_stage_checkpoint_loads_into_the_pose_network_alone(imported, mano_root, tmp_path):
    from hogsdf.train import build_model, load_pose_weights, pose_depth_range

    model, net = imported
    pose_only = {k.replace("module.pose_model.", "module."): v for k, v in net.items()
                 if k.startswith("module.pose_model.")}                     # pose_kpt's layout
    path = tmp_path / "pose_kpt.pth.tar"
    torch.save({"network": pose_only, "optimizer": {}, "epoch": 100}, path)
    fresh = build_model(get_config("paper-obman"), mano_root)
    load_pose_weights(fresh, path)
    assert fresh.pose_frozen
    for name in ("pose_backbone", "hand_head"):
        for k, v in getattr(fresh, name).state_dict().items():
            assert torch.equal(v, model.state_dict()[f"{name}.{k}"]), k
    assert pose_depth_range(path) == pytest.approx(0.20)


# --- 5. the reconstruction centre, recorded and marked --------------------------------------

def test_recon_center_gt_wrist_is_recorded_and_centres_the_grid(data_dir, mano_root, tmp_path):  # noqa: F811
    import trimesh as tm

    from hogsdf.reconstruct import WEIGHTS_DIR, predict

    if not (WEIGHTS_DIR / "tiny.pt").is_file():
        pytest.skip("no bundled weights in this checkout")
    ann = json.loads((data_dir / "annotations.json").read_text())["annotations"]
    gt_wrist = {a["file_name"]: np.array(a["hand_joints_3d"][0]) for a in ann}
    meshes = 0
    for center in ("predicted", "gt-wrist"):
        out = tmp_path / center
        failures = predict("bundled", data_dir, out, resolution=16, mano_root=mano_root, recon_center=center,
                           progress=False)
        assert all("surface" in why for why in failures.values())        # only empty level sets
        record = json.loads((out / "prediction.json").read_text())
        assert record["recon_center"] == center and record["conventions"] == "ours"
        assert len(record["ground_truth_at_test"]) == (2 if center == "gt-wrist" else 1)
        for id in IDS:
            joints = np.array(json.loads((out / "hand_pose" / f"{id}.json").read_text())["joints"])
            anchor = gt_wrist[id] if center == "gt-wrist" else joints[0]
            for part in ("hand", "obj"):
                path = out / "sdf_mesh" / f"{id}_{part}.ply"
                if not path.is_file():
                    continue
                v = tm.load(path, process=False).vertices
                assert np.abs(v - anchor).max() <= 2 / 6.5 + 1e-6        # the grid's cube
                meshes += center == "gt-wrist"
    assert meshes > 0


def test_score_summary_and_leaderboard_mark_ground_truth_at_test(tmp_path):
    from conftest import hand_mesh, obj_mesh, write_gt, write_pred
    from hoeval.metrics.conventions import Conventions
    from hoeval.report import load_run
    from hoeval.report.table import build_table
    from hoeval.score import score
    from hoprep.io import write_json_atomic

    gt = write_gt(tmp_path / "gt", ["s"])
    runs = []
    for name, record in (("plain", None), ("gtw", {"tool": "hogsdf", "recon_center": "gt-wrist",
                                                   "ground_truth_at_test": ["wrist depth", "wrist position"]})):
        pred = tmp_path / name
        write_pred(pred, "s", hand_mesh(), obj_mesh())
        if record is not None:
            write_json_atomic(pred / "prediction.json", record)
        res = score(pred, gt, tmp_path / f"{name}_eval", Conventions(n_points=500), metrics=["surface"],
                    progress=False)
        assert res.summary["prediction"] == record
        runs.append(load_run(tmp_path / f"{name}_eval"))
    rows, _ = build_table(runs)
    by = {r.name: r for r in rows}
    assert by["gtw"].warnings == ["used ground truth at test time: wrist depth; wrist position"]
    assert by["plain"].warnings == []


# --- 6, 7. the release's largest component and second-pass box -----------------------------

def test_release_largest_component_keeps_watertight_parts_only():
    from hogsdf.reconstruct import largest_component

    small = trimesh.creation.icosphere(2, 0.05)
    big = trimesh.creation.icosphere(2, 0.08)
    big.apply_translation([0.3, 0, 0])
    sheet = trimesh.Trimesh([[1, 0, 0], [2, 0, 0], [1, 1, 0], [2, 1, 0]], [[0, 1, 2], [1, 3, 2]])  # open, 1 m^2
    one_closed = trimesh.util.concatenate([small, sheet])
    assert len(largest_component(one_closed).faces) == 2                         # ours: the sheet
    assert len(largest_component(one_closed, "release").faces) == len(one_closed.faces)   # whole mesh
    two_closed = trimesh.util.concatenate([small, big, sheet])
    assert len(largest_component(two_closed).faces) == 2
    kept = largest_component(two_closed, "release")                              # the bigger sphere
    assert kept.is_watertight and kept.area == pytest.approx(big.area)


def test_release_second_pass_box_counts_an_empty_sdf_as_the_grid_corner():
    from hogsdf.reconstruct import refined_box

    res = 20
    vol = np.ones((res,) * 3)
    vol[8:12, 9:14, 10:13] = -1
    empty = np.ones_like(vol)
    step = 2 / (res - 1)
    lo, st = refined_box([vol, empty], res)
    np.testing.assert_allclose(lo, (np.array([8, 9, 10]) - 2) * step - 1)
    assert st == pytest.approx((4 + 4) * step / (res - 1))
    # get_higher_res_cube: the empty SDF gives min = max = index (0, 0, 0).
    lo, st = refined_box([vol, empty], res, "release")
    np.testing.assert_allclose(lo, -2 * step - 1)
    assert st == pytest.approx((13 + 4) * step / (res - 1))
    assert refined_box([empty, empty], res) is None
    lo, st = refined_box([empty, empty], res, "release")
    np.testing.assert_allclose(lo, -2 * step - 1)
    assert st == pytest.approx(4 * step / (res - 1))


# --- 8. the release's pose stage ------------------------------------------------------------

def test_paper_pose_stage_is_the_release_pose_kpt_recipe():
    for name in ("paper-obman", "paper-dexycb"):
        pose = get_config(name, stage="pose")
        assert (pose.epochs, pose.lr_decay_epochs, pose.lr_decay_factor, pose.batch_size, pose.lr) == \
            (100, [40, 80], 0.5, 32, 1e-4)
        assert (pose.joint_loss, pose.pose_depth_m, pose.depth_range_m) == ("mse_m", 0.20, 0.28)
        sdf = get_config(name, stage="sdf")
        assert (sdf.epochs, sdf.batch_size, sdf.pose_depth_m, sdf.joint_loss) == (1600, 64, 0.28, "net_sum")
    assert get_config("tiny", stage="pose") == get_config("tiny")
    assert get_config("paper-obman", stage="pose", epochs=7).epochs == 7
    sched = torch.optim.lr_scheduler.MultiStepLR(torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1e-4),
                                                 get_config("paper-obman", stage="pose").lr_decay_epochs, 0.5)
    lrs = []
    for _ in range(100):
        lrs.append(sched.get_last_lr()[0])
        sched.optimizer.step()
        sched.step()
    assert lrs[39] == pytest.approx(1e-4) and lrs[40] == pytest.approx(5e-5) and lrs[99] == pytest.approx(2.5e-5)


def test_release_pose_loss_is_mse_in_metres_plus_the_ordinal_loss_in_metres():
    from hogsdf import losses as L

    cfg = get_config("paper-obman", stage="pose")
    g = torch.Generator().manual_seed(2)
    tj = torch.randn(2, 21, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.6])
    pj = tj + torch.randn(2, 21, 3, generator=g) * 0.01
    batch = {"joints": tj, "wrist": tj[:, 0] + 0.003, "center": torch.zeros(2, 3)}
    _, terms = L.gsdf_loss({"joints": pj}, batch, cfg, torch.Generator().manual_seed(5), stage="pose")
    gen = torch.Generator().manual_seed(5)
    ordinal = L.hand_ordinal_loss(pj, tj, L.hemisphere_views(20, gen), gen)
    assert terms["joints"] == pytest.approx(float(((pj - tj) ** 2).mean()), rel=1e-6)
    assert terms["ordinal"] == pytest.approx(float(ordinal), rel=1e-6)
    assert terms["total"] == pytest.approx(terms["joints"] + terms["ordinal"], rel=1e-6)
    ours = L.gsdf_loss({"joints": pj}, batch, get_config("paper-obman"), torch.Generator().manual_seed(5),
                       stage="pose")[1]
    assert ours["joints"] == pytest.approx(float(((pj - tj) * 3.5).pow(2).sum(-1).mean()), rel=1e-6)


def test_sdf_stage_under_ours_decodes_with_the_pose_runs_depth_range(mano_root, tmp_path):
    from hogsdf.train import build_model, export_weights, pose_depth_range

    cfg = get_config("tiny", pose_depth_range_m=0.2)
    path = export_weights(build_model(cfg, mano_root), tmp_path / "pose.pt")
    assert pose_depth_range(path) == pytest.approx(0.2)
    model = build_model(cfg, mano_root).eval()
    image = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    root = torch.tensor([0.5])
    k = torch.tensor([[[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]]])
    with torch.no_grad():
        cells = model.hand_head(model.pose_backbone((image - model.mean) / model.std)["s8"])
        got = model.joints(image, k, root)
        torch.testing.assert_close(got, decode_volume(cells, k, root, 4, 16, 0.2), rtol=0, atol=1e-6)


# --- the command line and the weights' README ------------------------------------------------

def test_hogsdf_subcommands_have_description_paragraphs_and_the_readme_install_hint():
    import argparse
    from pathlib import Path

    from cli import hogsdf_main

    parser = hogsdf_main.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(hogsdf_main.DESCRIPTIONS)
    for name, child in sub.choices.items():
        assert child.description == hogsdf_main.DESCRIPTIONS[name] and len(child.description) > 100, name
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    hint = 'pip install torch==2.13.0 && pip install -e ".[model]"'
    assert hint in readme and hint in hogsdf_main.HELP


def test_weights_readme_states_the_tiny_parameter_count(mano_root):
    from pathlib import Path

    from hogsdf.train import build_model, count_parameters

    n = count_parameters(build_model(get_config("tiny"), mano_root))["total"]
    text = (Path(__file__).parents[1] / "hogsdf" / "weights" / "README.md").read_text()
    assert f"{n:,} parameters" in text


def test_train_and_predict_take_the_conventions(data_dir, mano_root, tmp_path):  # noqa: F811
    from cli.hogsdf_main import main

    run = tmp_path / "run"
    assert main(["train", "--data", str(data_dir), "--out", str(run), "--mano-root", str(mano_root),
                 "--epochs", "1", "--batch-size", "2", "--max-steps", "1", "--conventions", "release",
                 "--no-progress"]) == 0
    assert json.loads((run / "config.json").read_text())["conventions"] == "release"
    joints = {}
    for name, extra in (("own", []), ("ours", ["--conventions", "ours"])):
        pred = tmp_path / name
        assert main(["predict", "--weights", str(run / "model.pt"), "--data", str(data_dir), "--out", str(pred),
                     "--resolution", "8", "--limit", "1", "--mano-root", str(mano_root), "--no-progress",
                     *extra]) == 0
        record = json.loads((pred / "prediction.json").read_text())
        joints[name] = np.array(json.loads((pred / "hand_pose" / f"{IDS[0]}.json").read_text())["joints"])
        assert (record["conventions"], record["recon_center"]) == \
            (("release", "gt-wrist") if name == "own" else ("ours", "predicted"))
    # The same heatmaps decoded at cell centres (ours) and corners (release): depth range / D apart.
    np.testing.assert_allclose(joints["ours"][:, 2] - joints["own"][:, 2], 0.28 / 16, atol=1e-6)
