"""The hand's per-pair sign and double-sided costs on posed stand-in hands, each against the
reference way of computing it (probe every face, the one-ring rule, first_hit) in the same
process:

``flags``      the faces that cross another or are buried (``_topology.flagged_faces``):
               one winding-number probe per patch against one probe per face (the same
               flags are checked);
``wn points``  the points of a pair that take the winding-number sign: those whose closest
               feature touches a flagged face against those whose closest face is in the
               flagged faces' one-ring (the same signs are checked, and both against igl's
               exact winding number);
``views``      the coarse double-sided pass (100 views of 25 x 25 rays): ``view_counts``
               against ``RayScene.first_hit`` and ``facing`` on the float64 rays, and
               against itself casting every ray (``cull=False``; the same counts are
               checked);
``embedded``   the hands that bound a solid (``MeshDistance.embedded``), whose double-sided
               test casts no ray; their coarse pass's back-facing counts are checked to be 0.

The hands come from a synthetic ObMan-layout split (``--pairs`` pairs), each in its pair's
normalised frame, with the pipeline's 20,000 points around it.

    OPENBLAS_NUM_THREADS=1 python bench/bench_hand_sign.py
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=18, help="posed hands (default 18)")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # this tree's hoprep
    import igl

    from hoprep.datasets import open_dataset
    from hoprep.geometry import MeshDistance, TriangleTree, load_kernels
    from hoprep.geometry import _topology
    from hoprep.geometry.checks import _reachable, _view_rays, _views, sphere_views, view_counts
    from hoprep.geometry.raycast import RayScene
    from hoprep.geometry.sdf import _welding
    from hoprep.mano.standin import write_standin
    from hoprep.pipeline import stages
    from hoprep.pipeline.config import SamplingOptions
    from hoprep.synth.obman import generate

    load_kernels()
    batches = _float64_batches(_views, sphere_views, _view_rays)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_hand_sign_") as tmp:
        tmp = Path(tmp)
        write_standin(tmp / "mano")
        generate(tmp / "data", num=int(np.ceil(args.pairs / 0.7)), seed=0, workers=1,
                 mano_root=tmp / "mano", num_objects=2, progress=False)
        dataset = open_dataset("obman", tmp / "data", "train", mano_root=tmp / "mano")
        for sid in dataset.ids()[:args.pairs]:
            r = dataset.read(sid)
            pair = stages.normalise_pair(r.hand_verts, r.hand_faces, r.obj_verts, r.obj_faces)
            v, f = pair.hand_verts, pair.hand_faces
            pts, _ = stages.sample_points(v, f, np.random.default_rng(0), SamplingOptions())
            rows.append(_one_hand(v, f, pts, igl, MeshDistance, TriangleTree, _topology, _welding,
                                  batches, view_counts, RayScene))
            rows[-1]["cast"] = sum(int(_reachable(v, frames, 25, 1.1).sum())
                                   for *_, frames, _ in _views(100, 25, 1.1)) / (100 * 25 ** 2)
    _print(rows)
    return 0


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _one_hand(v, f, pts, igl, MeshDistance, TriangleTree, _topology, _welding, batches,
              view_counts, RayScene) -> dict:
    welding = _welding(v, f, None)
    md_wn = MeshDistance(v, f, sign_method="winding-number")
    md_wn.winding_number(v[:1])   # its hierarchy built, outside the timings
    per_face, t_face = _timed(lambda: _topology.flagged_faces(v, f, welding.faces, 1.0,
                                                              md_wn.winding_number))
    per_patch, t_patch = _timed(lambda: _topology.flagged_faces(v, f, welding.faces, 1.0,
                                                                md_wn.winding_number,
                                                                twins=welding.twins))
    md = MeshDistance(v, f, closest_triangles=TriangleTree(v, f))
    asked = []
    contains = md.contains
    md.contains = lambda p: (asked.append(len(p)), contains(p))[1]
    feature = md.signed_distance(pts).distance
    flagged, md._flagged = md._flagged, None     # the one-ring rule of a given suspect mask
    one_ring = md.signed_distance(pts).distance
    md._flagged = flagged
    exact = np.abs(igl.winding_number(v, f, pts)) >= 0.5
    away = np.abs(feature) > 1e-9
    counts, t_views = _timed(lambda: view_counts(v, f, 100, 25, normalize=False))
    every, t_every = _timed(lambda: view_counts(v, f, 100, 25, normalize=False, cull=False))
    (ref_front, ref_back), t_ref = _timed(lambda: _first_hit_counts(v, f, batches, RayScene))
    return {
        "flags": int(per_patch.sum()), "flags_same": bool(np.array_equal(per_face, per_patch)),
        "t_face": t_face, "t_patch": t_patch,
        "wn_feature": asked[0] if asked else 0, "wn_ring": asked[1] if len(asked) > 1 else 0,
        "sign_diff": int((np.sign(feature) != np.sign(one_ring)).sum()),
        "exact_diff": int(((feature[away] < 0) != exact[away]).sum()),
        "views_same": bool(np.array_equal(counts[0], ref_front) and np.array_equal(counts[1], ref_back)),
        "cull_same": bool(np.array_equal(counts[0], every[0]) and np.array_equal(counts[1], every[1])),
        "t_views": t_views, "t_ref": t_ref, "t_every": t_every,
        "embedded": int(md.embedded), "embedded_back": int(counts[1].sum()) if md.embedded else 0,
    }


def _float64_batches(_views, sphere_views, _view_rays):
    """The coarse pass's rays in float64, in the batches of whole views ``_views`` uses."""
    eyes, start, out = sphere_views(100, 1.1), 0, []
    for *_, views in _views(100, 25, 1.1):
        rays = [_view_rays(eye, 25) for eye in eyes[start:start + views]]
        out.append((np.concatenate([o for o, _, _ in rays]), np.concatenate([d for _, d, _ in rays])))
        start += views
    return out


