"""Benchmark of the numpy MANO layer: hands per second by batch size, against a per-hand loop.

The baseline is the straightforward implementation of the same forward pass (one hand at a
time, a Python loop over the joints for Rodrigues and the kinematic chain, skinning as
per-hand matrix products), the way reference MANO/SMPL numpy code is usually written. Both are
checked to agree before timing.

Usage (single-threaded BLAS, so the numbers do not depend on the machine's load)::

    OPENBLAS_NUM_THREADS=1 python bench/bench_mano.py --hands 10000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from hoprep.mano import ManoLayer, load_mano, resolve_mano_root
from hoprep.mano.layer import JOINT_REORDER_21


def _rodrigues_one(w: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(w)
    if theta < 1e-8:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def baseline_hand(model, full_pose: np.ndarray, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One hand: (778, 3) vertices and (21, 3) joints from a (48,) pose and (10,) betas."""
    v_shaped = model.v_template + model.shapedirs @ betas
    joints = model.J_regressor @ v_shaped
    rots = [_rodrigues_one(full_pose[3 * j: 3 * j + 3]) for j in range(16)]
    lrotmin = np.concatenate([(r - np.eye(3)).ravel() for r in rots[1:]])
    v_posed = v_shaped + model.posedirs @ lrotmin
    glob = []
    for j in range(16):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        parent = model.parents[j]
        local[:3, 3] = joints[j] - (joints[parent] if parent >= 0 else 0.0)
        glob.append(local if parent < 0 else glob[parent] @ local)
    skin = np.stack(glob)
    for j in range(16):
        skin[j, :3, 3] -= skin[j, :3, :3] @ joints[j]
    per_vertex = np.tensordot(model.weights, skin, axes=([1], [0]))      # (778, 4, 4)
    homog = np.concatenate([v_posed, np.ones((len(v_posed), 1))], axis=1)
    verts = np.einsum("vij,vj->vi", per_vertex, homog)[:, :3]
    j21 = np.concatenate([np.stack([g[:3, 3] for g in glob]),
                          verts[model.tip_vertex_ids]])[JOINT_REORDER_21]
    return verts, j21


def _best_time(fn, repeats: int) -> float:
    """Best of ``repeats`` wall-clock runs (the machine is shared: the minimum is the cost)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hands", type=int, default=10000, help="hands per timing (default 10000)")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 16, 256, 2048, 10000],
                        help="layer batch sizes (default 1 16 256 2048 10000)")
    parser.add_argument("--baseline-hands", type=int, default=2000,
                        help="hands timed for the per-hand baseline, whose cost per hand does not "
                             "depend on the count (default 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="best of N runs (default 3)")
    parser.add_argument("--mano-root", default=None,
                        help="directory with MANO_RIGHT.pkl (default: the stand-in)")
    args = parser.parse_args()
    model = load_mano(resolve_mano_root(args.mano_root), "right")
    layer = ManoLayer(model, use_pca=False, flat_hand_mean=True)
    rng = np.random.default_rng(0)
    pose = rng.normal(scale=0.5, size=(args.hands, 48))
    betas = rng.normal(size=(args.hands, 10))

    # Same result first (a benchmark of a wrong answer is worthless).
    check = layer(pose[:8], betas[:8])
    for i in range(8):
        v, j = baseline_hand(model, pose[i], betas[i])
        np.testing.assert_allclose(check.vertices[i], v, atol=1e-12)
        np.testing.assert_allclose(check.joints[i], j, atol=1e-12)

    n_base = min(args.baseline_hands, args.hands)

    def run_baseline():
        for i in tqdm(range(n_base), desc="baseline (per-hand loop)", leave=False):
            baseline_hand(model, pose[i], betas[i])

    base_rate = n_base / _best_time(run_baseline, args.repeats)
    rows = [(f"per-hand loop ({n_base} hands)", 1, args.hands / base_rate, base_rate, 1.0)]
    for bs in args.batch_sizes:
        def run_layer(bs=bs):
            for start in tqdm(range(0, args.hands, bs), desc=f"layer batch {bs}", leave=False):
                layer(pose[start: start + bs], betas[start: start + bs])
        seconds = _best_time(run_layer, args.repeats)
        rows.append(("ManoLayer (numpy, batched)", bs, seconds, args.hands / seconds,
                     args.hands / seconds / base_rate))
    print(f"MANO forward pass, {args.hands} hands (48 axis-angle + 10 betas), float64, "
          f"best of {args.repeats}; seconds = time for {args.hands} hands")
    print(f"| {'implementation':<28} | {'batch':>6} | {'seconds':>8} | {'hands/s':>9} "
          f"| {'vs baseline':>11} |")
    print(f"|{'-' * 30}|{'-' * 7}:|{'-' * 9}:|{'-' * 10}:|{'-' * 12}:|")
    for name, bs, seconds, rate, ratio in rows:
        print(f"| {name:<28} | {bs:>6} | {seconds:>8.2f} | {rate:>9.0f} | {ratio:>10.1f}x |")


if __name__ == "__main__":
    main()
