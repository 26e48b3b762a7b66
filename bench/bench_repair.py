"""Object repair (``--object-repair``): cost per model, accepted share per defect, effect on a run.

1. *Cost*: one model at ~10k, 30k and 100k triangles (a 2,000-part soup over a sphere with half
   its parts inside out, and a single-sheet bowl), each mode in a fresh process confined to one
   core: the double-sided test alone (what ``none`` spends on a model: the baseline), ``orient``
   (re-orientation and the test again) and ``solid`` (the proxy, its distance check and the
   test of its surface), seconds and peak resident memory (VmHWM).
2. *Accepted share* per defect of tests/pathologies.py and mode over ``--seeds`` draws, with
   the sign agreement against the stated solid (near: |d| < 0.01, far: the rest) and the
   largest distance error, model frame (the unit ball).
3. *Grid read-out*: the bowl's exact eps-shell field sampled on a 64^3 and a 128^3 grid and
   read out trilinearly at the sample points (what a grid method such as mesh2sdf stores, at
   best), against the exact field.
4. *Whole run*: ``build-sdf-samples`` on a synthetic ObMan root whose object models are
   replaced in turn by a bowl sheet and a soup of flipped panels (the rest stay), with each
   mode: pairs written and rejected, wall time per pair, pairs repaired.

    python bench/bench_repair.py --seeds 3 --pairs 24 --objects 4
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

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

_COST_PROBE = r"""
import json, os, sys, time
import numpy as np
allowed = sorted(os.sched_getaffinity(0))
os.sched_setaffinity(0, {allowed[-1]})
from hoprep.geometry import checks
from hoprep.geometry.repair import orient, build_solid
from hoprep.geometry.warm import load_kernels
load_kernels()
z = np.load(sys.argv[1])
v, f, mode = z["v"], z["f"], sys.argv[2]
warm = checks.double_sided_test(v[:3], np.array([[0, 1, 2]]))   # Embree and the views
t = time.perf_counter()
if mode == "none":
    passed = checks.double_sided_test(v, f).passed
elif mode == "orient":
    passed = checks.double_sided_test(v, orient(v, f).faces).passed
else:
    proxy = build_solid(v, f)
    passed = proxy.check(v, f, lambda a, b: checks.double_sided_test(a, b))["passed"]
