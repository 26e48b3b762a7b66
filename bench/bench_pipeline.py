"""Whole-pipeline cost of ``build-sdf-samples`` on an ObMan-like mix, against a baseline source
tree in the same run: seconds per pair on 1 and 2 workers, the projection for ObMan's 141,550
training pairs, bytes per pair per output, and the samples checked against the baseline's and
against brute force.

The mix: a synthetic ObMan-layout train split with ``--models`` object models and ~52 pairs
per model (ObMan's reuse: 141,550 pairs over 2,722 models), each model subdivided to at least
its ``--min-faces`` entry (16k-55k triangles, real scan sizes); the models listed in
``--open-models`` get their vertices split along a seam (copies at equal positions, as OBJ
files split them at UV seams) and three faces removed (small holes: their signs come from the
winding number).

``--baseline DIR`` is a source tree of the code to compare with (e.g. ``git worktree add
../hoprep-base COMMIT``); without it only the current code's figures are printed. Each tree
runs in its own process (``PYTHONPATH=TREE``), serving pairs on request:

``w=1``  both trees' processes confined to the same core, pair by pair in turn (which tree
         goes first alternates), so that both see the same machine load: the per-core cost a
         worker of a 2-core run pays;
``w=2``  each tree's ``run_tasks`` with two workers (one core each), four runs in the order
         baseline, current, current, baseline, each tree's two averaged.

``s/pair`` is the work of a pair inside its worker (the sum of its stages, the object model's
builds included on the pair that meets a model first; each worker's start-up is left out).
Hours: 141,550 x the 2-worker s/pair / 2 workers.

Samples (the 1-worker run's files): current against baseline (points, signs, distances
within 1e-7 plus the stored value's float32 step, part labels: every differing label row is
checked to be a tie, a hand face with the old labels and one with the new both within
1e-7 of the point's least distance), and current against brute force on ``--exact-pairs``
pairs (``--exact-points`` points of each set): the least float64 distance over all
triangles, the exact winding number's side (libigl's O(N F) sum, inside where
``|w| >= 0.5``) and the part labels of the nearest hand face under the tie rule (the
lowest-numbered face touching a closest vertex or edge).

Bytes: each tree's ``hoprep build-sdf-samples`` with its default outputs on the first
``--bytes-pairs`` pairs of the mix (plus the current tree with ``--lmdb``), per pair and
output.

    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python bench/bench_pipeline.py --baseline ../hoprep-base
"""

from __future__ import annotations

import argparse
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

# A pair server, run as ``python -c _SERVER CORES`` with PYTHONPATH set to the tree under
# test: one JSON command per stdin line, one JSON answer per stdout line. Only APIs that the
# trees compared share.
_SERVER = r"""
import json, os, sys, time
os.environ.setdefault("IGL_NUM_THREADS", "1")
cores = json.loads(sys.argv[1])
if cores:
    os.sched_setaffinity(0, set(cores))
from pathlib import Path
from hoprep.datasets import open_dataset
from hoprep.pipeline.config import BuildOptions, SamplingOptions
from hoprep.pipeline.task import PairTask
from hoprep.runner import run_tasks

out = sys.stdout
sys.stdout = sys.stderr   # library prints must not mix with the answers
task = None

def options(c):
    return BuildOptions("obman", c["root"], "train", c["out"], mano_root=c["mano"],
                        sampling=SamplingOptions(num_samples=c["n"]))

for line in sys.stdin:
    c = json.loads(line)
    if c["cmd"] == "open":
        task = PairTask(options(c))
        task.warm_up()
        ids = open_dataset("obman", c["root"], "train", mano_root=c["mano"]).ids()
        answer = {"ids": [i for g in task.order(ids) for i in g]}
    elif c["cmd"] == "pair":
        o = task(c["id"])
        answer = {"status": o.status, "timings": o.timings}
    elif c["cmd"] == "run":
        t = PairTask(options(c))
        ids = open_dataset("obman", c["root"], "train", mano_root=c["mano"]).ids()
        t0 = time.perf_counter()
        s = run_tasks(t, ids, workers=c["workers"], state_dir=Path(c["out"]) / ".state",
                      fingerprint=t.opts.fingerprint(), progress=False)
        answer = {"wall": time.perf_counter() - t0,
                  "outcomes": [{"status": o.status, "timings": o.timings} for o in s.outcomes]}
    else:
        break
    out.write(json.dumps(answer) + "\n")
    out.flush()
"""


