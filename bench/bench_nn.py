"""Benchmark of the exact nearest-neighbour queries of ``hoeval score``, by backend.

On the scenes of bench/bench_hoeval.py (MANO-topology hands, a marching-cubes object of about
20k triangles, 30,000 surface samples per mesh), every backend runs the same
scale-translation ICP on the hand (both-way matches each iteration, the closed-form fit of
:mod:`hoeval.metrics.align`) and then the object's both-way match at the hand's transform:

- ``block tree, warm``: the toolkit (:class:`hoprep.geometry.nn.PointTree`): queries answered
  a leaf at a time, each ICP iteration starting from the previous iteration's matches;
- ``block tree, cold``: the same tree without the warm start;
- ``pykdtree``: pykdtree's KDTree (leaf size 16, one OpenMP thread), the
  fastest library measured (skipped when pykdtree is not installed: ``pip install -e ".[bench]"``);
  every backend gets the points in a k-d tree's spatial order;
- ``cKDTree``: scipy's cKDTree with ``workers=1``, the straightforward baseline.

The table gives the milliseconds per sample (tree builds; queries), the ratio of each
backend's total to the toolkit's, and checks that all backends found the same iterations and
the same nearest distances.

    python bench/bench_nn.py --samples 3
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hoeval import scene  # noqa: E402

from hoeval.metrics import Conventions  # noqa: E402
from hoeval.metrics.align import fit_scale_translation, initial_scale_translation  # noqa: E402
from hoeval.metrics.sample import SampleContext  # noqa: E402
from hoprep.geometry import _kdtree  # noqa: E402  (the kernel benchmarked)
from hoprep.geometry.nn import PointTree, one_thread  # noqa: E402
from hoprep.mano import ManoLayer, load_mano, resolve_mano_root  # noqa: E402

try:
    from pykdtree.kdtree import KDTree
except ImportError:  # optional: the bench extra
    KDTree = None


class Toolkit:
    """The toolkit's trees; ``warm`` passes the previous matches as a warm start."""

    def __init__(self, src, dst, warm):
        self.src, self.dst, self.warm = PointTree(src), PointTree(dst), warm

    def match(self, scale, shift, prev):
        """(sq src->dst, idx), (sq dst->src, idx) with src mapped by scale * p + shift."""
        init_sd, init_ds = prev if (self.warm and prev is not None) else (None, None)
        return (self.dst.query_moved(self.src, scale, shift, init=init_sd),
                self.src.query(self.dst, scale, shift, init=init_ds))


class Classic:
    """A classic single-query k-d tree on each set (pykdtree or cKDTree)."""

    def __init__(self, src, dst, kind):
        self.src_pts, self.dst_pts, self.kind = src, dst, kind
        make = (lambda p: KDTree(p, leafsize=16)) if kind == "pykdtree" else cKDTree
        self.src_tree, self.dst_tree = make(src), make(dst)

    def _query(self, tree, q):
        if self.kind == "pykdtree":
            return tree.query(q, k=1)[1].astype(np.int64)
        return tree.query(q, k=1, workers=1)[1]

    def match(self, scale, shift, prev):
        moved = self.src_pts * scale + shift
        i_sd = self._query(self.dst_tree, moved)
        i_ds = self._query(self.src_tree, np.ascontiguousarray((self.dst_pts - shift) / scale))
        d_sd = self.dst_pts[i_sd] - moved
        d_ds = (self.src_pts[i_ds] * scale + shift) - self.dst_pts
        return ((np.einsum("ij,ij->i", d_sd, d_sd), i_sd),
                (np.einsum("ij,ij->i", d_ds, d_ds), i_ds))


