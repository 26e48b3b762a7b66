"""Whole-pipeline throughput of ``build-sdf-samples``: the per-pair path (baseline) against the
per-object path, on 1 and 2 workers, projected to ObMan's 141,550 training pairs.

Generates a synthetic ObMan-layout split whose objects come from a small pool (several pairs
per object, as ObMan reuses its ShapeNet models), then three object variants of the same
pairs:

``synthetic``  the benchmark's own objects (2-7k triangles);
``16k``        the same models subdivided to >= 16,000 triangles (real YCB/ShapeNet sizes);
``16k-seams``  the subdivided models with vertices split along a seam (copies at equal
               positions, as OBJ files split them at UV seams) and a few triangles removed
               (small holes, as in real scans).

Each variant runs the pairs with ``PairTask(per_object=False)`` (the baseline,
printed as ``previous``: every pair cleans, ray-casts and indexes its object and ray-casts its
hand at full resolution) and with the per-object path (``hoprep.pipeline.object_cache``), each into a
fresh output directory: on 1 worker both in this process, pair by pair, alternating which
goes first (so that both see the same machine load), this process confined to one core (the
per-core cost: fcpw and libigl would otherwise use a second core's threads); on 2 worker
processes (``hoprep.runner.run_tasks``, whose workers each get their share of the cores) four
runs, previous, per-object, per-object, previous, each path's two averaged. It prints
per-stage mean seconds, pairs per second, seconds per pair, the speed-up per pair, the
scaling efficiency (seconds per pair on 1 worker over that on 2: the rate of 2 workers over
twice the rate of 1, worker start-up left out), the projected hours for 141,550 pairs on 2
workers (with ObMan's ~52 pairs per object instead of this run's), checks that both paths
wrote the same samples (points, signs, labels, decisions; signed distances within 1e-7 plus
the files' float32 step: the per-object path's object distances are exact in float64, the
per-pair path's fcpw picks in float32), the peak
resident memory of a worker process, the cache's disk use, where the per-object pair's time
goes on one core (closest-triangle queries, distance-structure builds, winding numbers), the
memory of the largest model's closest-triangle tree (its shape, and one pair's tree), and
how far the winding-number guess of the open models is from the exact winding number.

    python bench/bench_pipeline.py --pairs 30 --objects 2 --num-samples 20000
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OBMAN_PAIRS = 141_550
OBMAN_PAIRS_PER_OBJECT = 141_550 / 2_722

_MEMORY_PROBE = r"""
import json, sys
from hoprep.pipeline.config import BuildOptions, SamplingOptions
from hoprep.pipeline.task import PairTask
root, mano, out, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
task = PairTask(BuildOptions("obman", root, "train", out, mano_root=mano,
                             sampling=SamplingOptions(num_samples=n)))
for sid in sys.argv[5:]:
    task(sid)
