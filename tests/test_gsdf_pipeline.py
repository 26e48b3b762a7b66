"""hogsdf end to end on a small data directory in the real formats.

The directory is built here: an HDF5 sample store (hoprep.store) whose samples are analytic
signed distances (hand = union of balls at the joints, object = a ball), COCO-style
annotations and PNG crops with the wrist drawn as a red dot, so that every transform of the
data module can be checked against closed forms.
"""

import json

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)   # tiny tensors: threads only add contention on a shared machine

from hoprep.errors import HoprepError, InputError  # noqa: E402
from hoprep.store import SampleStoreWriter, split_samples  # noqa: E402
from hogsdf import data as gdata  # noqa: E402
from hogsdf.config import get_config  # noqa: E402
from hogsdf.kinematics import TorchMano  # noqa: E402
from hogsdf.reconstruct import WEIGHTS_DIR  # noqa: E402

S, F_PX, BALL_M, OBJ_R_M = 64, 110.0, 0.012, 0.03
IDS = ["00000001", "00000002", "00000003"]


def hand_sdf_m(x, joints):
    return np.linalg.norm(x[:, None] - joints[None], axis=-1).min(1) - BALL_M


def obj_sdf_m(x, center):
    return np.linalg.norm(x - center, axis=-1) - OBJ_R_M


def _pair(rng, joints, center):
    mid = (joints.mean(0) + center) / 2
    radius = 0.16
    offset, scale = -mid.astype(np.float32), np.array([1 / radius], np.float32)
    meshes = {}
    for name, anchor in (("hand", joints), ("obj", center[None])):
        near = anchor[rng.integers(0, len(anchor), 300)] + rng.normal(0, 0.015, (300, 3))
        x = np.vstack([near, mid + rng.uniform(-radius, radius, (100, 3))])
        hs, os_ = hand_sdf_m(x, joints) * scale, obj_sdf_m(x, center) * scale
        part = np.linalg.norm(x[:, None] - joints[None], axis=-1).argmin(1)
        lab = np.zeros((len(x), 4), np.int32)
        lab[:, 0] = np.where(part == 0, 0, (part - 1) // 4 + 1)
        xn = (x + offset) * scale
        self_, other = (hs, os_) if name == "hand" else (os_, hs)
        labs = (lab, np.zeros_like(lab)) if name == "hand" else (np.zeros_like(lab), lab)
        meshes[name] = split_samples(xn, self_, other, *labs)
    return meshes, offset, scale


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory, mano_root):
    from hoprep.mano import load_mano

    root = tmp_path_factory.mktemp("gsdf_data")
    mano = TorchMano(load_mano(mano_root)).double()
    rng = np.random.default_rng(0)
    pose = torch.from_numpy(rng.normal(0, 0.3, (len(IDS), 48)))
    pose[:, :3] = torch.tensor([np.pi, 0.0, 0.0])          # palm towards the camera, fingers up
    all_joints = mano(pose)["joints"].numpy()
    anns, images = [], []
    (root / "rgb").mkdir()
    with SampleStoreWriter(root / "samples_train.h5") as w:
        for n, id in enumerate(IDS):
            joints = all_joints[n] - all_joints[n, 9] + np.array([0.0, 0.0, 0.5])
            center = joints[9] + np.array([0.0, 0.0, 0.05])
            meshes, offset, scale = _pair(rng, joints, center)
            w.add(id, meshes["hand"], meshes["obj"], offset, scale)
            img = np.full((S, S, 3), 90, np.uint8)
            u, v = joints[0, :2] / joints[0, 2] * F_PX + S / 2
            cv2.circle(img, (int(round(u)), int(round(v))), 2, (0, 0, 255), -1)
            cv2.imwrite(str(root / "rgb" / f"{id}.png"), img)
            images.append({"id": n, "file_name": id, "width": S, "height": S})
            anns.append({"id": n, "image_id": n, "file_name": id, "bbox": [0, 0, S, S],
                         "fx": F_PX, "fy": F_PX, "cx": S / 2, "cy": S / 2,
                         "hand_joints_3d": joints.tolist(), "obj_center_3d": center.tolist(),
                         "sdf_scale": float(scale[0]), "sdf_offset": offset.tolist()})
    (root / "annotations.json").write_text(json.dumps({"images": images, "annotations": anns}))
    return root


