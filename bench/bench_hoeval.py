"""Benchmark of ``hoeval score``: per-sample time of all metrics, toolkit vs. baseline.

Scenes: a MANO-topology hand (the stand-in MANO model, 778 vertices, 1,552 faces) holding a
marching-cubes object of about 20k or 100k triangles (skimage.measure.marching_cubes of an
analytic SDF: a rounded box united with a sphere). The prediction is the same kind of scene
perturbed: other pose, a 5% scale and a shift for the hand, a changed SDF for the object.

Side by side in one run, on the same in-memory meshes:

- ``toolkit``: :func:`hoeval.score.score_sample` (every family, the conventions of each
  ``--protocols`` entry: ``exact`` and ``gsdf`` by default, side by side);
- ``baseline``: bench/hoeval_baseline.py, the straightforward published procedure (trimesh
  sampling, cKDTree workers=1, tree rebuilt per ICP iteration, igl.signed_distance on the
  hand vertices and the full grid, igl.fast_winding_number on all IoU samples). Both draw their surface samples from the same seeded streams, so their numbers
  agree to float rounding under ``exact``; the table prints the largest difference (under
  ``gsdf`` the contact metrics differ by design: they are measured on the aligned meshes).

Then a throughput run of ``hoeval.score.score`` (files on disk, 2 workers) over
``--throughput-samples`` scenes (objects of ~20k and ~100k triangles alternating) gives the
estimate for the 6,285 ObMan test samples.

    python bench/bench_hoeval.py --samples 3 --throughput-samples 50 --protocols exact,gsdf
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from skimage.measure import marching_cubes

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hoeval_baseline import baseline_sample  # noqa: E402

from hoeval.io import Mesh, Sample  # noqa: E402
from hoeval.metrics.conventions import for_protocol  # noqa: E402
from hoprep.geometry.nn import one_thread  # noqa: E402
from hoeval.metrics.sample import SampleContext  # noqa: E402
from hoeval.score import score, score_sample  # noqa: E402
from hoprep.geometry.meshio import write_obj  # noqa: E402
from hoprep.io import write_json_atomic  # noqa: E402
from hoprep.mano import ManoLayer, load_mano, resolve_mano_root  # noqa: E402
from hoprep.seeding import rng_for  # noqa: E402

GRID_FOR_TRIANGLES = {20_000: 70, 100_000: 155}   # marching-cubes grid size -> triangles


def object_mesh(center, half, ball, n_grid) -> Mesh:
    """Marching cubes of min(tilted rounded box, sphere): a closed mesh, metres."""
    ax = np.linspace(-0.07, 0.07, n_grid)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    # The box is tilted so that no flat face lies on a bounding-box plane, where the
    # intersection-volume grid would put points exactly on the surface (ambiguous inside).
    c, s = np.cos(0.5), np.sin(0.5)
    x, y = c * x - s * y, s * x + c * y
    q = np.abs(np.stack([x, y, z])) - np.asarray(half)[:, None, None, None]
    box = np.linalg.norm(np.maximum(q, 0), axis=0) + np.minimum(q.max(0), 0) - 0.008
    sphere = np.sqrt((x - ball[0]) ** 2 + (y - ball[1]) ** 2 + (z - ball[2]) ** 2) - ball[3]
    verts, faces, _, _ = marching_cubes(np.minimum(box, sphere), 0.0,
                                        spacing=(ax[1] - ax[0],) * 3)
    # marching_cubes orients faces towards increasing values (outwards here): keep as is.
    return Mesh(verts - 0.07 + center, faces.astype(np.int64))


def scene(layer, i: int, n_grid: int, seed: int) -> tuple[Sample, Sample]:
    """A GT and a predicted hand-object sample (meshes, joints, object box)."""
    rng = rng_for(seed, f"bench/hoeval/{i}")
    pose = np.r_[rng.normal(0, 0.3, 3), rng.normal(0, 0.8, 45)]
    trans = np.array([0.0, 0.0, 0.5])
    gt_out = layer(pose[None], trans=trans[None])
    pred_out = layer((pose + rng.normal(0, 0.08, 48))[None], trans=trans[None])
    faces = layer.model.faces_closed
    hand_gt = Mesh(gt_out.vertices[0], faces)
    scale, shift = 1.05, rng.normal(0, 0.005, 3)
    hand_pred = Mesh(pred_out.vertices[0] * scale + shift, faces)
    center = hand_gt.vertices.mean(axis=0) + [0.0, 0.05, 0.0]
    obj_gt = object_mesh(center, (0.03, 0.02, 0.04), (0.02, 0.0, 0.03, 0.025), n_grid)
    obj_pred = object_mesh(center + rng.normal(0, 0.005, 3), (0.032, 0.018, 0.04),
                           (0.015, 0.0, 0.03, 0.027), n_grid)
    gt, pred = Sample(), Sample()
    pred_joints = pred_out.joints[0] * scale + shift
    for side, hand, obj, joints in ((gt, hand_gt, obj_gt, gt_out.joints[0]),
                                    (pred, hand_pred, obj_pred, pred_joints)):
        side.hand, side.obj, side.joints = hand, obj, joints
        lo, hi = obj.vertices.min(axis=0), obj.vertices.max(axis=0)
        side.center = 0.5 * (lo + hi)
        side.corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T
    return gt, pred


def timed(fn, *args):
    """``fn(*args)``, its wall-clock seconds and this process's CPU seconds."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, (time.perf_counter() - t0, time.process_time() - c0)


