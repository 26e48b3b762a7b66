"""Benchmark: the signed-distance stage against bare closest-point queries and libigl.

For a MANO-topology hand (the license-free stand-in, 778 vertices, 1552 closed faces) and
objects of about 1k, 5k and 20k triangles (a torus of long thin triangles and a bumpy
icosphere of well-shaped ones, see object_mesh), each placed against the hand, the pair is
normalised and 40,000 points are drawn as in docs/sample-format.md#sampling-recipe (20,000 per mesh);
every mesh is then queried with all 40,000 points, as the pipeline does (self and other).

Columns (best of --repeat rounds, milliseconds; each round runs every method once):
  build      MeshDistance construction (fcpw BVH, topology, pseudo-normals, self-intersection
             check), once per mesh
  floor      fastest bare *unsigned* closest-point query among the libraries, numpy out,
             on the points in the order they are drawn (fcpw, igl, point-cloud-utils)
  fcpw_z     fcpw's bare query on the same points pre-sorted in Morton order (sort not
             timed): what our stage would cost with zero overhead of its own
  ours       hoprep MeshDistance.signed_distance (auto sign; the meshes are closed; the
             hand intersects itself a little, so it takes the hybrid sign)
  ours_wn    the same with the winding-number sign (the path for non-watertight meshes)
  igl_sd     igl.signed_distance, default sign type
  tree       hoprep's exact closest-triangle tree (hoprep.geometry.TriangleTree: float64,
             oriented node boxes, one thread), its bare query; t_build its construction
  ours_tree  MeshDistance.signed_distance with that tree (closest_triangles=): how
             build-sdf-samples queries an object model
  fcpw_err   max over the points of fcpw's pick's float64 distance minus the exact one
             (the tree's): how far fcpw's float32 choice of triangle strays
Checks: ours <= 1.3 x floor and igl_sd >= 4 x ours, on the ratio of the best times
("ours/floor", "igl_sd/ours") and on the median over rounds of the ratio within a round
("med o/f", "med i/o": methods next to each other in a round see nearly the same load of a
shared machine). "cpu o/f" and "cpu i/o": the same medians in CPU time of all threads
(process time), for information. Agreement: max | |ours| - igl
unsigned | and the number of sign flips against igl's exact winding number (inside where
|w| >= 0.5).

A second table times the double-sided-triangle test (docs/sample-format.md section 7, 100 views)
at several resolutions, to choose its default. A last line times fcpw's bare query (with
its numpy conversion and the reading of the distances) on the hand's 40,000 points as two
halves in two threads against one thread doing both, and the CPU time over the wall time of
one call on all of them (fcpw runs its own threads inside a call, one per allowed core).

Run:  python bench/bench_sdf.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import operator
import os
import time
from concurrent.futures import ThreadPoolExecutor

import fcpw
import igl
import numpy as np
import trimesh

from hoprep.geometry.checks import double_sided_test
from hoprep.geometry.normalize import apply, normalization
from hoprep.geometry.sampling import sdf_sample_points
from hoprep.geometry import TriangleTree
from hoprep.geometry._arrays import morton_order
from hoprep.geometry.sdf import WINDING_NUMBER, MeshDistance
from hoprep.mano import ManoLayer, face_part_labels, load_mano, resolve_mano_root
from hoprep.seeding import rng_for

try:  # optional third library, measured when installed
    import point_cloud_utils as pcu
except ImportError:  # pragma: no cover - depends on the environment
    pcu = None


def hand_mesh() -> tuple[np.ndarray, np.ndarray]:
    model = load_mano(resolve_mano_root(None), side="right")
    layer = ManoLayer(model, use_pca=True, ncomps=45, flat_hand_mean=True)
    pose = np.zeros((1, 48))
    pose[0, 3:9] = rng_for(0, "bench/hand-pose").normal(0, 0.8, 6)  # a mild grasp
    return layer(pose).vertices[0], np.asarray(model.faces_closed)


def object_mesh(shape: str, n_faces: int, hand_vertices: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """An object about 8 cm across, touching the hand's palm side.

    ``torus``: exactly ``n_faces`` long thin triangles (a genus-1, non-convex shape);
    ``blob``: an icosphere (1280, 5120 or 20480 well-shaped triangles) with a smooth bumpy
    radius, closer to a scanned object.
    """
    if shape == "torus":
        sections = {1000: (25, 20), 5000: (50, 50), 20000: (100, 100)}[n_faces]
        mesh = trimesh.creation.torus(0.03, 0.012, major_sections=sections[0],
                                      minor_sections=sections[1])
        verts = mesh.vertices
    else:
        mesh = trimesh.creation.icosphere({1000: 3, 5000: 4, 20000: 5}[n_faces])
        d = mesh.vertices
        bump = 1 + 0.2 * np.sin(3 * d[:, 0]) * np.cos(2 * d[:, 1]) + 0.1 * np.sin(5 * d[:, 2])
        verts = 0.04 * d * bump[:, None]
    center = hand_vertices.mean(axis=0) + np.array([0.0, -0.04, 0.0])
    return verts + center, mesh.faces


class FcpwUnsigned:
    """fcpw's bare closest-point query (float32), distances as numpy."""

    def __init__(self, v, f):
        self.scene = fcpw.scene_3D()
        self.scene.set_object_count(1)
        self.scene.set_object_vertices(np.asfortranarray(v, dtype=np.float32), 0)
        self.scene.set_object_triangles(np.asfortranarray(f, dtype=np.int32), 0)
        self.scene.build(fcpw.aggregate_type.bvh_surface_area, True)

    def __call__(self, p):
        hits = fcpw.interaction_3D_list()
        q = np.asfortranarray(p, dtype=np.float32)
        self.scene.find_closest_points(q, np.full(len(p), np.inf, np.float32), hits)
        return np.fromiter(map(operator.attrgetter("d"), hits), np.float64, len(p))