def _cfg(**kw):
    base = dict(epochs=2, batch_size=2, num_points=64, decoder_dims=[32, 32], sdf_latent=16,
                backbone_width=8, mesh_resolution=12)
    return get_config("tiny", **{**base, **kw})


def _dataset(data_dir, cfg, augment):
    from hoprep.store import SampleStore

    store = SampleStore(data_dir / "samples_train.h5")
    return gdata.GsdfDataset(data_dir, data_dir / "annotations.json", cfg, store, augment=augment, seed=3)


@pytest.mark.parametrize("rot", [0.0, 40.0])
def test_items_carry_exact_distances_in_the_network_frame(data_dir, rot):
    cfg = _cfg(rot_aug_deg=rot, color_aug=0.0)
    item = _dataset(data_dir, cfg, augment=True)[1]
    s = cfg.recon_scale / 2
    assert item["points"].shape == (64, 3) and item["image"].shape == (3, S, S)
    x_cam = item["points"].double().numpy() / s + item["wrist"].double().numpy()
    joints, center = item["joints"].double().numpy(), item["center"].double().numpy()
    np.testing.assert_allclose(item["hand_sdf"].numpy(), hand_sdf_m(x_cam, joints) * s, atol=2e-5)
    np.testing.assert_allclose(item["obj_sdf"].numpy(), obj_sdf_m(x_cam, center) * s, atol=2e-5)
    # Half hand-branch, half object-branch; within each, half outside and half inside.
    assert (item["hand_sdf"][:16] > 0).all() and (item["hand_sdf"][16:32] <= 0).all()
    assert (item["obj_sdf"][32:48] > 0).all() and (item["obj_sdf"][48:] <= 0).all()
    far = item["hand_sdf"].abs() / s * 0.16 ** -1 > cfg.clamp_dist     # normalised-unit cut-off
    assert (item["labels"][far] == -1).all() and (item["labels"][~far] >= 0).all()
    # The red wrist dot is where the (rotated) wrist projects with the crop intrinsics.
    uv = item["k"].double().numpy() @ item["wrist"].double().numpy()
    red = (item["image"][0] - item["image"][2]).clamp_min(0).numpy()
    vy, vx = np.indices(red.shape)
    centroid = np.array([(vx * red).sum(), (vy * red).sum()]) / red.sum()
    np.testing.assert_allclose(centroid, uv[:2] / uv[2], atol=0.8)


def test_rotation_about_principal_point_matches_3d_rotation():
    k = np.array([[100.0, 0, 20], [0, 100.0, 30], [0, 0, 1]])
    pts = np.array([[0.05, -0.02, 0.5], [-0.03, 0.04, 0.6]])
    r = gdata.rot_z(25.0)
    proj = lambda p: (p @ k.T)[:, :2] / (p @ k.T)[:, 2:]  # noqa: E731
    a = gdata.rotate_about(k, 25.0)
    np.testing.assert_allclose(proj(pts @ r.T), proj(pts) @ a[:, :2].T + a[:, 2], atol=1e-9)


def test_clips_group_dexycb_videos():
    ids = ["1_20200709_141841_932122060861_10", "1_20200709_141841_932122060861_0",
           "1_20200709_141841_932122060861_5", "2_20200813_143449_836212060125_0"]
    clips = gdata.neighbours(ids, 3)
    assert clips[ids[2]] == [ids[1], ids[2], ids[0]]
    assert clips[ids[1]] == [ids[1], ids[1], ids[2]]
    assert clips[ids[3]] == [ids[3]] * 3


def test_bad_annotation_file_names_the_file(tmp_path):
    p = tmp_path / "annotations.json"
    p.write_text(json.dumps({"annotations": [{"id": 0, "file_name": "a"}]}))
    with pytest.raises(InputError, match="annotations.json"):
        gdata.load_annotations(p)