class _Server:
    """One tree's pair server (a subprocess)."""

    def __init__(self, tree: Path, cores: list[int] | None):
        env = {**os.environ, "PYTHONPATH": str(tree)}
        # run in the tree (``python -c`` puts the working directory first on sys.path)
        self.proc = subprocess.Popen([sys.executable, "-c", _SERVER, json.dumps(cores)], env=env,
                                     cwd=tree, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True)

    def ask(self, **command):
        self.proc.stdin.write(json.dumps(command) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"pair server stopped (exit {self.proc.wait()}) on {command}")
        return json.loads(line)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait()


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


def _make_mix(root: Path, min_faces: list[int], open_models: set[int]) -> list[dict]:
    """Rewrite every object model of the dataset at ``root`` in place; returns one
    ``{"faces", "open"}`` per model (in sorted path order)."""
    from hoprep.geometry import read_obj, write_obj

    models = []
    for k, obj in enumerate(sorted(root.glob("ShapeNetCore.v2/*/*/models/model_normalized.obj"))):
        v, f = read_obj(obj)
        v, f = _subdivide(v, f, min_faces[k % len(min_faces)])
        if k in open_models:
            v, f = _seams_and_holes(v, f, np.random.default_rng(k))
        obj.with_suffix(".pkl").unlink(missing_ok=True)
        write_obj(obj, v, f)
        models.append({"faces": len(f), "open": k in open_models})
    return models


def _busy(timings: dict[str, float]) -> float:
    """Seconds of work of one pair (its stages; object_* are inside check)."""
    return sum(v for k, v in timings.items() if not k.startswith("object_") and k != "total")


def _one_worker(trees: dict[str, Path], root: Path, mano: Path, tmp: Path, n: int, core: int):
    """Both trees pair by pair on ``core``: {tree: (s/pair, {stage: mean s}, out dir)}."""
    servers = {name: _Server(tree, [core]) for name, tree in trees.items()}
    outs = {name: tmp / f"out-{name}-w1" for name in trees}
    try:
        ids = None
        for name, server in servers.items():
            ids = server.ask(cmd="open", root=str(root), mano=str(mano), out=str(outs[name]), n=n)["ids"]
        stages = {name: {} for name in trees}
        busy = {name: 0.0 for name in trees}
        names = list(trees)
        for k, sid in enumerate(ids):
            for name in (names if k % 2 == 0 else names[::-1]):
                answer = servers[name].ask(cmd="pair", id=sid)
                if answer["status"] != "ok":
                    raise RuntimeError(f"{name}: pair {sid} {answer['status']}")
                busy[name] += _busy(answer["timings"])
                for key, value in answer["timings"].items():
                    stages[name][key] = stages[name].get(key, 0.0) + value / len(ids)
    finally:
        for server in servers.values():
            server.close()
    return {name: (busy[name] / len(ids), stages[name], outs[name]) for name in trees}, ids


def _two_workers(trees: dict[str, Path], root: Path, mano: Path, tmp: Path, n: int):
    """Each tree's run_tasks on 2 workers, runs ABBA: {tree: (s/pair, wall s)}."""
    names = list(trees)
    order = names + names[::-1] if len(names) == 2 else names
    busy, wall = {name: [] for name in names}, {name: [] for name in names}
    for k, name in enumerate(order):
        server = _Server(trees[name], None)
        try:
            out = tmp / f"out-{name}-w2-{k}"
            answer = server.ask(cmd="run", root=str(root), mano=str(mano), out=str(out), n=n, workers=2)
        finally:
            server.close()
        done = [o for o in answer["outcomes"] if o["status"] == "ok"]
        busy[name].append(sum(_busy(o["timings"]) for o in done) / max(len(done), 1))
        wall[name].append(answer["wall"])
        shutil.rmtree(out, ignore_errors=True)
    return {name: (float(np.mean(busy[name])), float(np.mean(wall[name]))) for name in names}


