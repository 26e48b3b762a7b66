"""An object model's closest-triangle tree on a posed copy: the bounds carried through the
model-to-pose map (``TriangleTree.mapped``) against the bounds refit along the turned axes
(``TriangleTree.on`` with the pose's rotation), in the same process.

The models are bumpy spheres, 20,480 faces and 55k of 81,920 kept, the tree made on the
model rounded to float32 as the object cache stores it; each pose is a float32 rotation, a
scale and a translation (ObMan's affines are float32), applied in float64 to the float64
model as a pair's vertices are made (the departure column: how far the copy's vertices lie
from the mapped stored model). Per model and pose: the time to make the copy's tree each way (best of
``--repeat``, interleaved), the time of one closest-triangle query of 20,000 points near the
copy on each tree (the carried extents are a node's exact ones up to the vertices' float32
departure, so the walks should cost the same), and whether both trees pick the same faces.

    OPENBLAS_NUM_THREADS=1 python bench/bench_tree_copy.py
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _model(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy sphere in the unit ball (float64) and its faces."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions)
    v = np.asarray(s.vertices)
    return v * (1 + 0.15 * np.sin(5 * v[:, :1]) * np.cos(3 * v[:, 1:2])), np.asarray(s.faces)


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(linear (3, 3), offset (3,)): a float32 rotation times a scale, and a translation."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = (q * np.sign(np.linalg.det(q))).astype(np.float32).astype(np.float64)
    return rng.uniform(0.3, 0.6) * rot, rng.uniform(-0.3, 0.3, 3)


def _best(fn, repeat: int = 1) -> tuple[float, object]:
    """The least wall time of ``repeat`` calls of ``fn`` and its last result."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=6, help="poses per model (default 6)")
    parser.add_argument("--repeat", type=int, default=7, help="timed runs of each (default 7)")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # this tree's hoprep
    from hoprep.geometry import TriangleTree, morton_order

    rng = np.random.default_rng(0)
    print("ms per copy, best of", args.repeat, "| on: refit along the turned axes, mapped: "
          "carried through the map")
    print(f"{'faces':>7}{'pose':>5}{'on':>9}{'mapped':>9}{'ratio':>8}{'q on':>9}{'q mapped':>10}"
          f"{'same':>6}{'departure':>11}")
    ratios = []
    for subdivisions in (5, 6):
        v, f = _model(subdivisions)
        keep = np.flatnonzero(rng.random(len(f)) < (26_000 if subdivisions == 5 else 55_000) / len(f))
        f = f[keep] if len(keep) < len(f) else f
        used = np.unique(f)
        remap = np.full(len(v), -1)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
        stored = v.astype(np.float32).astype(np.float64)   # the model as the cache keeps it
        shape = TriangleTree(stored, f).shape
        for k in range(args.poses):
            linear, offset = _pose(rng)
            copy = v @ linear.T + offset
            rot = linear / np.cbrt(np.linalg.det(linear))
            pts = copy[rng.integers(len(copy), size=20_000)] + rng.normal(0, 0.02, (20_000, 3))
            order = morton_order(np.ascontiguousarray(pts.T))
            TriangleTree.mapped(shape, copy, linear, offset)   # compiled code loaded
            t_on = t_mapped = np.inf
            for _ in range(args.repeat):   # interleaved: the machine's speed drifts
                t_on = min(t_on, _best(lambda: TriangleTree.on(shape, copy, rot))[0])
                t_mapped = min(t_mapped, _best(lambda: TriangleTree.mapped(shape, copy, linear, offset))[0])
            on, mapped = TriangleTree.on(shape, copy, rot), TriangleTree.mapped(shape, copy, linear, offset)
            q_on, faces_on = _best(lambda: on.closest_faces(pts, visit=order), 3)
            q_mapped, faces_mapped = _best(lambda: mapped.closest_faces(pts, visit=order), 3)
            departure = float(np.sqrt(((stored @ linear.T + offset - copy) ** 2).sum(axis=1).max()))
            ratios.append(t_on / t_mapped)
            print(f"{len(f):>7}{k:>5}{1e3 * t_on:>9.2f}{1e3 * t_mapped:>9.2f}{t_on / t_mapped:>8.2f}"
                  f"{1e3 * q_on:>9.1f}{1e3 * q_mapped:>10.1f}"
                  f"{str(bool(np.array_equal(faces_on, faces_mapped))):>6}{departure:>11.1e}")
    print(f"median speed-up of the copy's tree: {np.median(ratios):.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