@pytest.mark.parametrize("sharing", ["single", "symmetric", "asymmetric"])
def test_training_reduces_the_loss_on_a_fixed_batch(data_dir, mano_root, sharing):
    from hoprep.mano import load_mano
    from hogsdf.losses import gsdf_loss
    from hogsdf.model import GSDFNet

    torch.manual_seed(0)
    # SDF terms only: the joint terms would dominate 20 steps.
    cfg = _cfg(sharing=sharing, color_aug=0.0, w_ordinal=0.0, w_joints=0.0, w_center=0.0, w_cls=0.0)
    ds = _dataset(data_dir, cfg, augment=False)
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    net = GSDFNet(cfg, TorchMano(load_mano(mano_root)))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first = None
    for _ in range(20):
        loss, terms = gsdf_loss(net(batch), batch, cfg)
        first = first or terms
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert terms["hand_sdf"] + terms["obj_sdf"] < 0.7 * (first["hand_sdf"] + first["obj_sdf"])


def test_surface_of_an_analytic_sphere():
    from hogsdf.reconstruct import grid_points, surface

    res, rs = 40, 6.5
    g = grid_points(res)
    vol = (np.linalg.norm(g, axis=1) - 0.5).reshape(res, res, res)        # network units
    origin = np.array([0.1, -0.05, 0.5])
    mesh = surface(vol, origin, rs)
    r_m = np.linalg.norm(mesh.vertices - origin, axis=1)
    np.testing.assert_allclose(r_m, 0.5 * 2 / rs, atol=2e-3)
    assert mesh.volume > 0                                      # outward normals
    assert surface(np.ones((8, 8, 8)), origin, rs) is None


def test_train_resume_predict_through_the_cli(data_dir, mano_root, tmp_path):
    from cli.hoeval_main import main

    run = tmp_path / "run"
    common = ["--data", str(data_dir), "--out", str(run), "--mano-root", str(mano_root)]
    assert main(["gsdf", "train", *common, "--epochs", "2", "--batch-size", "2", "--max-steps", "2",
                 "--pose-warmup", "0.5"]) == 0
    steps = [json.loads(ln)["step"] for ln in (run / "log.jsonl").read_text().splitlines()]
    assert steps == [1, 2] and (run / "checkpoints" / "last.pt").is_file()
    assert main(["gsdf", "train", *common]) == 1                        # refuses to overwrite
    assert main(["gsdf", "train", *common, "--resume"]) == 0            # epoch 2 of 2
    lines = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
    assert [ln["step"] for ln in lines] == [1, 2, 3, 4] and lines[-1]["epoch"] == 1
    # epoch 0 is the pose warm-up (joint and centre terms only), epoch 1 has every term
    assert {"joints", "center", "ordinal", "total"} <= set(lines[0]) and "hand_sdf" not in lines[0]
    assert {"hand_sdf", "obj_sdf", "cls", "joints", "center", "ordinal", "total"} <= set(lines[-1])
    pred = tmp_path / "pred"
    assert main(["gsdf", "predict", "--weights", str(run / "model.pt"), "--data", str(data_dir),
                 "--out", str(pred), "--resolution", "10", "--mano-root", str(mano_root)]) == 0
    # Four steps do not make a surface yet (test_predict_through_the_cli_reconstructs_every_pair
    # checks the meshes); the poses are written for every pair all the same.
    for id in IDS:
        joints = np.array(json.loads((pred / "hand_pose" / f"{id}.json").read_text())["joints"])
        assert joints.shape == (21, 3) and np.isfinite(joints).all()
        assert len(json.loads((pred / "obj_pose" / f"{id}.json").read_text())["center"]) == 3