def _sample_files(out: Path, sid: str) -> dict[str, dict[str, np.ndarray]]:
    from hoprep.pipeline.config import output_paths
    from hoprep.store import pair_paths

    paths = pair_paths(output_paths(out, "train", "obman")["sdf_root"], sid)
    return {mesh: dict(np.load(paths[mesh])) for mesh in ("hand", "obj")}


def _pair_meshes(root: Path, mano: Path, sid: str, n: int, scratch: Path):
    """(NormalisedPair, hand points, object points) of pair ``sid``, float64, as the current
    tree builds them (same seeds; its object cache under ``scratch``)."""
    from hoprep.pipeline import stages
    from hoprep.pipeline.config import BuildOptions, SamplingOptions
    from hoprep.pipeline.task import PairTask
    from hoprep.seeding import rng_for

    task = PairTask(BuildOptions("obman", str(root), "train", str(scratch),
                                 mano_root=str(mano), sampling=SamplingOptions(num_samples=n)))
    _, _, pair, *_ = task._prepare(sid, {})
    o = task.opts
    hand = stages.sample_points(pair.hand_verts, pair.hand_faces,
                                rng_for(o.seed, f"sdf/obman/{sid}/hand"), o.sampling)[0]
    obj = stages.sample_points(pair.obj_verts, pair.obj_faces,
                               rng_for(o.seed, f"sdf/obman/{sid}/obj"), o.sampling)[0]
    return pair, hand, obj


def _rows(files: dict, mesh: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points float32 (n, 3), own sdf (n,), other sdf (n,), labels (n, 4)) of one file, the
    positives then the negatives; labels: the hand's own for the hand file, the ``_other``
    ones (of the nearest hand face) for the object file."""
    z = files[mesh]
    lab = "lab_{}" if mesh == "hand" else "lab_{}_other"
    pts = np.concatenate([z["pos"][:, :3], z["neg"][:, :3]])
    own = np.concatenate([z["pos"][:, 3], z["neg"][:, 3]])
    other = np.concatenate([z["pos_other"][:, 0], z["neg_other"][:, 0]])
    labels = np.concatenate([z[lab.format("pos")], z[lab.format("neg")]])
    return pts, own, other, labels


def _exact_distances(verts: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, F) float64: the exact distance from each point to each triangle (brute force)."""
    from hoprep.geometry import TriangleTable

    table = TriangleTable(verts, faces)
    out = np.empty((len(points), len(faces)))
    every = np.arange(len(faces))
    for i, p in enumerate(points):
        offset = table.closest(np.repeat(p[:, None], len(faces), axis=1), every)[2]
        out[i] = np.sqrt((offset ** 2).sum(axis=0))
    return out