def nn_floor(id, gt, pred, conv) -> float:
    """Seconds of the bare nearest-neighbour queries the procedure needs on this sample.

    The toolkit's own surfaces and ICP (not timed) give the point sets and the iteration
    count; then the two-way queries are timed again alone: one pair per ICP iteration for
    the hand and one for the object (the toolkit's trees, cold: no warm start).
    """
    ctx = SampleContext(id, gt, pred, conv)
    align = ctx.alignment("hand")
    pairs = [("hand", align.iterations), ("obj", 1)]
    with one_thread():
        t0 = time.perf_counter()
        for part, count in pairs:
            g, p = ctx.surface("gt", part).tree, ctx.surface("pred", part).tree
            for _ in range(count):
                g.query_moved(p, align.scale, align.shift)
                p.query(g, align.scale, align.shift)
        return time.perf_counter() - t0


def compare(case, scenes, conv) -> dict:
    """Time both implementations on the same scenes; largest difference per metric."""
    fast_t, base_t, floor_t, worst, stages = [], [], [], {}, {}
    score_sample("warm-up", *scenes[0], conv)  # numba's kernels load once per process
    for k, (gt, pred) in enumerate(scenes):
        (fast, status), tf = timed(score_sample, f"{case}_{k}", gt, pred, conv, None, stages)
        base, tb = timed(baseline_sample, f"{case}_{k}", gt, pred, conv)
        fast_t.append(tf)
        base_t.append(tb)
        floor_t.append(nn_floor(f"{case}_{k}", gt, pred, conv))
        for name, value in base.items():
            worst[name] = max(worst.get(name, 0.0), abs(fast[name] - value))
    fast_t, base_t = np.array(fast_t), np.array(base_t)   # (scenes, wall / cpu)
    return {"fast": np.median(fast_t[:, 0]), "base": np.median(base_t[:, 0]),
            "fast_cpu": np.median(fast_t[:, 1]), "base_cpu": np.median(base_t[:, 1]),
            "floor": np.median(floor_t), "worst": worst, "status": status,
            "stages": {k: v / len(scenes) for k, v in stages.items()}}


def write_layout(root: Path, scenes) -> tuple[Path, Path]:
    """Write scenes as a GT export and a prediction directory (for the throughput run)."""
    gt_dir, pred_dir = root / "gt", root / "pred"
    anns, ids = [], []
    for k, (gt, pred) in enumerate(scenes):
        i = f"{k:08d}"
        ids.append(i)
        write_obj(gt_dir / "mesh_hand" / f"{i}.obj", gt.hand.vertices, gt.hand.faces)
        write_obj(gt_dir / "mesh_obj" / f"{i}.obj", gt.obj.vertices, gt.obj.faces)
        anns.append({"id": k, "file_name": i, "hand_joints_3d": gt.joints,
                     "obj_center_3d": gt.center, "obj_corners_3d": gt.corners})
        (pred_dir / "sdf_mesh").mkdir(parents=True, exist_ok=True)
        for part in ("hand", "obj"):
            mesh = getattr(pred, part)
            trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(
                pred_dir / "sdf_mesh" / f"{i}_{part}.ply")
        write_json_atomic(pred_dir / "hand_pose" / f"{i}.json", {"joints": pred.joints})
        write_json_atomic(pred_dir / "obj_pose" / f"{i}.json",
                          {"center": pred.center, "corners": pred.corners})
    write_gt_index(gt_dir, anns, ids)
    return gt_dir, pred_dir


