"""Seed-to-seed spread of the volumetric IoU, and the winding-number vs ray-parity inside test.

The scenes of bench/bench_hoeval.py (a stand-in MANO hand, perturbed for the prediction, and a
marching-cubes object). For each scene the IoU family runs under ``--seeds`` seeds at each
``--points`` count; the table gives, per part and count, the mean IoU, the seed-to-seed
standard deviation relative to the mean (%), over scenes its smallest and largest value, and
how much higher the ``|w| >= 0.5`` IoU is than the parity one (HALO's reference inside test)
on the same samples.

    python bench/bench_iou_noise.py --scenes 6 --seeds 10 --points 20000,100000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hoeval import GRID_FOR_TRIANGLES, scene  # noqa: E402

from hoeval.metrics import select  # noqa: E402
from hoeval.metrics.conventions import for_protocol  # noqa: E402
from hoeval.score import score_sample  # noqa: E402
from hoprep.mano import ManoLayer, load_mano, resolve_mano_root  # noqa: E402


def iou(gt, pred, n_points: int, seed: int, inside: str) -> dict[str, float]:
    """The IoU family under the exact protocol's alignment (the hand's ICP)."""
    conv = for_protocol("exact", iou_points=n_points, seed=seed, iou_inside=inside)
    values, _ = score_sample(f"s{seed}", gt, pred, conv, select(["iou"]))
    return values


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=6, help="scenes (default 6)")
    ap.add_argument("--seeds", type=int, default=10, help="seeds per scene (default 10)")
    ap.add_argument("--points", default="20000,100000",
                    help="comma-separated IoU sample counts (default 20000,100000)")
    args = ap.parse_args(argv)
    layer = ManoLayer(load_mano(resolve_mano_root(None), side="right"), use_pca=True,
                      ncomps=45, flat_hand_mean=True)
    n_grid = GRID_FOR_TRIANGLES[20_000]
    scenes = [scene(layer, k, n_grid, 0) for k in range(args.scenes)]
    print(f"{'part':<5} {'points':>7} {'mean IoU':>9} {'rel. sd %':>10} {'min %':>6} "
          f"{'max %':>6} {'|w|>=0.5 over parity %':>23}")
    for n_points in (int(p) for p in args.points.split(",")):
        rel = {"hand": [], "obj": []}
        means = {"hand": [], "obj": []}
        excess = {"hand": [], "obj": []}
        for gt, pred in scenes:
            wind = [iou(gt, pred, n_points, s, "winding-number") for s in range(args.seeds)]
            par = [iou(gt, pred, n_points, s, "parity") for s in range(args.seeds)]
            for part in rel:
                w = np.array([v[f"iou_{part}"] for v in wind])
                p = np.array([v[f"iou_{part}"] for v in par])
                rel[part].append(100 * w.std(ddof=1) / w.mean())
                means[part].append(w.mean())
                excess[part].append(100 * (w.mean() / p.mean() - 1))
        for part in rel:
            r = np.array(rel[part])
            print(f"{part:<5} {n_points:>7} {np.mean(means[part]):>9.4f} {r.mean():>10.2f} "
                  f"{r.min():>6.2f} {r.max():>6.2f} "
                  f"{np.min(excess[part]):>10.2f} .. {np.max(excess[part]):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