def _compare(root: Path, mano: Path, out_base: Path, out_cur: Path, ids: list[str], n: int
             ) -> dict[str, float]:
    """Current samples against the baseline's (module docstring)."""
    worst = beyond = 0.0
    over = points = signs = labels = ties = 0
    not_ties = []   # (current label is the nearest face's, baseline's face's excess distance)
    for sid in ids:
        a, b = _sample_files(out_base, sid), _sample_files(out_cur, sid)
        pair = None
        for mesh in ("hand", "obj"):
            pa, own_a, oth_a, lab_a = _rows(a, mesh)
            pb, own_b, oth_b, lab_b = _rows(b, mesh)
            if pa.shape != pb.shape or (pa != pb).any():
                points += max(len(pa), len(pb))
                continue
            for x, y in ((own_a, own_b), (oth_a, oth_b)):
                diff = np.abs(x.astype(np.float64) - y)
                past = diff - np.spacing(np.abs(x))
                worst, beyond = max(worst, float(diff.max())), max(beyond, float(past.max()))
                over += int((past > 1e-7).sum())
                signs += int((np.sign(x) != np.sign(y)).sum())
            changed = np.flatnonzero((lab_a != lab_b).any(axis=1))
            labels += len(changed)
            if not len(changed):
                continue
            if pair is None:
                pair, hand_pts, obj_pts = _pair_meshes(root, mano, sid, n, out_cur.with_name("scratch"))
                face_labels = _face_labels(mano)
            # the changed points, float64 as sampled (the stored ones are their float32 copies)
            sampled = hand_pts if mesh == "hand" else obj_pts
            index = {tuple(p): k for k, p in enumerate(sampled.astype(np.float32))}
            pts = sampled[[index[tuple(p)] for p in pa[changed]]]
            d = _exact_distances(pair.hand_verts, pair.hand_faces, pts)
            for row, k in enumerate(changed):
                near = d[row] <= d[row].min() + 1e-7
                found = face_labels[near]
                tie = (found == lab_a[k]).all(axis=1).any() and (found == lab_b[k]).all(axis=1).any()
                ties += bool(tie)
                if not tie:
                    # how much farther than the nearest face the baseline's label's nearest
                    # face is, where the current label is the nearest face's
                    old = (face_labels == lab_a[k]).all(axis=1)
                    new_nearest = (found == lab_b[k]).all(axis=1).any()
                    not_ties.append((bool(new_nearest), float(d[row][old].min() - d[row].min())))
    return {"max_abs_sdf": worst, "beyond_step": beyond, "over": over, "points": points,
            "signs": signs, "labels": labels, "ties": ties, "not_ties": not_ties}


def _face_labels(mano: Path) -> np.ndarray:
    from hoprep.pipeline import stages

    return stages.hand_part_labels(str(mano), "right")