def run(backend, hand_src, hand_dst, obj_src, obj_dst, max_iter, tol) -> dict:
    """The ICP on the hand and the object's match with ``backend``; times and results."""
    t0 = time.perf_counter()
    hand = backend(hand_src, hand_dst)
    obj = backend(obj_src, obj_dst)
    build = time.perf_counter() - t0
    scale, shift = initial_scale_translation(hand_src, hand_dst)
    prev, best, last, query_s, n = None, (np.inf, scale, shift), np.inf, 0.0, len(hand_src)
    for it in range(1, max_iter + 1):
        t0 = time.perf_counter()
        (sq_sd, i_sd), (sq_ds, i_ds) = hand.match(scale, shift, prev)
        query_s += time.perf_counter() - t0
        prev = (i_sd, i_ds)
        rms = float(np.sqrt((sq_sd.sum() + sq_ds.sum()) / (n + len(hand_dst))))
        if rms < best[0]:
            best = (rms, scale, shift)
        if last - rms < tol:
            break
        last = rms
        p = np.concatenate([hand_src, hand_src[i_ds]])
        q = np.concatenate([hand_dst[i_sd], hand_dst])
        scale, shift = fit_scale_translation(p, q)
    t0 = time.perf_counter()
    (sq_o1, _), (sq_o2, _) = obj.match(best[1], best[2], None)
    query_s += time.perf_counter() - t0
    return {"build": build, "query": query_s, "iterations": it, "rms": best[0],
            "obj": np.r_[sq_o1, sq_o2]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3, help="scenes (default 3)")
    ap.add_argument("--points", type=int, default=30_000, help="surface samples (default 30000)")
    ap.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    args = ap.parse_args(argv)
    conv = Conventions(n_points=args.points, seed=args.seed, protocol="exact")
    layer = ManoLayer(load_mano(resolve_mano_root(None), side="right"), use_pca=True,
                      ncomps=45, flat_hand_mean=True)
    backends = {"block tree, warm": lambda s, d: Toolkit(s, d, True),
                "block tree, cold": lambda s, d: Toolkit(s, d, False)}
    if KDTree is not None:
        backends["pykdtree"] = lambda s, d: Classic(s, d, "pykdtree")
    backends["cKDTree"] = lambda s, d: Classic(s, d, "ckdtree")
    sums = {name: np.zeros(2) for name in backends}
    same, iterations = True, []
    run(backends["block tree, warm"], *([np.random.default_rng(0).random((64, 3))] * 4), 5, 1e-5)
    for k in range(args.samples):
        ctx = SampleContext(f"nn{k}", *scene(layer, k, 70, args.seed), conv)
        # Every backend gets the points in a k-d tree's spatial order: what helps a
        # single-query tree most (1.5-2x over the sampler's random order; the toolkit's
        # own tree reorders its points anyway).
        sets = [pts[_kdtree.build(pts, 16)[1]] for pts in (
            ctx.surface(who, part).points for part in ("hand", "obj") for who in ("pred", "gt"))]
        results = {}
        with one_thread():
            for name, make in backends.items():
                results[name] = run(make, *sets, conv.icp_max_iter, conv.icp_tol_m)
                sums[name] += [results[name]["build"], results[name]["query"]]
        ref = results["cKDTree"]
        iterations.append(ref["iterations"])
        for res in results.values():
            same &= bool(res["iterations"] == ref["iterations"]
                         and np.isclose(res["rms"], ref["rms"], rtol=1e-12, atol=0)
                         and np.allclose(res["obj"], ref["obj"], rtol=1e-12, atol=0))
    ours = sums["block tree, warm"].sum()
    print(f"{args.samples} scenes, {args.points} points per surface, ICP iterations "
          f"{iterations}; ms per sample")
    print(f"{'backend':<18} {'build':>7} {'queries':>8} {'total':>7} {'total / toolkit':>16}")
    for name, (build, query) in sums.items():
        b, q = 1e3 * build / args.samples, 1e3 * query / args.samples
        print(f"{name:<18} {b:>7.1f} {q:>8.1f} {b + q:>7.1f} {(build + query) / ours:>15.2f}x")
    print("same iterations, RMS and object distances (to 1e-12) in every backend:", same)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
