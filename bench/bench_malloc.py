"""Benchmark: ``hoeval score`` with and without glibc's malloc keeping freed memory.

The question is whether a pool worker gains from glibc keeping the arrays it frees (each
sample allocates and frees arrays of megabytes; by default glibc maps each large one afresh
and returns it on free, so every sample pays the page faults of zeroed pages again). The
"keep" setting: mmap threshold 32 MiB,
trim threshold 1 GiB, top pad 64 MiB, here through glibc's environment variables, which the
spawned workers read at start-up.

The scenes are bench/bench_hoeval.py's throughput scenes (a MANO hand and a marching-cubes
object of ~20k or ~100k triangles, alternating), written once; then the same files are scored
with 2 workers, the two settings alternating ``--repeat`` times. Per sample: the mean time in
a worker (loading included) and its CPU time, from the run summary.

    python bench/bench_malloc.py --samples 24 --repeat 6
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hoeval import GRID_FOR_TRIANGLES, scene, write_layout  # noqa: E402

from hoeval.metrics.conventions import for_protocol  # noqa: E402
from hoeval.score import score  # noqa: E402
from hoprep.mano import ManoLayer, load_mano, resolve_mano_root  # noqa: E402

KEEP = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(1 << 30),
        "MALLOC_TOP_PAD_": str(64 << 20)}


@contextlib.contextmanager
def malloc_keeps(keep: bool):
    """Set (``keep``) or clear the three glibc variables for the processes started inside."""
    saved = {k: os.environ.pop(k, None) for k in KEEP}
    if keep:
        os.environ.update(KEEP)
    try:
        yield
    finally:
        for k, v in saved.items():
            os.environ.pop(k, None)
            if v is not None:
                os.environ[k] = v


def timed_score(pred_dir: Path, gt_dir: Path, out: Path, conv, workers: int, keep: bool):
    """Score once with the setting given; per-sample worker seconds, CPU seconds and the wall."""
    with malloc_keeps(keep):
        t0 = time.perf_counter()
        res = score(pred_dir, gt_dir, out, conv, workers=workers, progress=False)
        wall = time.perf_counter() - t0
    stages = res.summary["stage_s"]
    return stages["total"]["mean"], stages["cpu"]["mean"], wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=24, help="scenes scored per run (default 24)")
    ap.add_argument("--repeat", type=int, default=6, help="runs of each setting (default 6)")
    ap.add_argument("--workers", type=int, default=2, help="score processes (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    args = ap.parse_args(argv)
    conv = for_protocol("exact", n_points=30_000, seed=args.seed)
    layer = ManoLayer(load_mano(resolve_mano_root(None), side="right"), use_pca=True,
                      ncomps=45, flat_hand_mean=True)
    grids = list(GRID_FOR_TRIANGLES.values())
    scenes = [scene(layer, 1000 + k, grids[k % len(grids)], args.seed) for k in range(args.samples)]
    rows = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        gt_dir, pred_dir = write_layout(Path(tmp), scenes)
        timed_score(pred_dir, gt_dir, Path(tmp) / "warm", conv, args.workers, False)  # caches
        for r in range(args.repeat):
            for keep in ((False, True) if r % 2 == 0 else (True, False)):
                rows[keep].append(timed_score(pred_dir, gt_dir, Path(tmp) / f"e{r}{keep}", conv,
                                              args.workers, keep))
    print(f"{args.samples} samples, {args.workers} workers, {args.repeat} runs of each setting, "
          "alternating (median over runs; ms per sample)")
    print(f"{'malloc':<28} {'in a worker':>11} {'worker CPU':>10} {'run wall':>9}")
    med = {k: np.median(np.array(v), axis=0) for k, v in rows.items()}
    for keep, name in ((False, "glibc default (toolkit)"), (True, "keep freed memory")):
        m = med[keep]
        print(f"{name:<28} {1e3 * m[0]:>11.1f} {1e3 * m[1]:>10.1f} {1e3 * m[2] / args.samples:>9.1f}")
    ratio = med[False] / med[True]
    print(f"{'default / keep':<28} {ratio[0]:>10.3f}x {ratio[1]:>9.3f}x {ratio[2]:>8.3f}x")
    pairs = [a[0] / b[0] for a, b in zip(rows[False], rows[True])]
    print("per-run ratios, time in a worker: " + ", ".join(f"{p:.3f}" for p in pairs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