def timings(fns: dict, repeat: int) -> tuple[dict, dict]:
    """Wall and CPU (all threads) milliseconds of each function in each of ``repeat`` rounds.

    Rounds run every function once, in the dict's order, so that functions next to each
    other see nearly the same machine load: their per-round ratios are robust on a shared
    machine even when the absolute times are not.
    """
    wall = {k: np.zeros(repeat) for k in fns}
    cpu = {k: np.zeros(repeat) for k in fns}
    for i in range(repeat):
        for name, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name][i] = 1e3 * (time.perf_counter() - t0)
            cpu[name][i] = 1e3 * (time.process_time() - c0)
    return wall, cpu


def bench_mesh(v, f, points, repeat, labels=None):
    t0 = time.perf_counter()
    ours = MeshDistance(v, f)
    build_ms = 1e3 * (time.perf_counter() - t0)
    ours_wn = MeshDistance(v, f, sign_method=WINDING_NUMBER)
    t0 = time.perf_counter()
    tree = TriangleTree(v, f)
    tree_build_ms = 1e3 * (time.perf_counter() - t0)
    ours_tree = MeshDistance(v, f, closest_triangles=tree)
    fc = FcpwUnsigned(v, f)
    z_sorted = points[morton_order(np.ascontiguousarray(points.T))]
    unsigned = {"igl_pmsd": lambda: igl.point_mesh_squared_distance(points, v, f),
                "fcpw": lambda: fc(points)}
    if pcu is not None:
        unsigned = {"pcu_cp": lambda: pcu.closest_points_on_mesh(points, v, f), **unsigned}
    # fcpw (the floor so far on every mesh), ours and igl_sd run next to each other
    signed = {"ours": lambda: ours.signed_distance(points),
              "igl_sd": lambda: igl.signed_distance(points, v, f),
              "fcpw_z": lambda: fc(z_sorted), "ours_wn": lambda: ours_wn.signed_distance(points),
              "tree": lambda: tree.closest_faces(points),
              "ours_tree": lambda: ours_tree.signed_distance(points)}
    runs, cpu = timings({**unsigned, **signed}, repeat)
    times = {k: float(t.min()) for k, t in runs.items()}
    floor_name = min(unsigned, key=times.get)
    paired = {"med ours/floor": float(np.median(runs["ours"] / runs[floor_name])),
              "med igl_sd/ours": float(np.median(runs["igl_sd"] / runs["ours"])),
              "cpu ours/floor": float(np.median(cpu["ours"] / cpu[floor_name])),
              "cpu igl_sd/ours": float(np.median(cpu["igl_sd"] / cpu["ours"])),
              "med ours_tree/floor": float(np.median(runs["ours_tree"] / runs[floor_name])),
              "med igl_sd/ours_tree": float(np.median(runs["igl_sd"] / runs["ours_tree"]))}
    res = ours.signed_distance(points)
    with_tree = ours_tree.signed_distance(points)
    fcpw_err = float((np.abs(res.distance) - np.abs(with_tree.distance)).max())
    # the hand's part labels of the faces each query picks: ties between faces of two parts
    changed = -1 if labels is None else \
        int((labels[res.face] != labels[with_tree.face]).any(axis=1).sum())
    # magnitude against igl's unsigned query; sign against its exact winding number (the
    # sign of igl.signed_distance's default type)
    unsigned_ref = np.sqrt(igl.point_mesh_squared_distance(points, v, f)[0])
    inside_ref = np.abs(igl.winding_number(v, f, points)) >= 0.5
    return dict(build_ms=build_ms, tree_build_ms=tree_build_ms, fcpw_err=fcpw_err, labels=changed,
                tree_flips=int((np.sign(with_tree.distance) != np.sign(res.distance)).sum()),
                floor_name=floor_name, floor=times[floor_name], **paired,
                method=res.method, max_diff=np.abs(np.abs(res.distance) - unsigned_ref).max(),
                sign_flips=int(((res.distance < 0) != inside_ref).sum()), **times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="timed runs per method, "
                        "interleaved, best kept (default 7)")
    args = parser.parse_args()
    hand_v, hand_f = hand_mesh()
    TriangleTree(hand_v, hand_f).closest_faces(hand_v[:4])   # numba's compiled code loaded
    hand_labels = face_part_labels(load_mano(resolve_mano_root(None), side="right"))
    rows = []
    for shape, n_obj in [(s, n) for s in ("torus", "blob") for n in (1000, 5000, 20000)]:
        obj_v, obj_f = object_mesh(shape, n_obj, hand_v)
        offset, scale = normalization(hand_v, obj_v)
        hv, ov = apply(hand_v, offset, scale), apply(obj_v, offset, scale)
        rng = rng_for(0, f"bench/sdf/{shape}/{n_obj}")
        points = np.concatenate([sdf_sample_points(hv, hand_f, rng)[0],
                                 sdf_sample_points(ov, obj_f, rng)[0]])
        if (shape, n_obj) == ("torus", 1000):
            hand_rows = (hv, hand_f, points)
            rows.append(("hand", len(hand_f), bench_mesh(hv, hand_f, points, args.repeat,
                                                         labels=hand_labels)))
        rows.append((f"{shape}{n_obj // 1000}k", len(obj_f),
                     bench_mesh(ov, obj_f, points, args.repeat)))
    print(f"40,000 points per query (normalised units), best of {args.repeat} rounds, "
          "milliseconds; ratios of the best times, then (med) medians of the per-round "
          "ratios and (cpu) the same in CPU time of all threads")
    cols = ["build", "fcpw", "igl_pmsd"] + (["pcu_cp"] if pcu else []) + \
        ["floor", "fcpw_z", "ours", "ours_wn", "igl_sd", "ours/fcpw_z", "ours/floor",
         "igl_sd/ours", "med o/f", "med i/o", "cpu o/f", "cpu i/o", "max|d-igl|", "flips_wn"]
    print(f"{'mesh':<9}{'faces':>7}" + "".join(f"{c:>12}" for c in cols))
    ok = {"best-of": True, "median": True}
    for name, n_faces, r in rows:
        ratio, speedup = r["ours"] / r["floor"], r["igl_sd"] / r["ours"]
        ok["best-of"] &= ratio <= 1.3 and speedup >= 4
        ok["median"] &= r["med ours/floor"] <= 1.3 and r["med igl_sd/ours"] >= 4
        vals = [r["build_ms"], r["fcpw"], r["igl_pmsd"]] + ([r["pcu_cp"]] if pcu else []) + \
            [r["floor"], r["fcpw_z"], r["ours"], r["ours_wn"], r["igl_sd"],
             r["ours"] / r["fcpw_z"], ratio, speedup, r["med ours/floor"],
             r["med igl_sd/ours"], r["cpu ours/floor"], r["cpu igl_sd/ours"]]
        print(f"{name:<9}{n_faces:>7}" + "".join(f"{x:>12.2f}" for x in vals)
              + f"{r['max_diff']:>12.1e}{r['sign_flips']:>12d}")
    print("\nthe exact closest-triangle tree (ms; ratios of the best times, med: medians of the "
          "per-round ratios)")
    tcols = ["t_build", "tree", "ours_tree", "tree/fcpw_z", "otree/floor", "igl/otree",
             "med ot/f", "med i/ot"]
    print(f"{'mesh':<9}{'faces':>7}" + "".join(f"{c:>12}" for c in tcols)
          + f"{'fcpw_err':>12}{'flips':>7}{'labels':>8}")
    ok_tree = True
    for name, n_faces, r in rows:
        ok_tree &= r["med ours_tree/floor"] <= 1.3 and r["med igl_sd/ours_tree"] >= 4
        vals = [r["tree_build_ms"], r["tree"], r["ours_tree"], r["tree"] / r["fcpw_z"],
                r["ours_tree"] / r["floor"], r["igl_sd"] / r["ours_tree"],
                r["med ours_tree/floor"], r["med igl_sd/ours_tree"]]
        print(f"{name:<9}{n_faces:>7}" + "".join(f"{x:>12.2f}" for x in vals)
              + f"{r['fcpw_err']:>12.1e}{r['tree_flips']:>7d}"
              + (f"{r['labels']:>8d}" if r["labels"] >= 0 else f"{'':>8}"))
    print("targets with the tree (medians: ours_tree <= 1.3 x floor, igl_sd >= 4 x ours_tree) "
          f"on every row: {'met' if ok_tree else 'NOT met'}; flips: signs differing from ours; "
          "labels: hand points whose MANO part label (of the picked face) differs from ours")
    print(f"floor library per row: {', '.join(r['floor_name'] for _, _, r in rows)}; "
          f"sign method per row: {', '.join(r['method'] for _, _, r in rows)}")
    print("targets (ours <= 1.3 x floor, igl_sd >= 4 x ours) on every row: "
          + "; ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in ok.items()))
    bench_double_sided(hand_v, hand_f)
    bench_threads(*hand_rows, args.repeat)
    return 0


def bench_threads(v, f, points, repeat) -> None:
    """Median wall time of fcpw's query: two halves in two threads vs one thread."""
    fc = FcpwUnsigned(v, f)
    halves = np.array_split(points, 2)
    with ThreadPoolExecutor(2) as pool:
        runs, _ = timings({"one thread": lambda: [fc(h) for h in halves],
                           "two threads": lambda: list(pool.map(fc, halves))}, repeat)
    print("\nfcpw query of the hand's points, median ms: "
          + ", ".join(f"{k} {np.median(t):.1f}" for k, t in runs.items()))
    # fcpw's own threads inside one call: CPU time of the process over wall time
    ratios = []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fc(points)
        ratios.append((time.process_time() - c0) / (time.perf_counter() - w0))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"one fcpw call on all of them: CPU time / wall time {np.median(ratios):.2f} (median), "
          f"on the {cores} core(s) this process may use")


