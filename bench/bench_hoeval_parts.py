"""Benchmark of the parts of ``hoeval score`` that have a plain reference, side by side.

On the 100k-triangle marching-cubes object of bench/bench_hoeval.py (and 30,000 surface
samples of it), each toolkit piece is timed against the straightforward way to compute the
same thing, in the same run, and the two results are compared:

- face normals and areas: ``hoprep.geometry._arrays.face_normals`` vs ``np.cross`` on arrays;
- surface sampling: ``hoprep.geometry.sampling.sample_surface`` vs trimesh's sampler (the same
  draws from the same generator);
- bounding box: ``_arrays.bounds`` vs ``min(axis=0)`` / ``max(axis=0)``;
- closedness: ``hoprep.geometry.inside.is_closed`` vs counting directed edges with ``np.unique``;
- inside test of 20,000 points in the box: ``InsideTest`` (build + query) vs libigl's fast
  winding number;
- penetration depth (the largest distance to the mesh) of 150 points in a 1 cm ball 1.5 cm
  inside the mesh (a finger pushed in), and of 300 points spread under the whole surface:
  ``hoprep.geometry.farthest_surface_distance`` (bounds from a tree of 30,000 surface samples, as
  the scorer has them; the spread points go to its BVH fallback) vs a BVH
  (``MeshDistance(few_queries=True)``, build + query);
- the F-score curve (40 thresholds, 2 x 30,000 distances): ``surface.fscore_curve`` vs one
  ``fscore`` (``np.mean`` of a comparison) per threshold;
- normal consistency over 2 x 30,000 matches: ``surface.normal_consistency`` vs gathering the
  normals and ``np.einsum``;
- the ICP's fit over 2 x 30,000 matches: ``align.fit_matched`` vs gathering the pairs and
  ``np.mean`` / ``np.einsum``;
- reading the mesh: ``hoprep.geometry.meshio`` (plain OBJ, binary PLY) vs ``trimesh.load``.

The best of ``--repeat`` runs is printed (the machine is shared).

    python bench/bench_hoeval_parts.py --repeat 7
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import igl
import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hoeval import object_mesh  # noqa: E402

from hoprep.geometry.meshio import _read_plain_obj, _read_plain_ply  # noqa: E402
from hoeval.metrics.align import fit_matched  # noqa: E402
from hoprep.geometry import farthest_surface_distance  # noqa: E402
from hoprep.geometry.nn import PointTree  # noqa: E402
from hoeval.metrics.surface import (FSCORE_CURVE_MM, NNDistances, fscore, fscore_curve,  # noqa: E402
                                    normal_consistency)
from hoprep.geometry.inside import InsideTest, is_closed  # noqa: E402
from hoprep.geometry import bounds, face_normals  # noqa: E402
from hoprep.geometry.sampling import sample_surface  # noqa: E402
from hoprep.geometry.sdf import MeshDistance  # noqa: E402
from hoprep.geometry.meshio import write_obj  # noqa: E402


def best_ms(fn, repeat: int):
    """(result, best wall milliseconds of ``repeat`` calls), after one warm-up call."""
    out = fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return out, 1e3 * min(times)


def numpy_normals(v, f):
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.sqrt(cross[:, 0] ** 2 + cross[:, 1] ** 2 + cross[:, 2] ** 2)
    unit = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return unit, 0.5 * norm


def numpy_closed(f):
    """Every undirected edge used as often in each direction, by counting with np.unique."""
    a, b = f.reshape(-1), np.roll(f, -1, axis=1).reshape(-1)
    keep = a != b
    a, b = a[keep], b[keep]
    key = np.minimum(a, b) * (int(f.max()) + 1) + np.maximum(a, b)
    uniq, inverse = np.unique(key, return_inverse=True)
    return bool(np.all(np.bincount(inverse, weights=np.where(a < b, 1, -1),
                                   minlength=len(uniq)) == 0))


def numpy_fit(src, dst, idx_sd, idx_ds):
    p, q = np.concatenate([src, src[idx_ds]]), np.concatenate([dst[idx_sd], dst])
    pc = p - p.mean(axis=0)
    scale = np.einsum("ij,ij->", pc, q - q.mean(axis=0)) / np.einsum("ij,ij->", pc, pc)
    return scale, q.mean(axis=0) - scale * p.mean(axis=0)


def numpy_normal_consistency(gt_n, pred_n, nn):
    cos_gp = np.abs(np.einsum("ij,ij->i", gt_n, pred_n[nn.idx_gp]))
    cos_pg = np.abs(np.einsum("ij,ij->i", pred_n, gt_n[nn.idx_pg]))
    return float(0.5 * (np.mean(cos_gp) + np.mean(cos_pg)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="timed calls per part (default 7)")
    args = ap.parse_args(argv)
    mesh = object_mesh(np.zeros(3), (0.03, 0.02, 0.04), (0.02, 0.0, 0.03, 0.025), 155)
    v, f = mesh.vertices, mesh.faces
    tm = trimesh.Trimesh(v, f, process=False)
    rng = np.random.default_rng(0)
    lo, hi = v.min(axis=0), v.max(axis=0)
    box_points = rng.uniform(lo, hi, (20_000, 3))
    spread = v[rng.permutation(len(v))[:300]] * 0.98
    inner = v[np.argmax(v[:, 2])] - [0.0, 0.0, 0.015]     # 1.5 cm below the top
    ball = rng.normal(size=(150, 3))
    ball = inner + 0.005 * ball / np.linalg.norm(ball, axis=1)[:, None] * rng.random((150, 1))
    src, dst = rng.normal(size=(30_000, 3)), rng.normal(size=(30_000, 3))
    idx_sd, idx_ds = rng.integers(0, 30_000, 30_000), rng.integers(0, 30_000, 30_000)
    samples = PointTree(sample_surface(v, f, 30_000, np.random.default_rng(2))[0])
    sq_a, sq_b = (rng.uniform(0, 0.02, 30_000) ** 2 for _ in range(2))
    normals_a, normals_b = (x / np.linalg.norm(x, axis=1)[:, None] for x in (src, dst))
    matches = NNDistances(sq_a, idx_ds, sq_b, idx_sd)
    tmp = Path(tempfile.mkdtemp())
    write_obj(tmp / "mesh.obj", v, f)
    tm.export(tmp / "mesh.ply")

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(a, b))

    rows = [
        ("face normals + areas", lambda: face_normals(v, f), lambda: numpy_normals(v, f), same),
        ("sample 30,000 points", lambda: sample_surface(v, f, 30_000, np.random.default_rng(1))[1],
         lambda: trimesh.sample.sample_surface(tm, 30_000, seed=np.random.default_rng(1))[1],
         np.array_equal),
        ("bounding box", lambda: bounds(v), lambda: (v.min(axis=0), v.max(axis=0)), same),
        ("closedness check", lambda: is_closed(v, f), lambda: numpy_closed(f),
         lambda a, b: a == b),
        ("inside test, 20k points", lambda: InsideTest(v, f)(box_points),
         lambda: np.abs(igl.fast_winding_number(v, f, box_points)) >= 0.5,
         lambda a, b: np.mean(a == b) > 0.999),
        ("penetration depth, 150 in a ball",
         lambda: farthest_surface_distance(v, f, ball, np.sqrt(samples.query(ball)[0])),
         lambda: MeshDistance(v, f, "winding-number", few_queries=True).closest(ball)[0].max(),
         lambda a, b: abs(a - b) < 1e-12),
        ("penetration depth, 300 spread",
         lambda: farthest_surface_distance(v, f, spread, np.sqrt(samples.query(spread)[0])),
         lambda: MeshDistance(v, f, "winding-number", few_queries=True).closest(spread)[0].max(),
         lambda a, b: abs(a - b) < 1e-12),
        ("F-score curve, 40 thresholds", lambda: fscore_curve(sq_a, sq_b),
         lambda: np.array([fscore(sq_a, sq_b, mm * 1e-3) for mm in FSCORE_CURVE_MM]),
         np.array_equal),
        ("normal consistency", lambda: normal_consistency(normals_a, normals_b, matches),
         lambda: numpy_normal_consistency(normals_a, normals_b, matches),
         lambda a, b: abs(a - b) < 1e-14),
        ("ICP fit, 60k matches", lambda: fit_matched(src, dst, idx_sd, idx_ds),
         lambda: numpy_fit(src, dst, idx_sd, idx_ds),
         lambda a, b: np.isclose(a[0], b[0], rtol=1e-12) and np.allclose(a[1], b[1])),
        ("read plain OBJ", lambda: _read_plain_obj(tmp / "mesh.obj"),
         lambda: _trimesh_arrays(tmp / "mesh.obj"), same),
        ("read binary PLY", lambda: _read_plain_ply(tmp / "mesh.ply"),
         lambda: _trimesh_arrays(tmp / "mesh.ply"), same),
    ]
    print(f"{len(f):,} faces; best of {args.repeat}")
    print(f"{'part':<32} {'toolkit ms':>10} {'reference ms':>12} {'ratio':>7}  same result")
    for name, ours, ref, check in rows:
        a, ta = best_ms(ours, args.repeat)
        b, tb = best_ms(ref, args.repeat)
        print(f"{name:<32} {ta:>10.2f} {tb:>12.2f} {tb / ta:>6.1f}x  {bool(check(a, b))}")
    return 0


def _trimesh_arrays(path):
    m = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    return np.asarray(m.vertices), np.asarray(m.faces)


if __name__ == "__main__":
    raise SystemExit(main())
