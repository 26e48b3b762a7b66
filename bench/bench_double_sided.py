"""Agreement of the per-object and staged double-sided tests with the per-pair test they replace.

Object: the per-pair test (the cleaned object normalised with its pair, 100 views from fixed
directions) against the per-object test (the cleaned model normalised on its own in its rest
frame, ``hoprep.pipeline.object_cache``), on the synthetic benchmark's pairs and on bad
meshes put into pairs at random poses and scales (0.9-1.1): *flipped* (a triangle soup, every
face its own component, a third of the faces reversed, so that cleaning cannot repair it;
and soups with 1-6 % reversed, near the thresholds),
*open* (a hemisphere, an open box, an open cylinder) and *double-sided* (an open sheet and its
reversed copy 1e-4 apart, as thin parts are modelled). Hand: the staged test
(``hoprep.geometry.double_sided``) against the full test and the reference's 400 x 400, on
the benchmark's hands, on inverted hands (closed, every face reversed) and on hands with one
finger's faces reversed. Prints decisions, agreement counts and the largest ratio gaps.

    python bench/bench_double_sided.py --pairs 30 --poses 6
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import trimesh


def _soup(mesh: trimesh.Trimesh, rng: np.random.Generator, share: float = 1 / 3
          ) -> tuple[np.ndarray, np.ndarray]:
    faces = np.asarray(mesh.faces)
    verts = np.asarray(mesh.vertices)[faces].reshape(-1, 3) * (1 + 1e-9 * np.arange(3 * len(faces)))[:, None]
    soup = np.arange(3 * len(faces)).reshape(-1, 3)
    flip = rng.random(len(soup)) < share
    soup[flip] = soup[flip][:, ::-1]
    return verts, soup


def _bad_meshes(rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    sphere = trimesh.creation.icosphere(3, radius=0.05)
    keep = sphere.triangles_center[:, 2] > 0
    hemi = trimesh.Trimesh(sphere.vertices, sphere.faces[keep])
    box = trimesh.creation.box(extents=(0.08, 0.06, 0.05))
    open_box = trimesh.Trimesh(box.vertices, box.faces[box.face_normals[:, 2] < 0.5])
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    open_cyl = trimesh.Trimesh(cyl.vertices, cyl.faces[np.abs(cyl.face_normals[:, 2]) < 0.5])
    sheet = hemi.copy()
    back = np.asarray(sheet.vertices) - 1e-4 * np.asarray(sheet.vertex_normals)
    two = (np.concatenate([sheet.vertices, back]),
           np.concatenate([sheet.faces, sheet.faces[:, ::-1] + len(sheet.vertices)]))
    return {"flipped soup (sphere)": _soup(sphere, rng), "flipped soup (box)": _soup(box.subdivide().subdivide(), rng),
            **{f"soup, {p:.0%} reversed": _soup(sphere, rng, p) for p in (0.01, 0.02, 0.04, 0.06)},
            "open hemisphere": (hemi.vertices, hemi.faces), "open box": (open_box.vertices, open_box.faces),
            "open cylinder": (open_cyl.vertices, open_cyl.faces), "double-sided sheet": two}


def _object_cases(root: Path, mano: Path, poses: int, rng: np.random.Generator):
    """(group, hand verts, hand faces, object verts, object faces, obj_transform) per case."""
    from hoprep.datasets import open_dataset

    ds = open_dataset("obman", root, "train", mano_root=mano)
    records = [ds.read(i) for i in ds.ids()]
    for r in records:
        yield "synthetic benchmark", r.hand_verts, r.hand_faces, r.obj_verts, r.obj_faces, r.obj_transform
    for name, (v, f) in _bad_meshes(rng).items():
        for k in range(poses):
            r = records[k % len(records)]
            rot = trimesh.transformations.random_rotation_matrix(rng.random(3))
            scale = rng.uniform(0.9, 1.1)
            m = rot.copy()
            m[:3, 3] = r.obj_transform[:3, 3]
            yield name, r.hand_verts, r.hand_faces, (scale * np.asarray(v)) @ rot[:3, :3].T + m[:3, 3], \
                np.asarray(f), m


def _objects(args, root: Path, mano: Path) -> None:
    from hoprep.geometry import checks
    from hoprep.geometry.similarity import model_frame
    from hoprep.pipeline import stages

    rows: dict[str, list] = {}
    for group, hv, hf, ov, of, m in _object_cases(root, mano, args.poses, np.random.default_rng(0)):
        model = model_frame(ov, m)
        mv, mf, _ = checks.clean_mesh(model, of)
        cv, cf, _ = checks.clean_mesh(ov, of)
        pair = stages.normalise_pair(hv, hf, cv, cf)
        old = checks.double_sided_test(pair.obj_verts, pair.obj_faces, normalize=False)
        new = checks.double_sided_test(mv, mf, normalize=True)
        rows.setdefault(group, []).append((old, new))
    print("object double-sided test: per-pair frame (previous) vs model frame (per-object)")
    print(f"{'meshes':>22} {'cases':>5} {'agree':>5} {'rej prev':>8} {'rej new':>7} "
          f"{'max |d pixel|':>13} {'max |d face|':>12}")
    total = agree = 0
    for group, pairs in rows.items():
        same = sum(o.passed == n.passed for o, n in pairs)
        total, agree = total + len(pairs), agree + same
        print(f"{group:>22} {len(pairs):>5} {same:>5} {sum(not o.passed for o, _ in pairs):>8} "
              f"{sum(not n.passed for _, n in pairs):>7} "
              f"{max(abs(o.back_pixel_ratio - n.back_pixel_ratio) for o, n in pairs):>13.4f} "
              f"{max(abs(o.back_face_ratio - n.back_face_ratio) for o, n in pairs):>12.4f}")
    print(f"{'all':>22} {total:>5} {agree:>5} ({agree / total:.1%} agree)")


def _hands(args, root: Path, mano: Path) -> None:
    from hoprep.datasets import open_dataset
    from hoprep.geometry import checks
    from hoprep.geometry.double_sided import staged_double_sided_test
    from hoprep.mano import face_part_labels, load_mano, resolve_mano_root
    from hoprep.pipeline import stages

    ds = open_dataset("obman", root, "train", mano_root=mano)
    labels = face_part_labels(load_mano(resolve_mano_root(str(mano)), side="right"))
    index_finger = labels[:, 0] == np.unique(labels[:, 0])[2]
    print("\nhand double-sided test: staged (coarse 100 x 25^2 first) vs full (100 x 100^2) "
          "and the reference's 400 x 400")
    print(f"{'hand':>24} {'closed':>6} {'staged':>14} {'full':>14} {'400x400':>14} {'same':>4}")
    for k, sid in enumerate(ds.ids()[:args.hands]):
        r = ds.read(sid)
        for kind in ("posed", "inverted", "finger reversed"):
            f = np.asarray(r.hand_faces).copy()
            if kind == "inverted":
                f = f[:, ::-1]
            elif kind == "finger reversed":
                f[index_finger] = f[index_finger][:, ::-1]
            rep = checks.check_mesh(r.hand_verts, f)
            pair = stages.normalise_pair(r.hand_verts, f, r.obj_verts, r.obj_faces)
            closed = rep.watertight and rep.winding_consistent
            staged = staged_double_sided_test(pair.hand_verts, f, closed=closed, normalize=False)
            full = checks.double_sided_test(pair.hand_verts, f, normalize=False)
            ref = checks.double_sided_test(pair.hand_verts, f, resolution=400, normalize=False) \
                if kind == "posed" or k == 0 else None
            cell = lambda x: "-" if x is None else f"{x.back_pixel_ratio:.4f}/{x.back_face_ratio:.4f}"  # noqa: E731
            print(f"{sid + ' ' + kind:>24} {str(closed):>6} {cell(staged):>14} {cell(full):>14} "
                  f"{cell(ref):>14} {str(staged.passed == full.passed):>4}"
                  + ("" if staged.resolution == 25 else " (full test ran)"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=30, help="synthetic pairs generated (default 30)")
    parser.add_argument("--poses", type=int, default=6, help="poses of each bad mesh (default 6)")
    parser.add_argument("--hands", type=int, default=6, help="hands tested (default 6)")
    args = parser.parse_args(argv)

    from hoprep.mano.standin import write_standin
    from hoprep.synth.obman import generate

    with tempfile.TemporaryDirectory(prefix="bench_double_sided_") as tmp:
        tmp = Path(tmp)
        write_standin(tmp / "mano")
        generate(tmp / "obman", num=args.pairs, seed=0, workers=1, mano_root=tmp / "mano",
                 progress=False)
        _objects(args, tmp / "obman", tmp / "mano")
        _hands(args, tmp / "obman", tmp / "mano")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