@pytest.mark.skipif(not (WEIGHTS_DIR / "tiny.pt").is_file(), reason="no bundled weights in this checkout")
def test_predict_through_the_cli_reconstructs_every_pair(data_dir, mano_root, tmp_path):
    """The bundled model gives both surfaces of every pair, as closed meshes in the camera frame."""
    import trimesh

    from cli.hoeval_main import main

    pred = tmp_path / "pred"
    assert main(["gsdf", "predict", "--weights", "bundled", "--data", str(data_dir), "--out", str(pred),
                 "--resolution", "16", "--mano-root", str(mano_root)]) == 0
    assert json.loads((pred / "failures.json").read_text()) == {}
    for id in IDS:
        joints = np.array(json.loads((pred / "hand_pose" / f"{id}.json").read_text())["joints"])
        for part in ("hand", "obj"):
            mesh = trimesh.load(pred / "sdf_mesh" / f"{id}_{part}.ply", process=False)
            assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all()
            # inside the reconstruction cube: [-1, 1]^3 in the network frame, (x - wrist) * 6.5 / 2
            assert np.abs(mesh.vertices - joints[0]).max() <= 2 / 6.5 + 1e-6


def test_weights_resolution(tmp_path):
    from hogsdf.reconstruct import resolve_weights

    with pytest.raises(InputError, match="not found"):
        resolve_weights(tmp_path / "missing.pt")
    try:
        p = resolve_weights("bundled")
    except HoprepError as exc:
        assert "bundled" in str(exc)
    else:
        assert p.stat().st_size < 20 * 2 ** 20


def test_precropped_dexycb_image_uses_the_crop_camera(tmp_path):
    from hoprep import crop

    k_full = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    bbox = np.array([250.0, 150.0, 160.0, 160.0])
    k_crop = crop.crop_intrinsics(k_full, bbox)                     # 256 x 256 crop camera
    point = np.array([0.02, -0.01, 0.6])
    uv = crop.project(k_crop, point[None])[0]
    img = np.zeros((256, 256, 3), np.uint8)
    cv2.circle(img, (int(round(uv[0])), int(round(uv[1]))), 4, (0, 0, 255), -1)
    path = tmp_path / "x.jpg"
    cv2.imwrite(str(path), img)
    ann = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "bbox": bbox.tolist(), "image_size": [480, 640],
           "crop_size": [256, 256], "crop_intrinsics": k_crop.tolist()}
    image, k = gdata.load_crop(path, ann, 64)
    np.testing.assert_allclose(k[:2], k_crop[:2] / 4, atol=1e-9)      # 256 -> 64 px
    red = np.clip(image[0] - image[2], 0, None)
    vy, vx = np.indices(red.shape)
    centroid = np.array([(vx * red).sum(), (vy * red).sum()]) / red.sum()
    np.testing.assert_allclose(centroid, crop.project(k, point[None])[0], atol=0.6)
    ann["crop_size"], ann["image_size"] = [128, 128], [480, 640]
    with pytest.raises(InputError, match="neither"):
        gdata.load_crop(path, ann, 64)


def test_sample_cache_gives_the_same_items(data_dir):
    from hoprep.store import SampleStore

    cfg = _cfg(color_aug=0.0)
    store = SampleStore(data_dir / "samples_train.h5")
    plain = gdata.GsdfDataset(data_dir, data_dir / "annotations.json", cfg, store, seed=3)
    cached = gdata.GsdfDataset(data_dir, data_dir / "annotations.json", cfg, store, seed=3, cache=True)
    plain.epoch = cached.epoch = 1
    a, b, c = plain[2], cached[2], cached[2]    # the second cached read is served from memory
    assert len(cached._cache) == 1
    for key in ("points", "hand_sdf", "obj_sdf", "labels"):
        assert torch.equal(a[key], b[key]) and torch.equal(b[key], c[key])


def test_bundled_weights_load_and_reconstruct(data_dir, mano_root):
    from hogsdf.reconstruct import WEIGHTS_DIR, load_model, reconstruct_one

    if not (WEIGHTS_DIR / "tiny.pt").is_file():
        pytest.skip("no bundled weights in this checkout")
    model = load_model("bundled", mano_root=mano_root)          # checksum and MANO hash verified
    assert model.cfg.name == "tiny"
    ds = gdata.GsdfDataset(data_dir, data_dir / "annotations.json", model.cfg)
    pred = reconstruct_one(model, ds[0], 12)
    assert pred["joints"].shape == (21, 3) and np.isfinite(pred["joints"]).all()


