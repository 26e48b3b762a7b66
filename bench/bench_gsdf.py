"""Benchmark of the bundled gSDF model on CPU: kinematics, training steps, reconstruction.

Side by side in one run:

- forward kinematics: ``hogsdf.kinematics.TorchMano`` (torch, batched) against the
  baseline ``hoprep.mano.ManoLayer`` (numpy), same poses; the largest joint difference is
  printed so that the two are seen to agree;
- inverse kinematics (21 joints -> 48 pose values) per batch;
- one optimiser step per configuration (tiny / small / paper) on random tensors of the
  configuration's sizes, and the extrapolated epoch time for 1,000 pairs;
- reconstruction of one sample (both SDF grids + marching cubes) at the tiny config's
  resolution and at the paper's 128^3.

    python bench/bench_gsdf.py --threads 1
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from hoprep.mano import ManoLayer, load_mano, resolve_mano_root
from hogsdf.config import get_config
from hogsdf.kinematics import TorchMano, inverse_kinematics
from hogsdf.losses import gsdf_loss
from hogsdf.model import GSDFNet
from hogsdf.reconstruct import reconstruct_one


def _timed(fn, repeat: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t) / repeat


def _batch(cfg, mano, b):
    s, n = cfg.image_size, cfg.num_points
    k = torch.tensor([[2.0 * s, 0, s / 2], [0, 2.0 * s, s / 2], [0, 0, 1]]).expand(b, 3, 3)
    joints = mano(torch.randn(b, 48) * 0.3)["joints"] + torch.tensor([0, 0, 0.5])
    return dict(image=torch.rand(b, 3, s, s), k=k, root_depth=joints[:, 0, 2], wrist=joints[:, 0],
                joints=joints, center=joints[:, 9] + 0.03, points=torch.randn(b, n, 3) * 0.3,
                hand_sdf=torch.randn(b, n) * 0.05, obj_sdf=torch.randn(b, n) * 0.05,
                labels=torch.randint(-1, 6, (b, n)))


def bench_kinematics(model, batch: int):
    pose = np.random.default_rng(0).normal(0, 0.4, (batch, 48))
    layer, tm = ManoLayer(model, use_pca=False, flat_hand_mean=True), TorchMano(model).double()
    pt = torch.from_numpy(pose)
    with torch.no_grad():
        t_np = _timed(lambda: layer(pose), 5)
        t_th = _timed(lambda: tm(pt), 5)
        joints = tm(pt)["joints"]
        t_ik = _timed(lambda: inverse_kinematics(tm, joints), 5)
        diff = np.abs(tm(pt)["joints"].numpy() - layer(pose).joints).max()
    print(f"\n## kinematics, batch {batch} (ms per batch)")
    print("| step | baseline numpy ManoLayer | torch TorchMano | ratio |")
    print("|---|---|---|---|")
    print(f"| forward (verts + joints) | {t_np * 1e3:.1f} | {t_th * 1e3:.1f} | {t_np / t_th:.2f}x |")
    print(f"| inverse kinematics | - | {t_ik * 1e3:.1f} | - |")
    print(f"max joint difference: {diff:.2e} m")


def bench_training(mano, names):
    print("\n## one training step (CPU)")
    print("| config | params (M) | batch | points | step (s) | epoch of 1,000 pairs (min) |")
    print("|---|---|---|---|---|---|")
    for name in names:
        cfg = get_config(name)
        torch.manual_seed(0)
        net = GSDFNet(cfg, mano)
        opt = torch.optim.Adam(net.parameters(), cfg.lr)
        b = min(cfg.batch_size, 8)
        batch = _batch(cfg, mano, b)

        def step():
            loss, _ = gsdf_loss(net(batch), batch, cfg)
            opt.zero_grad()
            loss.backward()
            opt.step()

        t = _timed(step, 2 if name == "paper" else 4)
        params = sum(p.numel() for p in net.parameters()) / 1e6
        print(f"| {name} | {params:.2f} | {b} | {cfg.num_points} | {t:.2f} | {t * 1000 / b / 60:.1f} |")


def bench_reconstruction(mano):
    print("\n## reconstruction of one sample (tiny config)")
    print("| grid | time (s) |")
    print("|---|---|")
    cfg = get_config("tiny")
    net = GSDFNet(cfg, mano).eval()
    item = {k: v[0] for k, v in _batch(cfg, mano, 1).items()}
    for res in (cfg.mesh_resolution, 128):
        t = _timed(lambda: reconstruct_one(net, item, res), 1)
        print(f"| {res}^3 | {t:.2f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    ap.add_argument("--configs", default="tiny,small,paper", help="configs to time (default: all three)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = load_mano(resolve_mano_root(None))
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    bench_kinematics(model, 64)
    mano = TorchMano(model)
    bench_training(mano, args.configs.split(","))
    bench_reconstruction(mano)


if __name__ == "__main__":
    main()