dt = time.perf_counter() - t
hwm = next(l for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(json.dumps({"s": dt, "passed": bool(passed), "peak_rss_mb": int(hwm.split()[1]) / 1024}))
"""


def _sphere(n_faces: int):
    import trimesh

    k = int(np.sqrt(n_faces / 4))
    return trimesh.creation.uv_sphere(radius=0.6, count=[k, k])


def _soup_model(n_faces: int, rng):
    sphere = _sphere(n_faces)
    tri = np.asarray(sphere.vertices)[sphere.faces]
    group = np.arange(len(tri)) * 2000 // len(tri)
    c = np.stack([tri[group == g].reshape(-1, 3).mean(axis=0) for g in range(2000)])[group]
    tri = c[:, None] + (tri - c[:, None]) * (1 - 1e-5)
    faces = np.arange(3 * len(tri)).reshape(-1, 3)
    flip = (rng.random(2000) < 0.5)[group]
    faces[flip] = faces[flip][:, ::-1]
    return tri.reshape(-1, 3), faces


def _bowl_model(n_faces: int, rng):
    sphere = _sphere(2 * n_faces)
    keep = sphere.triangles_center[:, 2] < 0
    return np.asarray(sphere.vertices), np.asarray(sphere.faces[keep])


def cost_table(sizes: list[int]) -> list[str]:
    from hoprep.geometry import clean_mesh

    rows = ["| model | triangles | none (double-sided test) s | orient s | solid s | "
            "peak RSS MB none / orient / solid |", "| --- | ---: | ---: | ---: | ---: | --- |"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in (("soup, 2,000 parts", _soup_model), ("bowl sheet", _bowl_model)):
            for n in sizes:
                v, f, _ = clean_mesh(*make(n, rng))
                path = Path(tmp) / "model.npz"
                np.savez(path, v=v, f=f)
                res = {}
                for mode in ("none", "orient", "solid"):
                    out = subprocess.run([sys.executable, "-c", _COST_PROBE, str(path), mode],
                                         env=env, capture_output=True, text=True, check=True)
                    res[mode] = json.loads(out.stdout.strip().splitlines()[-1])
                rows.append(f"| {name} | {len(f):,} | {res['none']['s']:.2f} | "
                            f"{res['orient']['s']:.2f} | {res['solid']['s']:.2f} | "
                            + " / ".join(f"{res[m]['peak_rss_mb']:.0f}" for m in ("none", "orient", "solid"))
                            + " |")
                print(rows[-1], flush=True)
    return rows


def acceptance_table(seeds: int) -> list[str]:
    import pathologies

    from hoprep.geometry import MeshDistance, checks
    from hoprep.geometry.repair import EPSILON, build_solid, orient
    from hoprep.geometry.sampling import sdf_sample_points

    stats: dict = {}
    for seed in range(seeds):
        for case in pathologies.all_cases(seed):
            v, f, _ = checks.clean_mesh(case.vertices, case.faces)
            pts, _ = sdf_sample_points(v, f, np.random.default_rng(seed + 1), n_total=20000)
            o = orient(v, f)
            proxy = build_solid(v, f, EPSILON, oriented=o)
            results = {
                "none": (checks.double_sided_test(v, f).passed,
                         lambda: MeshDistance(v, f).signed_distance(pts).distance, "orient"),
                "orient": (checks.double_sided_test(v, o.faces).passed,
                           lambda: MeshDistance(v, o.faces).signed_distance(pts).distance, "orient"),
                "solid": (proxy.check(v, f, lambda a, b: checks.double_sided_test(a, b))["passed"],
                          lambda: proxy.signed_distance(pts), "solid")}
            for mode, (accepted, field, stated) in results.items():
                d, truth = field(), case.truth(pts, stated, EPSILON)
                near = np.abs(truth) < 0.01
                s = stats.setdefault((case.name, mode), [])
                s.append((accepted, (np.sign(d[near]) == np.sign(truth[near])).mean(),
                          (np.sign(d[~near]) == np.sign(truth[~near])).mean(),
                          np.abs(d - truth).max()))
    rows = ["| defect | mode | accepted | sign agreement near | far | max distance error |",
            "| --- | --- | ---: | ---: | ---: | ---: |"]
    for (name, mode), s in stats.items():
        a = np.array(s, dtype=float)
        rows.append(f"| {name} | {mode} | {int(a[:, 0].sum())}/{len(a)} | {a[:, 1].min():.4%} | "
                    f"{a[:, 2].min():.4%} | {a[:, 3].max():.1e} |")
    return rows


def grid_table() -> list[str]:
    import pathologies
    from scipy.interpolate import RegularGridInterpolator

    from hoprep.geometry import checks
    from hoprep.geometry.repair import build_solid
    from hoprep.geometry.sampling import sdf_sample_points

    case = pathologies.bowl(np.random.default_rng(0))
    v, f, _ = checks.clean_mesh(case.vertices, case.faces)
    proxy = build_solid(v, f)
    pts, _ = sdf_sample_points(v, f, np.random.default_rng(1), n_total=20000)
    exact = proxy.signed_distance(pts)
    near = np.abs(exact) < 0.01
    rows = ["| grid | largest error | median error | near-surface sign agreement |",
            "| --- | ---: | ---: | ---: |"]
    for n in (64, 128):
        ax = np.linspace(-1, 1, n)
        nodes = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
        field = proxy.signed_distance(nodes).reshape(n, n, n)
        read = RegularGridInterpolator((ax, ax, ax), field)(np.clip(pts, -1, 1))
        err = np.abs(read - exact)
        rows.append(f"| {n}^3 | {err.max():.1e} | {np.median(err):.1e} | "
                    f"{(np.sign(read[near]) == np.sign(exact[near])).mean():.2%} |")
    return rows


def run_table(pairs: int, objects: int, num_samples: int) -> list[str]:
    import trimesh

    from hoprep.datasets import open_dataset
    from hoprep.pipeline import CheckOptions, build_sdf_samples
    from hoprep.synth.obman import generate

    rows = ["| mode | pairs written | rejected | wall s | s / pair | repaired pairs |",
            "| --- | ---: | ---: | ---: | ---: | --- |"]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "root"
        generate(root, num=pairs, seed=0, workers=1, num_objects=objects, progress=False)
        ds = open_dataset("obman", root, "train", check_images=False)
        models = sorted({ds.read(i).extra["sample_id"] for i in ds.ids()})
        paths = [next(root.glob(f"ShapeNetCore.v2/*/{m}/models/*.obj")) for m in models]
        for k, path in enumerate(paths[:2]):   # a bowl sheet, then a soup of flipped panels
            mesh = trimesh.load(path, process=False, force="mesh")
            v = np.asarray(mesh.vertices)
            centre, radius = 0.5 * (v.min(0) + v.max(0)), 0.5 * float(np.ptp(v, axis=0).max())
            if k == 0:
                nv, nf = _bowl_model(4000, np.random.default_rng(0))
            else:
                nv, nf = _soup_model(8000, np.random.default_rng(1))
            nv = centre + np.asarray(nv) / 0.6 * radius
            lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in nv] + \
                [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in nf]
            path.write_text("\n".join(lines) + "\n")
        for mode in ("none", "orient", "solid"):
            t = time.perf_counter()
            s = build_sdf_samples("obman", root, "train", Path(tmp) / f"out_{mode}",
                                  num_samples=num_samples, progress=False, lmdb=False,
                                  checks=CheckOptions(), object_repair=mode)
            wall = time.perf_counter() - t
            n = s["counts"]["ok"] + s["counts"]["rejected"]
            rep = s["metadata"].get("object_repair", {}).get("pairs", {})
            rows.append(f"| {mode} | {s['counts']['ok']} | {s['counts']['rejected']} | {wall:.1f} | "
                        f"{wall / max(n, 1):.2f} | {rep or '-'} |")
            print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="draws per defect (default 3)")
    parser.add_argument("--sizes", default="10000,30000,100000", help="triangles of the cost models")
    parser.add_argument("--pairs", type=int, default=24, help="synthetic pairs of the run (default 24)")
    parser.add_argument("--objects", type=int, default=4, help="object models of the run (default 4)")
    parser.add_argument("--num-samples", type=int, default=20000, help="points per mesh (default 20000)")
    parser.add_argument("--skip", default="", help="comma-separated parts to skip: cost,accept,grid,run")
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    if "cost" not in skip:
        print("\n".join(cost_table([int(s) for s in args.sizes.split(",")])), "\n", flush=True)
    if "accept" not in skip:
        print("\n".join(acceptance_table(args.seeds)), "\n", flush=True)
    if "grid" not in skip:
        print("\n".join(grid_table()), "\n", flush=True)
    if "run" not in skip:
        print("\n".join(run_table(args.pairs, args.objects, args.num_samples)), flush=True)


if __name__ == "__main__":
    main()