def test_video_variant_attends_to_neighbour_frames(mano_root):
    from hoprep.mano import load_mano
    from hogsdf.model import GSDFNet

    torch.manual_seed(0)
    cfg = _cfg(num_frames=3, transformer_layers=1, transformer_heads=2)
    net = GSDFNet(cfg, TorchMano(load_mano(mano_root))).eval()
    k = torch.tensor([[[F_PX, 0, S / 2], [0, F_PX, S / 2], [0, 0, 1]]])
    clip = torch.rand(1, 3, 3, S, S)
    root, wrist, pts = torch.tensor([0.5]), torch.tensor([[0.0, 0.0, 0.5]]), torch.rand(1, 16, 3) - 0.5
    with torch.no_grad():
        a = net.encode(clip, k, root)
        other = clip.clone()
        other[:, 0] = torch.rand(1, 3, S, S)                 # change the previous frame only
        b = net.encode(other, k, root)
        sa, sb = net.decode(a, wrist, pts), net.decode(b, wrist, pts)
    assert torch.equal(a["joints"], b["joints"])             # the pose comes from the middle frame
    assert not torch.allclose(sa["hand_sdf"], sb["hand_sdf"])  # the SDF features see the clip


def test_cli_selects_the_ablation_variants(data_dir, mano_root, tmp_path):
    """--hand-feature / --obj-feature / --visual-features reach the saved configuration."""
    import torch

    from cli.hoeval_main import main

    run = tmp_path / "abl"
    assert main(["gsdf", "train", "--data", str(data_dir), "--out", str(run), "--mano-root", str(mano_root),
                 "--epochs", "1", "--batch-size", "2", "--max-steps", "1", "--hand-feature", "wrist",
                 "--obj-feature", "center", "--visual-features", "global"]) == 0
    cfg = torch.load(run / "model.pt", map_location="cpu", weights_only=False)["config"]
    assert (cfg["hand_feature"], cfg["obj_feature"], cfg["local_features"]) == ("wrist", "center", False)


def _state(path):
    return torch.load(path, map_location="cpu", weights_only=False)["model"]


def test_two_stages_pose_then_sdf_with_the_pose_network_frozen(data_dir, mano_root, tmp_path):
    from hogsdf import train as T

    cfg = _cfg(sharing="symmetric", epochs=1)
    pose = T.train(data_dir, cfg, tmp_path / "pose", stage="pose", mano_root=mano_root, max_steps=2,
                   progress=False)
    lines = [json.loads(ln) for ln in (tmp_path / "pose" / "log.jsonl").read_text().splitlines()]
    assert {"joints", "ordinal", "total"} == set(lines[0]) - {"epoch", "step", "lr"}
    p0 = _state(pose)
    torch.manual_seed(cfg.seed)
    init = T.build_model(cfg, mano_root).state_dict()
    conv0 = {n: f"{n}_backbone.stages.0.0.0.weight" for n in ("pose", "shape")}
    assert not torch.equal(p0[conv0["pose"]], init[conv0["pose"]])          # trained
    assert torch.equal(p0[conv0["shape"]], init[conv0["shape"]])            # not part of the stage

    # One SDF-stage step by hand: the frozen part gets no gradient, the rest does.
    model = T.build_model(cfg, mano_root)
    T.load_pose_weights(model, pose)
    T.stage_trainable(model, "sdf")
    model.train()
    batch = torch.utils.data.default_collate([_dataset(data_dir, cfg, False)[i] for i in range(2)])
    loss, terms = T.gsdf_loss(model(batch), batch, cfg, stage="sdf")
    loss.backward()
    assert "joints" not in terms and {"hand_sdf", "obj_sdf", "center"} <= set(terms)
    for name, part in model.pose_parts().items():
        assert not part.training and all(p.grad is None and not p.requires_grad for p in part.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.shape_backbone.parameters())

    # The whole stage through the CLI: the pose network (weights and batch-norm statistics) does not change.
    from cli.hogsdf_main import main

    run = tmp_path / "sdf"
    assert main(["train", "--data", str(data_dir), "--out", str(run), "--mano-root", str(mano_root),
                 "--stage", "sdf", "--max-steps", "2", "--epochs", "1", "--batch-size", "2",
                 "--no-progress"]) == 1                                   # needs --pose-weights
    s = T.train(data_dir, cfg, run, stage="sdf", pose_weights=pose, mano_root=mano_root, max_steps=2,
                progress=False)
    s1 = _state(s)
    pose_keys = [k for k in p0 if k.startswith(("pose_backbone.", "hand_head."))]
    assert pose_keys and all(torch.equal(s1[k], p0[k]) for k in pose_keys)
    assert not torch.equal(s1[conv0["shape"]], p0[conv0["shape"]])