def _brute_force(root: Path, mano: Path, out: Path, ids: list[str], n: int, pairs: int,
                 per_set: int) -> dict[str, float]:
    """Current samples against brute force on ``pairs`` pairs (module docstring)."""
    import igl

    from hoprep.geometry import Welding, TriangleTable

    rng = np.random.default_rng(0)
    worst = 0.0
    checked = sign_errors = label_errors = 0
    face_labels = _face_labels(mano)
    for sid in ids[::max(len(ids) // pairs, 1)][:pairs]:
        pair, hand_pts, obj_pts = _pair_meshes(root, mano, sid, n, out.with_name("scratch"))
        files = _sample_files(out, sid)
        meshes = {"hand": (pair.hand_verts, pair.hand_faces), "obj": (pair.obj_verts, pair.obj_faces)}
        from hoprep.geometry._topology import edge_twins, weld_by_position
        rep, inv = weld_by_position(pair.hand_verts)
        welded = inv[pair.hand_faces]
        welding = Welding(rep, inv, welded, edge_twins(welded))
        for mesh, sampled in (("hand", hand_pts), ("obj", obj_pts)):
            pts32, own, other, labels = _rows(files, mesh)
            index = {tuple(p): k for k, p in enumerate(sampled.astype(np.float32))}
            pick = rng.choice(len(pts32), min(per_set, len(pts32)), replace=False)
            pts = sampled[[index[tuple(p)] for p in pts32[pick]]]
            for target, stored in ((mesh, own[pick]), ("obj" if mesh == "hand" else "hand", other[pick])):
                v, f = meshes[target]
                d = _exact_distances(v, f, pts)
                exact = d.min(axis=1)
                past = np.abs(np.abs(stored.astype(np.float64)) - exact) - np.spacing(np.abs(stored))
                worst = max(worst, float(past.max()))
                w = np.abs(igl.winding_number(v, f, pts))
                sign_errors += int(((w >= 0.5) != (stored < 0)).sum())
                checked += len(pts)
                if target == "hand" and mesh == "obj":
                    # nearest hand face: least distance, then the tie rule
                    face = d.argmin(axis=1)
                    region = TriangleTable(v, f).closest(np.ascontiguousarray(pts.T), face)[1]
                    face = welding.lowest_touching(face, region)
                    label_errors += int((face_labels[face] != labels[pick]).any(axis=1).sum())
    return {"checked": checked, "beyond_step": worst, "sign_errors": sign_errors,
            "label_errors": label_errors}


def _parts(root: Path, mano: Path, out: Path, n: int, ids: list[str], core: int) -> dict[str, float]:
    """This tree's seconds per pair of the distance stage's parts, in this process on ``core``
    on ``ids`` after a first pass that builds their models: the closest-triangle queries
    (both trees, with the exact float64 step their walks end with, and fcpw where used), the
    distance structures' builds (``MeshDistance``, the trees' builds, refits and carried
    copies), the winding-number hierarchies and queries, and the pair."""
    from hoprep.geometry import FastWindingNumber, MeshDistance, TriangleTree
    from hoprep.pipeline import task as task_module
    from hoprep.pipeline.config import BuildOptions, SamplingOptions
    from hoprep.runner import confine_worker

    spent = {"queries": 0.0, "builds": 0.0, "winding": 0.0}
    timed = [(MeshDistance, "_closest_faces", "queries"), (TriangleTree, "closest_faces", "queries"),
             (TriangleTree, "closest", "queries"),
             (MeshDistance, "__init__", "builds"), (TriangleTree, "_fit", "builds"),
             (TriangleTree, "mapped", "builds"),
             (FastWindingNumber, "__init__", "winding"), (FastWindingNumber, "__call__", "winding")]
    originals = [(cls, name, cls.__dict__[name]) for cls, name, _ in timed]   # as defined

    def timer(fn, key):
        def wrapped(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[key] += time.perf_counter() - t0
        return wrapped

    allowed = sorted(os.sched_getaffinity(0))
    confine_worker({core})
    try:
        task = task_module.PairTask(BuildOptions("obman", str(root), "train", str(out), mano_root=str(mano),
                                                 sampling=SamplingOptions(num_samples=n)))
        task.warm_up()
        for i in ids:
            task(i)   # the models built and in memory, as for the pairs after a model's first
        for cls, name, key in timed:
            setattr(cls, name, timer(getattr(cls, name), key))
        t0 = time.perf_counter()
        for i in ids:
            task(i)
        total = time.perf_counter() - t0
    finally:
        for cls, name, fn in originals:
            setattr(cls, name, fn)
        os.sched_setaffinity(0, allowed)
    # a MeshDistance build's own winding numbers (the self-intersection probes) count in both
    return {**{k: v / len(ids) for k, v in spent.items()}, "pair": total / len(ids)}


def _model_figures(root: Path, mano: Path, out: Path, n: int, ids: list[str]) -> dict:
    """This tree's per-model figures, in this process on ``ids`` (after a pass that builds
    the models): the largest model's closest-triangle tree (its shape, kept per warm model,
    and one pair's moved tree on it, MB), the object cache on disk, and how far the
    model-frame winding-number guess (``object_cache.GUESS_ACCURACY``) and the pair's own
    hierarchy (libigl's default accuracy) are from the exact winding number on the open
    models' pairs (exact: libigl's O(N F) sum, on 2,000 points per pair)."""
    import igl

    from hoprep.geometry import FastWindingNumber, TriangleTree
    from hoprep.pipeline import stages
    from hoprep.pipeline import task as task_module
    from hoprep.pipeline.config import BuildOptions, SamplingOptions
    from hoprep.pipeline.object_cache import disk_usage
    from hoprep.seeding import rng_for

    task = task_module.PairTask(BuildOptions("obman", str(root), "train", str(out), mano_root=str(mano),
                                             sampling=SamplingOptions(num_samples=n)))
    worst = {"guess_exact": 0.0, "own_exact": 0.0, "guess_own": 0.0}
    points = near = open_pairs = 0
    for sid in ids:
        _, _, pair, obj, _ = task._prepare(sid, {})
        obj.distance(pair.obj_verts, pair.obj_faces, pair.offset, pair.scale)   # the tree shape
        if obj.entry is None or obj.entry.closed:
            continue
        open_pairs += 1
        pts = np.concatenate([stages.sample_points(v, f, rng_for(0, f"sdf/obman/{sid}/{m}"), task.opts.sampling)[0]
                              for m, v, f in (("hand", pair.hand_verts, pair.hand_faces),
                                              ("obj", pair.obj_verts, pair.obj_faces))])
        guess = np.abs(obj._winding_guess(pair.offset, pair.scale)(pts))
        own = np.abs(FastWindingNumber(pair.obj_verts, pair.obj_faces)(pts))
        pick = np.random.default_rng(0).choice(len(pts), 2000, replace=False)
        exact = np.abs(igl.winding_number(pair.obj_verts, pair.obj_faces, pts[pick]))
        worst["guess_exact"] = max(worst["guess_exact"], float(np.abs(guess[pick] - exact).max()))
        worst["own_exact"] = max(worst["own_exact"], float(np.abs(own[pick] - exact).max()))
        worst["guess_own"] = max(worst["guess_own"], float(np.abs(guess - own).max()))
        points += len(pts)
        near += int((np.abs(guess - 0.5) < 0.25).sum())
    entries = [e for cache in task_module._OBJECTS.values() for e in cache._memory.values()
               if e.tree_shape is not None]
    entry = max(entries, key=lambda e: len(e.faces))
    shape = entry.tree_shape
    # a pair's tree as the pipeline makes it (carried through the pair's map; here the identity)
    tree = TriangleTree.mapped(shape, entry.model[entry.vertex_map], np.eye(3), np.zeros(3))
    kept = (shape.left, shape.first, shape.last, shape.order, shape.axes, shape.vertices, shape.extents)
    shape_mb = sum(a.nbytes for a in kept if a is not None) / 1e6
    own = (tree._triangles, tree._nodes) + (() if tree.shape is shape else (tree.shape.axes,))
    pair_mb = sum(a.nbytes for a in own) / 1e6
    return {**worst, "points": points, "near": near, "open_pairs": open_pairs,
            "faces": len(entry.faces), "shape_mb": shape_mb, "pair_mb": pair_mb,
            "cache": disk_usage(out)}


# Peak resident memory of a worker: a fresh process running pairs of the split.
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


def _peak_memory(tree: Path, root: Path, mano: Path, out: Path, n: int, ids: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    probe = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, str(root), str(mano), str(out), str(n), *ids],
                           env=env, cwd=tree, capture_output=True, text=True, check=True)
    return json.loads(probe.stdout.strip().splitlines()[-1])["peak_rss_mb"]


def _output_bytes(tree: Path, root: Path, mano: Path, out: Path, n: int, extra: list[str]) -> dict:
    """Bytes per pair per output of the tree's ``build-sdf-samples`` (default outputs + ``extra``)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-c", "import sys; from cli.hoprep_main import main; sys.exit(main())",
           "build-sdf-samples", "obman", str(root), "--split", "train", "--out", str(out),
           "--mano-root", str(mano), "--num-samples", str(n), "--workers", "1", "--no-progress",
           *extra]
    subprocess.run(cmd, env=env, cwd=tree, check=True, capture_output=True, text=True)
    from hoprep.pipeline.build import output_bytes

    return output_bytes(out, "train", "obman")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="source tree of the code to compare with")
    parser.add_argument("--models", type=int, default=3, help="object models (default 3)")
    parser.add_argument("--pairs-per-model", type=int, default=52, help="train pairs per model (default 52)")
    parser.add_argument("--min-faces", default="16000",
                        help="least triangles per model, cycled (default 16000: 24k-55k triangles)")
    parser.add_argument("--open-models", default="1", help="models made open (default 1: the largest)")
    parser.add_argument("--num-samples", type=int, default=20000, help="points per mesh (default 20000)")
    parser.add_argument("--exact-pairs", type=int, default=4, help="pairs checked by brute force")
    parser.add_argument("--exact-points", type=int, default=150, help="points per set checked by brute force")
    parser.add_argument("--bytes-pairs", type=int, default=12, help="pairs of the bytes runs")
    parser.add_argument("--lmdb-run", action=argparse.BooleanOptionalAction, default=True,
                        help="also the current tree's bytes with --lmdb (default on)")
    parser.add_argument("--no-two-workers", action="store_true", help="skip the 2-worker runs")
    args = parser.parse_args(argv)

    here = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(here))   # this tree's hoprep, whatever is installed
    from hoprep.mano.standin import write_standin
    from hoprep.synth.obman import generate

    trees = {"baseline": args.baseline.resolve()} if args.baseline else {}
    trees["current"] = here
    min_faces = [int(x) for x in args.min_faces.split(",")]
    open_models = {int(x) for x in args.open_models.split(",") if x}
    core = sorted(os.sched_getaffinity(0))[-1]
    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        tmp = Path(tmp)
        write_standin(tmp / "mano")
        t0 = time.perf_counter()
        total = int(np.ceil(args.models * args.pairs_per_model / 0.7))
        generate(tmp / "mix", num=total, seed=0, workers=2, mano_root=tmp / "mano",
                 num_objects=args.models, progress=False)
        models = _make_mix(tmp / "mix", min_faces, open_models)
        generate(tmp / "small", num=int(np.ceil(args.bytes_pairs / 0.7)), seed=1, workers=2,
                 mano_root=tmp / "mano", num_objects=args.models, progress=False)
        _make_mix(tmp / "small", min_faces, open_models)
        print(f"data: {time.perf_counter() - t0:.0f} s")

        one, ids = _one_worker(trees, tmp / "mix", tmp / "mano", tmp, args.num_samples, core)
        two = {} if args.no_two_workers else _two_workers(trees, tmp / "mix", tmp / "mano", tmp,
                                                          args.num_samples)
        compare = _compare(tmp / "mix", tmp / "mano", one["baseline"][2], one["current"][2], ids,
                           args.num_samples) if "baseline" in trees else None
        brute = _brute_force(tmp / "mix", tmp / "mano", one["current"][2], ids, args.num_samples,
                             args.exact_pairs, args.exact_points)
        sizes = {name: _output_bytes(tree, tmp / "small", tmp / "mano", tmp / f"bytes-{name}",
                                     args.num_samples, []) for name, tree in trees.items()}
        # a few pairs of each model (the ids run grouped by model)
        sample_ids = ids[::max(len(ids) // (3 * len(models)), 1)]
        figures = _model_figures(tmp / "mix", tmp / "mano", tmp / "figures", args.num_samples, sample_ids)
        figures["parts"] = _parts(tmp / "mix", tmp / "mano", tmp / "parts", args.num_samples,
                                  sample_ids, core)
        figures["peak_rss_mb"] = _peak_memory(here, tmp / "mix", tmp / "mano", tmp / "probe",
                                              args.num_samples, sample_ids[:6])
        if args.lmdb_run:
            sizes["current --lmdb"] = _output_bytes(here, tmp / "small", tmp / "mano",
                                                    tmp / "bytes-current-lmdb", args.num_samples, ["--lmdb"])

    _print(args, models, len(ids), one, two, compare, brute, sizes, figures)
    return 0


def _print(args, models, n_pairs, one, two, compare, brute, sizes, figures) -> None:
    print(f"build-sdf-samples, ObMan-like mix: {n_pairs} train pairs, {len(models)} models "
          f"(~{n_pairs / len(models):.0f} pairs each), {args.num_samples} points per mesh; models: "
          + ", ".join(f"{m['faces']} faces{' (open)' if m['open'] else ''}" for m in models))
    print("s/pair: work per pair inside a worker; w=1 on one core, trees pair by pair in turn; "
          "w=2: run_tasks on 2 workers, ABBA; h@141.5k: 141,550 pairs x w=2 s/pair / 2")
    names = list(one)
    print(f"{'tree':>9} {'s/pair w=1':>10} {'s/pair w=2':>10} {'scaling':>7} {'wall w=2':>8} "
          f"{'h@141.5k':>8} {'speed-up':>8}")
    for name in names:
        s1 = one[name][0]
        s2, wall = two.get(name, (float("nan"), float("nan")))
        base = one["baseline"][0] / s1 if "baseline" in one else float("nan")
        print(f"{name:>9} {s1:>10.3f} {s2:>10.3f} {s1 / s2:>7.0%} {wall:>8.1f} "
              f"{OBMAN_PAIRS * s2 / 2 / 3600:>8.2f} {base:>7.2f}x")
    print("stage means on one core (s):")
    for name in names:
        print(f"  {name:>9}: " + ", ".join(f"{k} {v:.3f}" for k, v in one[name][1].items()))
    if compare is not None:
        c = compare
        print(f"samples, current vs baseline: points differing {c['points']}, signs {c['signs']}, "
              f"max |sdf diff| {c['max_abs_sdf']:.1e} (beyond the float32 step "
              f"{max(c['beyond_step'], 0):.1e}; over 1e-7 + step: {c['over']}), label rows "
              f"differing {c['labels']} (at a tie {c['ties']}, not at a tie {len(c['not_ties'])})")
        for nearest, excess in c["not_ties"]:
            print(f"  not at a tie: the current label is {'' if nearest else 'NOT '}the nearest "
                  f"face's; the baseline's label's nearest face is {excess:.1e} farther than the "
                  "nearest (the baseline's fcpw picked in float32)")
    b = brute
    print(f"samples, current vs brute force ({b['checked']} point-mesh distances): beyond the "
          f"float32 step {max(b['beyond_step'], 0):.1e}, sides differing from the exact winding "
          f"number {b['sign_errors']}, object points' hand labels differing from the nearest "
          f"face's under the tie rule {b['label_errors']}")
    print(f"bytes per pair ({next(iter(sizes.values()))['pairs']} pairs; size of the files, "
          "and in [] the disk blocks they take):")
    for name, s in sizes.items():
        parts = [k for k in s if k not in ("pairs", "total") and s[k]["bytes"]]
        print(f"  {name:>15}: " + ", ".join(f"{k} {s[k]['per_pair'] / 1e6:.3f}" for k in parts)
              + f"; total {s['total']['per_pair'] / 1e6:.3f} MB [{s['total']['disk_per_pair'] / 1e6:.3f}]"
              f"; ObMan train {s['total']['disk_per_pair'] * OBMAN_PAIRS / 1e9:.0f} GB")
    f = figures
    print(f"current tree, per model: closest-triangle tree of the largest model ({f['faces']} faces) "
          f"{f['shape_mb']:.1f} MB (its shape, kept per warm model), a pair's tree on it "
          f"{f['pair_mb']:.1f} MB more; object cache on disk {f['cache']['entries']} entries, "
          f"{f['cache']['bytes'] / 1e6:.2f} MB; peak RSS of a worker process running 6 pairs "
          f"{f['peak_rss_mb']:.0f} MB")
    p = f["parts"]
    print(f"current tree, one core, models built, s per pair ({len(models)} models' checked pairs): "
          f"{p['pair']:.3f} in all, of which closest-triangle queries {p['queries']:.3f}, "
          f"distance-structure builds {p['builds']:.3f} (MeshDistance, tree builds and refits), "
          f"winding numbers {p['winding']:.3f} (hierarchies and queries; a build's own "
          "self-intersection probes also count as the build's)")
    if f["open_pairs"]:
        print(f"winding numbers of the open models ({f['open_pairs']} pairs, {f['points']} points): "
              f"max |guess - exact| {f['guess_exact']:.4f} (model frame, the guess's accuracy), "
              f"max |own - exact| {f['own_exact']:.4f} (pair's hierarchy; exact on 2,000 points "
              f"per pair), max |guess - own| {f['guess_own']:.4f} (all points); {f['near']} points "
              "within the 0.25 margin")
    print(f"load average at the end (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} cores")


if __name__ == "__main__":
    raise SystemExit(main())