# VmHWM (peak resident set of this process image): ru_maxrss would carry the parent's
# peak across exec.
hwm = next(l for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(json.dumps({"peak_rss_mb": int(hwm.split()[1]) / 1024}))
"""


def _subdivide(verts: np.ndarray, faces: np.ndarray, min_faces: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    mesh = trimesh.Trimesh(verts, faces, process=False)
    while len(mesh.faces) < min_faces:
        mesh = mesh.subdivide()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)


def _seams_and_holes(verts: np.ndarray, faces: np.ndarray, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Split the vertices of the faces on one side of x = centre (copies at equal positions)
    and remove three faces at random (three small holes)."""
    faces_x = verts[faces].mean(axis=1)[:, 0]
    side = faces_x > np.median(faces_x)
    used = np.unique(faces[side])
    copy = np.full(len(verts), -1)
    copy[used] = len(verts) + np.arange(len(used))
    faces = faces.copy()
    faces[side] = copy[faces[side]]
    verts = np.concatenate([verts, verts[used]])
    drop = rng.choice(len(faces), 3, replace=False)
    return verts, np.delete(faces, drop, axis=0)


def _make_variant(src: Path, dst: Path, variant: str, min_faces: int) -> int:
    """Copy the dataset, rewriting every object model for ``variant``; returns faces of one."""
    from hoprep.geometry.meshio import read_obj, write_obj

    shutil.copytree(src, dst)
    n_faces = 0
    for k, obj in enumerate(sorted(dst.glob("ShapeNetCore.v2/*/*/models/model_normalized.obj"))):
        v, f = read_obj(obj)
        v, f = _subdivide(v, f, min_faces)
        if variant == "16k-seams":
            v, f = _seams_and_holes(v, f, np.random.default_rng(k))
        obj.with_suffix(".pkl").unlink(missing_ok=True)
        write_obj(obj, v, f)
        n_faces = max(n_faces, len(f))
    return n_faces


def _fresh_task(root: Path, mano: Path, out: Path, n: int, per_object: bool = True):
    """``(PairTask, ids)`` of the split under ``root``, this process's adapter and object
    caches cleared first (each run starts cold, as a new worker would)."""
    from hoprep.datasets import open_dataset
    from hoprep.pipeline import task as task_module
    from hoprep.pipeline.config import BuildOptions, SamplingOptions

    task_module._DATASETS.clear()
    task_module._OBJECTS.clear()
    task_module._WARM.clear()
    opts = BuildOptions("obman", str(root), "train", str(out), mano_root=str(mano),
                        sampling=SamplingOptions(num_samples=n))
    return task_module.PairTask(opts, per_object=per_object), \
        open_dataset("obman", root, "train", mano_root=mano).ids()


@contextlib.contextmanager
def _one_core():
    """This process confined to one core (its last allowed one) for the ``with`` body."""
    from hoprep.runner import confine_worker

    allowed = sorted(os.sched_getaffinity(0))
    confine_worker({allowed[-1]})
    try:
        yield
    finally:
        os.sched_setaffinity(0, allowed)


def _run(root: Path, mano: Path, out: Path, workers: int, n: int, per_object: bool):
    from hoprep.runner import run_tasks

    task, ids = _fresh_task(root, mano, out, n, per_object)
    t0 = time.perf_counter()
    summary = run_tasks(task, ids, workers=workers, state_dir=out / ".state",
                        fingerprint=task.opts.fingerprint(), progress=False)
    return time.perf_counter() - t0, summary


class _Summary:
    """What the table needs of a run: counts, per-stage sums and counts, outcomes. Given the
    outcomes of several runs of the same ids, the sums and counts are their means per run."""

    def __init__(self, outcomes, runs: int = 1):
        self.outcomes = outcomes[:len(outcomes) // runs]
        self.counts = {"total": len(self.outcomes),
                       "ok": sum(o.status == "ok" for o in self.outcomes),
                       "rejected": sum(o.status == "rejected" for o in self.outcomes)}
        self.timings: dict[str, dict[str, float]] = {}
        for o in outcomes:
            for k, t in o.timings.items():
                st = self.timings.setdefault(k, {"sum": 0.0, "count": 0})
                st["sum"] += t / runs
                st["count"] += 1 / runs


def _run_abba(root: Path, mano: Path, dirs: dict[bool, Path], workers: int, n: int):
    """The two paths on ``workers`` processes in the order previous, per-object, per-object,
    previous (each run into a fresh directory; the first of each into ``dirs``): a drift of
    the machine's load over the four runs weighs on both paths alike. Returns
    {per_object: (mean wall, _Summary of both runs)}."""
    walls, outcomes = {False: [], True: []}, {False: [], True: []}
    for k, p in enumerate((False, True, True, False)):
        out = dirs[p] if k < 2 else dirs[p].with_name(dirs[p].name + "-again")
        wall, summary = _run(root, mano, out, workers, n, p)
        walls[p].append(wall)
        outcomes[p].extend(summary.outcomes)
    return {p: (float(np.mean(walls[p])), _Summary(outcomes[p], runs=2)) for p in (False, True)}


def _run_interleaved(root: Path, mano: Path, outs: dict[bool, Path], n: int):
    """Both paths in this process, pair by pair, alternating which goes first: machine load
    drifts alike for both (the 1-worker rows). Returns {per_object: (wall, summary)}."""
    tasks = {}
    for p in (False, True):
        tasks[p], ids = _fresh_task(root, mano, outs[p], n, p)
    for task in tasks.values():
        task.warm_up()   # as a one-worker run does before its first pair
    wall, outcomes = {False: 0.0, True: 0.0}, {False: [], True: []}
    for k, sid in enumerate(ids):
        for p in ((False, True) if k % 2 == 0 else (True, False)):
            t0 = time.perf_counter()
            outcomes[p].append(tasks[p](sid))
            wall[p] += time.perf_counter() - t0
    return {p: (wall[p], _Summary(outcomes[p])) for p in (False, True)}


def _compare(out_a: Path, out_b: Path, ids: list[str]) -> dict[str, float]:
    """Largest distance difference (absolute, and beyond one float32 step of the stored
    value: the files are float32, the computed float64 distances may differ by 1e-7), the
    count of distances more than 1e-7 plus one step apart, and counts of differing points,
    signs and labels."""
    from hoprep.pipeline.config import output_paths
    from hoprep.store import pair_paths

    root_a = output_paths(out_a, "train", "obman")["sdf_root"]
    root_b = output_paths(out_b, "train", "obman")["sdf_root"]
    worst, beyond, over, points, signs, labels, files = 0.0, 0.0, 0, 0, 0, 0, 0

    def distances(a, b):
        nonlocal worst, beyond, over
        diff = np.abs(a.astype(np.float64) - b)
        if diff.size:
            past = diff - np.spacing(np.abs(a))
            worst, beyond = max(worst, float(diff.max())), max(beyond, float(past.max()))
            over += int((past > 1e-7).sum())
    for sid in ids:
        pa, pb = pair_paths(root_a, sid), pair_paths(root_b, sid)
        if not pa["hand"].is_file() and not pb["hand"].is_file():
            raise RuntimeError(f"{sid}: no sample file under {root_a} or {root_b}")
        if not pa["hand"].is_file() or not pb["hand"].is_file():
            files += pa["hand"].is_file() != pb["hand"].is_file()
            continue
        for mesh in ("hand", "obj", "norm"):
            za, zb = np.load(pa[mesh]), np.load(pb[mesh])
            for key in za.files:
                a, b = za[key], zb[key]
                if a.shape != b.shape:
                    points += 1
                elif key in ("pos", "neg"):
                    points += int((a[:, :3] != b[:, :3]).any(axis=1).sum())
                    distances(a[:, 3], b[:, 3])
                    signs += int((np.sign(a[:, 3]) != np.sign(b[:, 3])).sum())
                elif key.endswith("_other") and not key.startswith("lab"):
                    distances(a, b)
                    signs += int((np.sign(a) != np.sign(b)).sum())
                elif key.startswith("lab"):
                    labels += int((a != b).any(axis=1).sum())
                else:
                    points += int((a != b).sum())
    return {"max_abs_sdf": worst, "beyond_step": beyond, "over": over, "points": points,
            "signs": signs, "labels": labels, "files": files}


def _exactness(root: Path, mano: Path, out_a: Path, out_b: Path, ids: list[str], n: int
               ) -> dict[str, float]:
    """For the distances the two paths wrote more than 1e-7 plus one float32 step apart: the
    exact distance there (the least over all triangles of the float64 closest-point formula,
    at the pair's float64 sample points, regenerated with the run's seeds) and how far each
    path's stored value is from it: ``{"count", "previous", "per_object"}`` (max abs)."""
    from hoprep.geometry._triangle import TriangleTable
    from hoprep.pipeline import stages
    from hoprep.pipeline.config import output_paths
    from hoprep.seeding import rng_for
    from hoprep.store import pair_paths

    roots = [output_paths(o, "train", "obman")["sdf_root"] for o in (out_a, out_b)]
    found = {"count": 0, "previous": 0.0, "per_object": 0.0}
    task = None
    for sid in ids:
        files = [pair_paths(r, sid) for r in roots]
        if not all(f["hand"].is_file() for f in files):
            continue
        far = []   # (mesh file, key, row)
        for mesh in ("hand", "obj"):
            za, zb = np.load(files[0][mesh]), np.load(files[1][mesh])
            for key in ("pos", "neg", "pos_other", "neg_other"):
                a, b = za[key][:, -1], zb[key][:, -1]
                past = np.abs(a.astype(np.float64) - b) - np.spacing(np.abs(a))
                far += [(mesh, key, int(r)) for r in np.flatnonzero(past > 1e-7)]
        if not far:
            continue
        if task is None:
            task, _ = _fresh_task(root, mano, out_a.with_name(out_a.name + "-exact"), n, True)
        _, _, pair, _ = task._prepare(sid, {})
        meshes = {"hand": (pair.hand_verts, pair.hand_faces), "obj": (pair.obj_verts, pair.obj_faces)}
        opts = task.opts
        for mesh, key, row in far:
            rng = rng_for(opts.seed, f"sdf/{opts.dataset}/{sid}/{mesh}")   # the pair's own seed
            pts, _ = stages.sample_points(*meshes[mesh], rng, opts.sampling)
            stored = np.load(files[1][mesh])["pos" if key.startswith("pos") else "neg"][row, :3]
            point = pts[np.flatnonzero((pts.astype(np.float32) == stored).all(axis=1))[0]]
            other = {"hand": "obj", "obj": "hand"}[mesh] if key.endswith("_other") else mesh
            v, f = meshes[other]
            offset = TriangleTable(v, f).closest(np.repeat(point[:, None], len(f), axis=1),
                                                 np.arange(len(f)))[2]
            exact = float(np.sqrt((offset ** 2).sum(axis=0)).min())
            found["count"] += 1
            for name, z in (("previous", files[0]), ("per_object", files[1])):
                value = abs(float(np.load(z[mesh])[key][row, -1]))
                found[name] = max(found[name], abs(value - exact))
    return found


def _guess_accuracy(root: Path, mano: Path, n: int, exact_points: int = 2000) -> dict[str, float]:
    """How far the model-frame winding-number guess (``object_cache.GUESS_ACCURACY``) and the
    pair's own hierarchy (libigl's default accuracy) are from the exact winding number, on
    every pair's sample points (exact: libigl's O(N F) sum, on ``exact_points`` of them)."""
    import igl

    from hoprep.datasets import open_dataset
    from hoprep.geometry.sdf import FastWindingNumber
    from hoprep.pipeline import checking, stages
    from hoprep.pipeline.config import CheckOptions, SamplingOptions
    from hoprep.pipeline.object_cache import ObjectCache
    from hoprep.seeding import rng_for

    ds = open_dataset("obman", root, "train", mano_root=mano)
    cache = ObjectCache(None, CheckOptions())
    worst = {"guess_exact": 0.0, "own_exact": 0.0, "guess_own": 0.0}
    points = near = 0
    for sid in ds.ids():
        record = ds.read(sid)
        obj = cache.handle(record, {})
        checked = checking.check_pair(record, clean=obj.clean)
        pair = stages.normalise_pair(checked.hand_verts, checked.hand_faces, checked.obj_verts,
                                     checked.obj_faces)
        opts = SamplingOptions(num_samples=n)
        pts = np.concatenate([stages.sample_points(v, f, rng_for(0, f"sdf/obman/{sid}/{m}"), opts)[0]
                              for m, v, f in (("hand", pair.hand_verts, pair.hand_faces),
                                              ("obj", pair.obj_verts, pair.obj_faces))])
        guess = np.abs(obj._winding_guess(pair.offset, pair.scale)(pts))
        own = np.abs(FastWindingNumber(pair.obj_verts, pair.obj_faces)(pts))
        pick = np.random.default_rng(0).choice(len(pts), exact_points, replace=False)
        exact = np.abs(igl.winding_number(pair.obj_verts, pair.obj_faces, pts[pick]))
        worst["guess_exact"] = max(worst["guess_exact"], float(np.abs(guess[pick] - exact).max()))
        worst["own_exact"] = max(worst["own_exact"], float(np.abs(own[pick] - exact).max()))
        worst["guess_own"] = max(worst["guess_own"], float(np.abs(guess - own).max()))
        points += len(pts)
        near += int((np.abs(guess - 0.5) < 0.25).sum())
    return {**worst, "points": points, "near": near, "pairs": len(ds.ids())}


def _parts(root: Path, mano: Path, out: Path, n: int) -> dict[str, float]:
    """Seconds per pair of the per-object path's parts, on its pairs after a first pass that
    builds the objects (this process, on its current cores): the closest-triangle queries (fcpw, the model's tree),
    the distance structures' builds, the winding-number evaluations, and the whole pair."""
    from hoprep.geometry import _bvh, sdf

    spent = {"queries": 0.0, "builds": 0.0, "winding": 0.0}
    timed = [(sdf.MeshDistance, "_closest_faces", "queries"), (sdf.MeshDistance, "__init__", "builds"),
             (_bvh.TriangleTree, "closest_faces", "queries"), (_bvh.TriangleTree, "__init__", "builds"),
             (sdf.FastWindingNumber, "__init__", "winding"), (sdf.FastWindingNumber, "__call__", "winding")]
    originals = [(cls, name, getattr(cls, name)) for cls, name, _ in timed]

    def timer(fn, key):
        def wrapped(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[key] += time.perf_counter() - t0
        return wrapped

    task, ids = _fresh_task(root, mano, out, n)
    for i in ids:
        task(i)   # the objects built and in memory, as for the pairs after a model's first
    for cls, name, key in timed:
        setattr(cls, name, timer(getattr(cls, name), key))
    try:
        t0 = time.perf_counter()
        for i in ids:
            task(i)
        total = time.perf_counter() - t0
    finally:
        for cls, name, fn in originals:
            setattr(cls, name, fn)
    # the winding numbers of the self-intersection probes run inside a build: counted there too
    return {**{k: v / len(ids) for k, v in spent.items()}, "pair": total / len(ids)}


def _tree_memory() -> dict[str, float]:
    """Memory (MB) of the largest model's tree shape in this process's object caches (as
    :func:`_parts` left them), and of one pair's tree on it (its turned axes, corners, bounds)."""
    from hoprep.geometry import TriangleTree
    from hoprep.pipeline import task as task_module

    entries = [e for cache in task_module._OBJECTS.values() for e in cache._memory.values()
               if e.tree_shape is not None]
    entry = max(entries, key=lambda e: len(e.faces))
    shape = entry.tree_shape
    tree = TriangleTree.on(shape, entry.model[entry.vertex_map], np.eye(3))
    shape_bytes = sum(a.nbytes for a in (shape.left, shape.first, shape.last, shape.order, shape.axes))
    pair_bytes = sum(a.nbytes for a in (tree.shape.axes, tree._triangles, tree._box, tree._slab))
    return {"faces": len(entry.faces), "shape": shape_bytes / 1e6, "pair": pair_bytes / 1e6}


def _stage_means(summary) -> dict[str, float]:
    n = max(summary.counts["total"], 1)
    return {k: v["sum"] / n for k, v in summary.timings.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=30, help="synthetic pairs generated (default 30; 70%% train)")
    parser.add_argument("--objects", type=int, default=2, help="object pool (default 2: ~10 pairs per object)")
    parser.add_argument("--num-samples", type=int, default=20000, help="points per mesh (default 20000)")
    parser.add_argument("--min-faces", type=int, default=16000, help="triangles of the subdivided objects")
    parser.add_argument("--variants", default="synthetic,16k,16k-seams")
    args = parser.parse_args(argv)

    os.environ["IGL_NUM_THREADS"] = "1"   # before libigl's first use (read once)
    from hoprep.mano.standin import write_standin
    from hoprep.pipeline.object_cache import disk_usage
    from hoprep.synth.obman import generate

    rows, checks, faces = [], {}, {}
    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        tmp = Path(tmp)
        write_standin(tmp / "mano")
        generate(tmp / "synthetic", num=args.pairs, seed=0, workers=1, mano_root=tmp / "mano",
                 num_objects=args.objects, progress=False)
        faces["synthetic"] = 0
        for variant in args.variants.split(","):
            root = tmp / variant
            if variant != "synthetic":
                faces[variant] = _make_variant(tmp / "synthetic", root, variant, args.min_faces)
            for workers in (1, 2):
                outs = {}
                dirs = {p: tmp / f"out-{variant}-{workers}-{int(p)}" for p in (False, True)}
                if workers == 1:
                    with _one_core():
                        runs = _run_interleaved(root, tmp / "mano", dirs, args.num_samples)
                else:
                    runs = _run_abba(root, tmp / "mano", dirs, workers, args.num_samples)
                for per_object in (False, True):
                    out = dirs[per_object]
                    wall, summary = runs[per_object]
                    outs[per_object] = (out, summary)
                    rows.append({"variant": variant, "workers": workers, "per_object": per_object,
                                 "total": summary.counts["total"], "ok": summary.counts["ok"],
                                 "rejected": summary.counts.get("rejected", 0), "wall": wall,
                                 "stages": _stage_means(summary),
                                 "builds": summary.timings.get("object_build", {}).get("count", 0)})
                ids = sorted(o.id for o in outs[False][1].outcomes)
                same_status = all(a.status == b.status and a.warnings == b.warnings for a, b in
                                  zip(sorted(outs[False][1].outcomes, key=lambda o: o.id),
                                      sorted(outs[True][1].outcomes, key=lambda o: o.id)))
                checks[(variant, workers)] = {**_compare(outs[False][0], outs[True][0], ids),
                                              "same_decisions": same_status}
                if workers == 1 and checks[(variant, workers)]["over"]:
                    checks[(variant, workers)]["exact"] = _exactness(
                        root, tmp / "mano", outs[False][0], outs[True][0], ids, args.num_samples)
        usage = disk_usage(tmp / f"out-{variant}-1-1")
        probe_ids = sorted(p.stem for p in (tmp / "synthetic/train/meta").glob("*.pkl"))[:6]
        probe = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, str(tmp / variant), str(tmp / "mano"),
                                str(tmp / "probe"), str(args.num_samples), *probe_ids],
                               capture_output=True, text=True, check=True)
        memory = json.loads(probe.stdout.strip().splitlines()[-1])
        guess = _guess_accuracy(tmp / variant, tmp / "mano", args.num_samples) \
            if variant == "16k-seams" else None
        with _one_core():
            parts = _parts(tmp / variant, tmp / "mano", tmp / "parts", args.num_samples)
            tree_mb = _tree_memory()

    _print(rows, checks, faces, args, memory, usage, variant)
    print(f"per-object path on one core, {variant}, objects already built, s per pair: "
          f"{parts['pair']:.3f} in all, of which closest-triangle queries "
          f"{parts['queries']:.3f} (fcpw on the hand, the model's tree on the object), builds "
          f"{parts['builds']:.3f} (MeshDistance of hand and object, the object's moved tree), "
          f"winding numbers {parts['winding']:.3f} (hierarchies and queries; those of the "
          "hand's self-intersection probes also inside the builds)")
    print(f"closest-triangle tree of the largest model ({variant}, {tree_mb['faces']} faces): "
          f"its shape, kept per warm model, {tree_mb['shape']:.1f} MB (the faces, which the "
          f"entry holds anyway, left out); a pair's tree on it {tree_mb['pair']:.1f} MB more")
    if guess is not None:
        from hoprep.pipeline.object_cache import GUESS_ACCURACY

        print(f"winding-number sign of the open models ({variant}, {guess['pairs']} pairs, "
              f"{guess['points']} points): max |guess - exact| {guess['guess_exact']:.4f} "
              f"(model frame, accuracy {GUESS_ACCURACY}), max |own - exact| "
              f"{guess['own_exact']:.4f} (pair's hierarchy, accuracy 2; exact on 2,000 points "
              f"per pair), max |guess - own| {guess['guess_own']:.4f} (all points); "
              f"{guess['near']} points within the 0.25 margin (the pair's own decides there)")
    return 0


def _busy(r) -> float:
    """Seconds of work per pair inside the workers (the stages; object_* are inside check)."""
    return sum(v for k, v in r["stages"].items() if not k.startswith("object_") and k != "total")


def _obman(r) -> float:
    """Per-pair seconds with this run's object builds spread over ObMan's pairs per object."""
    st = r["stages"]
    build = st.get("object_build", 0.0) * r["total"]
    return _busy(r) - build / r["total"] + (build / r["builds"] / OBMAN_PAIRS_PER_OBJECT
                                            if r["builds"] else 0.0)


def _print(rows, checks, faces, args, memory, usage, last_variant) -> None:
    print(f"build-sdf-samples, synthetic ObMan train split ({rows[0]['total']} pairs, "
          f"{args.objects} objects), {args.num_samples} points per mesh")
    print("previous = PairTask(per_object=False), the per-pair path; per-object = the default")
    print("w=1: one worker confined to one core (both paths in turn, pair by pair); w=2: two "
          "worker processes, one core each (runs previous, per-object, per-object, previous; "
          "means of each path's two)")
    print("wall_s, pairs/s: the whole run, worker start-up included; s/pair: work per pair in a worker "
          "(its stages); speedup per pair vs previous, same variant and workers; scaling = "
          "s/pair on 1 worker / s/pair on 2; obman_s: s/pair with the object builds spread "
          "over 52 pairs per object; h@141.5k: ObMan's 141,550 pairs on 2 workers at obman_s")
    print(f"{'variant':>10} {'tris':>6} {'w':>2} {'path':>10} {'pairs':>5} {'ok':>3} {'rej':>3} "
          f"{'wall_s':>7} {'pairs/s':>7} {'s/pair':>6} {'speedup':>7} {'scaling':>7} {'obman_s':>7} "
          f"{'speedup':>7} {'h@141.5k':>8}")
    by = {(r["variant"], r["workers"], r["per_object"]): r for r in rows}
    for r in rows:
        base = by[(r["variant"], r["workers"], False)]
        one = by[(r["variant"], 1, r["per_object"])]
        hours = OBMAN_PAIRS * _obman(r) / 2 / 3600 if r["workers"] == 2 else float("nan")
        print(f"{r['variant']:>10} {faces[r['variant']] or '2-7k':>6} {r['workers']:>2} "
              f"{'per-object' if r['per_object'] else 'previous':>10} {r['total']:>5} {r['ok']:>3} "
              f"{r['rejected']:>3} {r['wall']:>7.2f} {r['total'] / r['wall']:>7.2f} {_busy(r):>6.3f} "
              f"{_busy(base) / _busy(r):>6.2f}x {_busy(one) / _busy(r):>6.0%} {_obman(r):>7.3f} "
              f"{_obman(base) / _obman(r):>6.2f}x {hours:>8.1f}")
    print("\nper-pair stage means (s; object_build/object_load are inside check):")
    for r in rows:
        print(f"  {r['variant']:>10} w={r['workers']} {'per-object' if r['per_object'] else 'previous':>10}: "
              + ", ".join(f"{k} {v:.3f}" for k, v in r["stages"].items())
              + f" ({r['builds']:g} object builds)")
    print("\nsamples, per-object vs previous (same pairs):")
    for (variant, workers), c in checks.items():
        print(f"  {variant:>10} w={workers}: max |sdf diff| {c['max_abs_sdf']:.1e} (normalised; "
              f"beyond the value's float32 step {max(c['beyond_step'], 0):.1e}), over 1e-7 + one "
              f"step {c['over']}, points differing {c['points']}, signs {c['signs']}, labels "
              f"{c['labels']}, files {c['files']}, same decisions and warnings: "
              f"{c['same_decisions']}")
        if "exact" in c:
            e = c["exact"]
            print(f"  {'':>10}      the {e['count']} over: |stored - exact| up to {e['previous']:.1e} "
                  f"(previous) and {e['per_object']:.1e} (per-object); exact = least float64 "
                  "distance over all triangles at the float64 point")
    print(f"\npeak RSS of a worker process running 6 pairs ({last_variant}): {memory['peak_rss_mb']:.0f} MB")
    print(f"object cache on disk ({last_variant}, 1 worker): {usage['entries']} entries, "
          f"{usage['bytes'] / 1e6:.2f} MB (bound {usage['max_bytes'] / 2 ** 30:.0f} GiB)")
    print(f"load average at the end (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} cores (shared: absolute times are noisy, same-run ratios hold)")


if __name__ == "__main__":
    raise SystemExit(main())
