"""Whole-pipeline throughput of ``build-sdf-samples`` on 1 and 2 workers, and memory per pair.

Generates a synthetic ObMan-layout split, runs ``hoprep.pipeline.build_sdf_samples`` with 1
worker (the baseline) and then with 2, each into a fresh output directory, and prints pairs/s
and the scaling efficiency ``(rate_2 / rate_1) / 2`` side by side. It then runs the per-pair
stages once on a pair whose object is subdivided to >= 20,000 triangles in a fresh process and
reports that process's peak resident memory (the bound a worker needs).

    python bench/bench_pipeline.py --pairs 16 --num-samples 20000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_MEMORY_PROBE = r"""
import json, sys
import numpy as np, trimesh
from hoprep.datasets import open_dataset
from hoprep.pipeline import checking, stages
from hoprep.pipeline.config import SamplingOptions
from hoprep.seeding import rng_for
root, mano, sid, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
rec = open_dataset("obman", root, "train", mano_root=mano).read(sid)
obj = trimesh.Trimesh(rec.obj_verts, rec.obj_faces, process=False)
while len(obj.faces) < 20000:
    obj = obj.subdivide()
rec.obj_verts, rec.obj_faces = np.asarray(obj.vertices), np.asarray(obj.faces, dtype=np.int64)
checked = checking.check_pair(rec)
pair = stages.normalise_pair(checked.hand_verts, checked.hand_faces, checked.obj_verts, checked.obj_faces)
opts = SamplingOptions(num_samples=n)
hp, hs = stages.sample_points(pair.hand_verts, pair.hand_faces, rng_for(0, "h"), opts)
op, _ = stages.sample_points(pair.obj_verts, pair.obj_faces, rng_for(0, "o"), opts)
stages.pair_samples(pair, hp, hs, op, stages.hand_part_labels(mano, "right"))
# VmHWM (peak resident set of this process image): ru_maxrss would carry the parent's
# peak across exec.
hwm = next(l for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(json.dumps({"obj_faces": len(rec.obj_faces), "peak_rss_mb": int(hwm.split()[1]) / 1024}))
"""


def _run(root: Path, mano: Path, out: Path, workers: int, n: int) -> tuple[float, dict]:
    from hoprep.pipeline import build_sdf_samples

    t0 = time.perf_counter()
    summary = build_sdf_samples("obman", root, "train", out, workers=workers, num_samples=n,
                                mano_root=mano, progress=False)
    return time.perf_counter() - t0, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=16, help="synthetic pairs generated (default 16)")
    parser.add_argument("--num-samples", type=int, default=20000, help="points per mesh (default 20000)")
    args = parser.parse_args(argv)

    from hoprep.mano.standin import write_standin
    from hoprep.synth.obman import generate

    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        tmp = Path(tmp)
        write_standin(tmp / "mano")
        generate(tmp / "obman", num=args.pairs, seed=0, workers=1, mano_root=tmp / "mano")
        rows = []
        for workers in (1, 2):
            wall, summary = _run(tmp / "obman", tmp / "mano", tmp / f"out{workers}", workers,
                                 args.num_samples)
            ok = summary["counts"]["ok"]
            rows.append((workers, summary["counts"]["total"], ok, wall, ok / wall,
                         summary["timings_s"]))
        sid = json.loads((tmp / "out1" / "hoprep" / "obman_train" / "ids.json").read_text())[0]
        probe = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, str(tmp / "obman"), str(tmp / "mano"),
                                sid, str(args.num_samples)], capture_output=True, text=True, check=True)
        memory = json.loads(probe.stdout.strip().splitlines()[-1])

    base = rows[0][4]
    print(f"build-sdf-samples, synthetic ObMan train split, {args.num_samples} points per mesh")
    print(f"{'workers':>7} {'pairs':>5} {'ok':>4} {'wall_s':>8} {'pairs/s':>8} {'speedup':>8} {'efficiency':>10}")
    for workers, total, ok, wall, rate, _ in rows:
        print(f"{workers:>7} {total:>5} {ok:>4} {wall:>8.2f} {rate:>8.2f} {rate / base:>7.2f}x "
              f"{rate / base / workers:>9.0%}")
    stages = rows[0][5]
    print("per-pair stage means, 1 worker (s): " + ", ".join(
        f"{k} {v['mean']:.3f}" for k, v in stages.items()))
    print(f"peak RSS of one process running a pair with a {memory['obj_faces']}-triangle object: "
          f"{memory['peak_rss_mb']:.0f} MB")
    print(f"load average at the end (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