def _ddp_worker(rank, world, port, data_dir, mano_root, out, cfg_kw):
    import os

    from hogsdf.train import train

    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    try:
        train(data_dir, _cfg(**cfg_kw), out, mano_root=mano_root, max_steps=1, progress=False)
    finally:
        torch.distributed.destroy_process_group()


def test_two_processes_step_like_one_with_the_whole_batch(data_dir, mano_root, tmp_path):
    """2 gloo processes x 1 pair per step == 1 process x 2 pairs (DDP, synchronised batch norm)."""
    import socket

    import torch.multiprocessing as mp

    from hogsdf.train import build_model, train

    kw = dict(num_classes=0, epochs=1, color_aug=0.0)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, data_dir, mano_root, tmp_path / "ddp", {**kw, "batch_size": 1}),
             nprocs=2, join=True)
    one = train(data_dir, _cfg(**kw, batch_size=2), tmp_path / "one", mano_root=mano_root, max_steps=1,
                progress=False)
    a, b = _state(tmp_path / "ddp" / "model.pt"), _state(one)
    torch.manual_seed(0)
    init = build_model(_cfg(**kw), mano_root).state_dict()
    assert a.keys() == b.keys()
    for k in a:
        if a[k].is_floating_point():
            torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)
    # The step moved the weights and the batch-norm statistics (so the comparison means something).
    assert not torch.equal(a["shape_backbone.stages.0.0.0.weight"], init["shape_backbone.stages.0.0.0.weight"])
    assert not torch.equal(a["shape_backbone.stages.0.0.1.running_mean"],
                           init["shape_backbone.stages.0.0.1.running_mean"])


def _ddp_pose_worker(rank, world, port, data_dir, mano_root, out):
    import os

    from hogsdf.train import train

    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    try:
        train(data_dir, _cfg(num_classes=0, epochs=1, batch_size=1), out, stage="pose",
              mano_root=mano_root, progress=False)
    finally:
        torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_two_processes_agree_on_the_steps_when_a_pair_cannot_be_read(data_dir, mano_root, tmp_path):
    """One image missing: the process dealt it has one batch fewer; every process still takes
    the same steps (no wait in a collective forever), and failures.json names the pair."""
    import shutil
    import socket
    import time

    import torch.multiprocessing as mp

    data = tmp_path / "data"
    shutil.copytree(data_dir, data)
    (data / "rgb" / f"{IDS[1]}.png").unlink()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    ctx = mp.start_processes(_ddp_pose_worker, args=(2, port, data, mano_root, tmp_path / "run"),
                             nprocs=2, join=False, start_method="spawn")
    deadline = time.monotonic() + 120
    try:
        while not ctx.join(timeout=1):
            assert time.monotonic() < deadline, "the two processes did not finish: a collective hangs"
    finally:
        for p in ctx.processes:
            if p.is_alive():
                p.kill()
    failures = json.loads((tmp_path / "run" / "failures.json").read_text())
    assert list(failures) == [IDS[1]] and "rgb" in failures[IDS[1]]
    steps = [json.loads(ln)["step"] for ln in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert steps == list(range(1, len(steps) + 1)) and 1 <= len(steps) <= 2
    assert (tmp_path / "run" / "model.pt").is_file()
