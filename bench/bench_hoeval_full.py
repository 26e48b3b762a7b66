"""Benchmark of a whole ``hoeval score`` run over as many samples as the ObMan test set.

The throughput run of bench/bench_hoeval.py extrapolates from a few hundred samples; this one
times the real command over 6,285 samples (the size of the ObMan test set), start to end:
reading the GT index, the worker pool, every metric of every sample, the bootstrap summary
and the CSV. The scenes are those of bench/bench_hoeval.py (a MANO-topology hand and a
marching-cubes object of ~20k or ~100k triangles, alternating; the prediction a perturbed
copy). ``--distinct`` of them are generated and written once; the 6,285 sample ids then
point at them in turn through hard links (the GT annotations are repeated under each id), so
the disk holds only the distinct files while every sample is read and scored in full.

    python bench/bench_hoeval_full.py --distinct 100 --samples 6285 --workers 2

It prints the size of the task the worker pool receives (the GT index of every sample: it
goes to each worker once), then the wall time of ``hoeval score PRED --gt GT --workers N``
(a subprocess, as a user runs it) and the per-sample rate.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hoeval import GRID_FOR_TRIANGLES, scene, write_gt_index, write_layout  # noqa: E402

from hoeval.io import read_gt_index  # noqa: E402
from hoeval.metrics import select  # noqa: E402
from hoeval.metrics.conventions import PROTOCOLS, for_protocol  # noqa: E402
from hoeval.score import ScoreTask  # noqa: E402
from hoprep.mano import ManoLayer, load_mano, resolve_mano_root  # noqa: E402


def link_layout(src_gt: Path, src_pred: Path, root: Path, n: int) -> tuple[Path, Path]:
    """A GT export and prediction directory of ``n`` ids, each a hard link to a written one."""
    anns = json.loads((src_gt / "annotations.json").read_text())["annotations"]
    src_ids = [a["file_name"] for a in anns]
    gt_dir, pred_dir = root / "gt", root / "pred"
    files = [(src_gt / "mesh_hand", gt_dir / "mesh_hand", ".obj"),
             (src_gt / "mesh_obj", gt_dir / "mesh_obj", ".obj"),
             (src_pred / "hand_pose", pred_dir / "hand_pose", ".json"),
             (src_pred / "obj_pose", pred_dir / "obj_pose", ".json")]
    for _, dst, _ in files + [(None, pred_dir / "sdf_mesh", None)]:
        dst.mkdir(parents=True, exist_ok=True)
    out_anns, ids = [], []
    for k in range(n):
        i, s = f"{k:08d}", src_ids[k % len(src_ids)]
        ids.append(i)
        for src, dst, suffix in files:
            os.link(src / f"{s}{suffix}", dst / f"{i}{suffix}")
        for part in ("hand", "obj"):
            os.link(src_pred / "sdf_mesh" / f"{s}_{part}.ply",
                    pred_dir / "sdf_mesh" / f"{i}_{part}.ply")
        out_anns.append({**anns[k % len(anns)], "id": k, "file_name": i})
    write_gt_index(gt_dir, out_anns, ids)
    return gt_dir, pred_dir


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--distinct", type=int, default=100,
                    help="scenes generated and written (default 100)")
    ap.add_argument("--samples", type=int, default=6285, help="sample ids scored (default 6285)")
    ap.add_argument("--workers", type=int, default=2, help="hoeval score --workers (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    ap.add_argument("--protocol", choices=tuple(PROTOCOLS), default="exact",
                    help="hoeval score --protocol (default exact, the procedure of the earlier "
                         "figures in docs/benchmarks.md)")
    args = ap.parse_args(argv)
    layer = ManoLayer(load_mano(resolve_mano_root(None), side="right"), use_pca=True,
                      ncomps=45, flat_hand_mean=True)
    grids = list(GRID_FOR_TRIANGLES.values())
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        scenes = [scene(layer, 1000 + k, grids[k % len(grids)], args.seed)
                  for k in range(args.distinct)]
        src_gt, src_pred = write_layout(root / "distinct", scenes)
        del scenes
        gt_dir, pred_dir = link_layout(src_gt, src_pred, root / "run", args.samples)
        print(f"{args.distinct} distinct scenes written, {args.samples} ids linked "
              f"({time.perf_counter() - t0:.0f} s)")
        # What a worker receives as its task: the GT index of every sample.
        task = ScoreTask(read_gt_index(gt_dir), pred_dir, for_protocol(args.protocol),
                         tuple(f.name for f in select(None)))
        print(f"the scoring task pickles to {len(pickle.dumps(task)) / 1e6:.1f} MB "
              f"({len(pickle.dumps(task)) / args.samples:.0f} bytes per sample)")
        cmd = [sys.executable, "-m", "cli.hoeval_main", "score", str(pred_dir), "--gt",
               str(gt_dir), "--out", str(root / "eval"), "--workers", str(args.workers),
               "--no-progress", "--protocol", args.protocol]
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent.parent)
        wall = time.perf_counter() - t0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            print(done.stdout[-2000:], done.stderr[-4000:])
            return done.returncode
        summary = json.loads((root / "eval" / "summary.json").read_text())
        rows = (root / "eval" / "per_sample.csv").read_text().count("\n") - 1
        user, system = c1.ru_utime - c0.ru_utime, c1.ru_stime - c0.ru_stime
        print(f"hoeval score --protocol {args.protocol}, {args.samples} samples, --workers "
              f"{args.workers}: wall "
              f"{wall:.0f} s = {wall / 60:.1f} min ({1e3 * wall / args.samples:.0f} ms per "
              f"sample); CPU of the command and its workers: user {user:.0f} s, system "
              f"{system:.0f} s; {rows} CSV rows, status counts "
              f"{summary['status_counts']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