def bench_double_sided(hand_v, hand_f) -> None:
    """Cost and ratios of the double-sided test against the resolution (reference: 400)."""
    sphere = trimesh.creation.icosphere(4)
    flipped = sphere.faces.copy()
    pick = rng_for(0, "bench/flip").random(len(flipped)) < 0.03
    flipped[pick] = flipped[pick][:, ::-1]
    cyl = trimesh.creation.cylinder(0.3, 1.5, sections=64)
    meshes = {"hand": (hand_v, hand_f), "sphere_3%flip": (sphere.vertices, flipped),
              "open_cyl": (cyl.vertices, cyl.faces[np.abs(cyl.triangles_center[:, 2]) < 0.7])}
    print("\ndouble-sided test, 100 views: seconds | back-pixel ratio | back-face ratio")
    print(f"{'mesh':<15}" + "".join(f"{'res ' + str(r):>26}" for r in (50, 100, 200, 400)))
    for name, (v, f) in meshes.items():
        cells = []
        for res in (50, 100, 200, 400):
            t0 = time.perf_counter()
            rep = double_sided_test(v, f, resolution=res)
            cells.append(f"{time.perf_counter() - t0:6.2f} {rep.back_pixel_ratio:8.4f} "
                         f"{rep.back_face_ratio:8.4f}")
        print(f"{name:<15}" + "".join(f"{c:>26}" for c in cells))


if __name__ == "__main__":
    raise SystemExit(main())