def write_gt_index(gt_dir: Path, anns: list[dict], ids: list[str]) -> None:
    """The annotation, id and info files of a GT export (``hoeval.io.read_gt_index``)."""
    write_json_atomic(gt_dir / "annotations.json", {"images": [], "annotations": anns})
    write_json_atomic(gt_dir / "ids.json", ids)
    write_json_atomic(gt_dir / "gt_info.json", {"dataset": "bench", "split": "test"})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3, help="scenes per case (default 3)")
    ap.add_argument("--points", type=int, default=30_000, help="surface samples (default 30000)")
    ap.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    ap.add_argument("--workers", type=int, default=2, help="throughput-run processes (default 2)")
    ap.add_argument("--throughput-samples", type=int, default=50,
                    help="scenes scored from files in the throughput run (default 50)")
    ap.add_argument("--profile", action="store_true",
                    help="then score the same files again in this process under cProfile and "
                         "print the 15 functions with the most own time")
    ap.add_argument("--protocols", default="exact,gsdf",
                    help="comma-separated hoeval score protocols, timed one after the other "
                         "(default exact,gsdf)")
    args = ap.parse_args(argv)
    for protocol in args.protocols.split(","):
        print(f"--protocol {protocol}")
        run_protocol(args, for_protocol(protocol, n_points=args.points, seed=args.seed))
    return 0


def run_protocol(args, conv) -> None:
    """The per-sample table and the throughput run under one protocol's conventions."""
    layer = ManoLayer(load_mano(resolve_mano_root(None), side="right"), use_pca=True,
                      ncomps=45, flat_hand_mean=True)
    print(f"{'case':<16} {'obj tris':>8} {'toolkit ms':>10} {'baseline ms':>11} {'ratio':>6}"
          f" {'cpu ratio':>9}  largest |toolkit - baseline|")
    for target, n_grid in GRID_FOR_TRIANGLES.items():
        scenes = [scene(layer, k, n_grid, args.seed) for k in range(args.samples)]
        res = compare(f"mano+mc{target // 1000}k", scenes, conv)
        worst = sorted(res["worst"].items(), key=lambda kv: -kv[1])[:3]
        tris = int(np.mean([len(p.obj.faces) for _, p in scenes]))
        print(f"{'mano+mc' + str(target // 1000) + 'k':<16} {tris:>8} {1e3 * res['fast']:>10.0f} "
              f"{1e3 * res['base']:>11.0f} {res['base'] / res['fast']:>5.1f}x "
              f"{res['base_cpu'] / res['fast_cpu']:>8.1f}x  "
              + ", ".join(f"{n} {v:.2g}" for n, v in worst) + f"  [status {res['status']}]")
        print(" " * 16 + " toolkit ms per family: " + ", ".join(
            f"{k} {1e3 * v:.0f}" for k, v in res["stages"].items())
            + f"; bare NN queries alone {1e3 * res['floor']:.0f} ms")
    grids = list(GRID_FOR_TRIANGLES.values())
    all_scenes = [scene(layer, 1000 + k, grids[k % len(grids)], args.seed)
                  for k in range(args.throughput_samples)]
    with tempfile.TemporaryDirectory() as tmp:
        gt_dir, pred_dir = write_layout(Path(tmp), all_scenes)
        t0, c0 = time.perf_counter(), _children_cpu_s()
        res = score(pred_dir, gt_dir, Path(tmp) / "eval", conv, workers=args.workers,
                    progress=False)
        wall, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
        if args.profile:
            profiler = cProfile.Profile()
            profiler.runcall(score, pred_dir, gt_dir, Path(tmp) / "profiled", conv, workers=1,
                             progress=False)
            print(f"cProfile, 1 worker, {len(all_scenes)} samples (divide by the count for "
                  "one sample):")
            pstats.Stats(profiler).sort_stats("tottime").print_stats(15)
    stages = res.summary["stage_s"]
    per = stages["total"]["mean"]            # one sample, loading included, in a worker
    print(f"throughput: {len(all_scenes)} samples from files, {args.workers} workers: wall "
          f"{wall:.1f} s (pool start-up included); per sample {per:.2f} s in a worker (load "
          f"{stages['load']['mean']:.2f} s) -> 6,285 samples on {args.workers} cores ~ "
          f"{6285 * per / args.workers / 60:.0f} min (from the wall time: "
          f"{6285 * wall / len(all_scenes) / 60:.0f} min)")
    per_cpu = stages["cpu"]["mean"]
    print(f"  CPU time per sample in a worker {per_cpu:.2f} s -> 6,285 samples ~ "
          f"{6285 * per_cpu / args.workers / 60:.0f} min on {args.workers} cores nothing else "
          "uses" + (f"; the workers' CPU time, start-up included: {cpu / len(all_scenes):.2f} s "
                    "per sample" if args.workers > 1 else ""))


def _children_cpu_s() -> float:
    """CPU seconds of this process's ended (waited-for) child processes."""
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


if __name__ == "__main__":
    raise SystemExit(main())