def _first_hit_counts(v, f, batches, RayScene):
    """The coarse pass counted through ``first_hit`` and ``facing`` on the float64 rays."""
    scene = RayScene([(v, f)])
    front, back = np.zeros(len(f), np.int64), np.zeros(len(f), np.int64)
    for origins, directions in batches:
        hits = scene.first_hit(origins, directions, refine=False)
        side = scene.facing(hits, directions)
        front += np.bincount(hits.tri_id[side > 0], minlength=len(f))
        back += np.bincount(hits.tri_id[side < 0], minlength=len(f))
    return front, back


def _print(rows: list[dict]) -> None:
    n = len(rows)
    total = {k: sum(r[k] for r in rows) for k in rows[0] if not isinstance(rows[0][k], bool)}
    print(f"posed stand-in hands: {n} (1,552 faces each), 20,000 points per hand")
    print("| part | reference | current | ratio | same result |")
    print("| --- | ---: | ---: | ---: | --- |")
    print(f"| flagged faces, ms per hand (probe per face / per patch) | {1e3 * total['t_face'] / n:.2f} | "
          f"{1e3 * total['t_patch'] / n:.2f} | {total['t_face'] / total['t_patch']:.2f}x | "
          f"{sum(r['flags_same'] for r in rows)} of {n} hands ({total['flags']} flags) |")
    print(f"| winding-number points, all hands (one-ring / feature rule) | {total['wn_ring']} | "
          f"{total['wn_feature']} | {total['wn_ring'] / max(total['wn_feature'], 1):.2f}x | "
          f"{total['sign_diff']} signs differ; {total['exact_diff']} differ from the exact winding number |")
    print(f"| coarse double-sided pass, ms per hand (first_hit / view_counts) | {1e3 * total['t_ref'] / n:.2f} | "
          f"{1e3 * total['t_views'] / n:.2f} | {total['t_ref'] / total['t_views']:.2f}x | "
          f"{sum(r['views_same'] for r in rows)} of {n} hands |")
    print(f"| of which: the rays that can meet the hand, ms per hand (every ray / culled) | "
          f"{1e3 * total['t_every'] / n:.2f} | {1e3 * total['t_views'] / n:.2f} | "
          f"{total['t_every'] / total['t_views']:.2f}x | {sum(r['cull_same'] for r in rows)} of {n} hands |")
    print(f"share of the coarse pass's rays cast (over the hand's box in each view): "
          f"{min(r['cast'] for r in rows):.2f}-{max(r['cast'] for r in rows):.2f}")
    print(f"hands bounding a solid (MeshDistance.embedded: no rays cast): {total['embedded']} of {n}; "
          f"back-facing first hits of their coarse pass: {total['embedded_back']}")


if __name__ == "__main__":
    raise SystemExit(main())
