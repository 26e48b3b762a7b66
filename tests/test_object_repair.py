"""Object repair (hoprep.geometry.repair) on ShapeNet-like defects whose truth is known.

tests/pathologies.py builds each defect over analytic polytopes; for each case and mode the
test counts whether the model is accepted (the double-sided test, run again after the
repair), the sign agreement with the stated solid on near-surface points (|d| < 0.01) and on
far points, and the largest distance error against that solid's exact signed distance.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from hoprep.errors import InputError
from hoprep.geometry import MeshDistance, checks
from hoprep.geometry.repair import (EPSILON, ORIENT, SOLID, RepairOptions, build_solid, orient)
from hoprep.geometry.sampling import sdf_sample_points

sys.path.insert(0, str(Path(__file__).parent))
import pathologies  # noqa: E402

#: Cases the reference test already accepts after the pipeline's cleaning.
ACCEPTED_BY_NONE = {"flipped_closed_parts"}


@pytest.fixture(scope="module")
def cases():
    out = {}
    for case in pathologies.all_cases(seed=0):
        v, f, _ = checks.clean_mesh(case.vertices, case.faces)   # as the pipeline does
        pts, _ = sdf_sample_points(v, f, np.random.default_rng(1), n_total=20000)
        out[case.name] = (case, v, f, pts)
    return out


def _agreement(d, truth):
    near = np.abs(truth) < 0.01
    return (float((np.sign(d[near]) == np.sign(truth[near])).mean()),
            float((np.sign(d[~near]) == np.sign(truth[~near])).mean()))


@pytest.mark.parametrize("index", range(len(pathologies.CASES)),
                         ids=[make.__name__ for make in pathologies.CASES])
def test_pathology_targets(cases, index):
    case, v, f, pts = list(cases.values())[index]
    assert checks.double_sided_test(v, f).passed == (case.name in ACCEPTED_BY_NONE)
    # orient: every orientation-only case accepted, every sign right off the surface
    o = orient(v, f)
    accepted = checks.double_sided_test(v, o.faces).passed
    if case.orientation_only:
        assert accepted
        d = MeshDistance(v, o.faces).signed_distance(pts).distance
        truth = case.truth(pts, ORIENT, EPSILON)
        assert _agreement(d, truth)[1] == 1.0
    # solid: every case accepted, >= 99.5% / 99.99% signs, distances within 1e-6
    proxy = build_solid(v, f, EPSILON, oriented=o)
    check = proxy.check(v, f, lambda pv, pf: checks.double_sided_test(pv, pf))
    assert check["passed"], check["reason"]
    d = proxy.signed_distance(pts)
    truth = case.truth(pts, SOLID, EPSILON)
    near, far = _agreement(d, truth)
    assert near >= 0.995 and far >= 0.9999, (near, far)
    assert np.abs(d - truth).max() <= 1e-6
    # the record says what the solid is
    rec = proxy.record
    assert rec.method == SOLID and rec.flipped_faces == int(o.flipped.sum())
    if case.kind in ("sheet", "soup"):
        assert rec.epsilon == EPSILON and rec.hausdorff == EPSILON and rec.closed_parts == 0
    else:
        assert rec.epsilon == 0.0 and rec.hausdorff < 1e-9 and rec.sheet_faces == 0


def test_sheet_cases_are_not_orientation_only(cases):
    """An open bowl and an open can stay rejected by ``orient``: their inside shows."""
    for name in ("bowl_sheet", "open_can"):
        _, v, f, _ = cases[name]
        assert not checks.double_sided_test(v, orient(v, f).faces).passed


def test_orient_only_reverses_faces(cases):
    case, v, f, _ = cases["soup_2000"]
    o = orient(v, f)
    same = (o.faces == f).all(axis=1)
    reversed_ = (o.faces == f[:, ::-1]).all(axis=1)
    assert (same ^ reversed_).all() and (reversed_ == o.flipped).all()
    assert o.flipped.sum() > 1000       # about half of the 2,000 parts came inside out


def test_solid_drops_interior_faces(cases):
    _, v, f, _ = cases["interior_faces"]
    proxy = build_solid(v, f)
    assert proxy.record.dropped_faces == 2 and proxy.record.closed_parts == 1


def test_solid_field_is_continuous_across_a_sheet(cases):
    """1-Lipschitz: two points on either side of the bowl's sheet, 1e-4 apart."""
    _, v, f, _ = cases["bowl_sheet"]
    proxy = build_solid(v, f)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2000, 3)) * 0.3
    b = a + rng.normal(size=a.shape) * 1e-4
    gap = np.linalg.norm(a - b, axis=1)
    assert (np.abs(proxy.signed_distance(a) - proxy.signed_distance(b)) <= gap * (1 + 1e-9)).all()


def test_solid_soup_encloses_its_volume(cases):
    """Deep inside the 2,000-part soup the field is the depth plus eps; outside udf - eps."""
    case, v, f, _ = cases["soup_2000"]
    proxy = build_solid(v, f)
    assert proxy.record.enclosed
    centre = proxy.signed_distance([[0.0, 0.0, 0.0], [0.0, 0.0, 0.9]])
    depth = pathologies.udf(v, f, np.zeros((1, 3)))[0]
    assert depth > 0.59 and centre[0] == pytest.approx(-(depth + EPSILON), abs=1e-12)
    assert centre[1] > 0


def test_check_rejects_a_union_off_the_original(cases):
    """The union must lie on the original surface: against a mesh moved by 3 eps it fails."""
    _, v, f, _ = cases["bottle_overlap"]
    proxy = build_solid(v, f)
    ok = proxy.check(v, f)
    moved = proxy.check(v + [3 * EPSILON, 0, 0], f)
    assert ok["passed"] and not moved["passed"]
    assert "strays" in moved["reason"] and moved["union_distance"] >= 2 * EPSILON


def test_options_vocabulary():
    assert RepairOptions().method == "none" and not RepairOptions().repairs
    assert RepairOptions("solid").repairs
    with pytest.raises(InputError, match="none, orient, solid"):
        RepairOptions("fill")
    with pytest.raises(InputError):
        RepairOptions("solid", epsilon=0.0)


# --------------------------------------------------------------------------- build-sdf-samples

from hoprep.pipeline import CheckOptions, build_sdf_samples, checking  # noqa: E402
from hoprep.pipeline.config import BuildOptions  # noqa: E402
from hoprep.store import SampleStore, pair_paths, read_norm_file, read_sample_file  # noqa: E402

COARSE = CheckOptions(num_views=12, resolution=32)


def _replace_model(root, sid, make, split="train"):
    """Write ``make(vertices, faces)`` over the ShapeNet model of pair ``sid``."""
    import trimesh

    from hoprep.datasets import open_dataset

    ds = open_dataset("obman", root, split, check_images=False)
    path = next(root.glob(f"ShapeNetCore.v2/*/{ds.read(sid).extra['sample_id']}/models/*.obj"))
    mesh = trimesh.load(path, process=False, force="mesh")
    v, f = make(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def _bowl_like(v, f):
    """A single-sheet bowl of the model's size (open hemisphere, one layer)."""
    import trimesh

    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    radius = 0.5 * float(np.ptp(v, axis=0).max())
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    keep = sphere.triangles_center[:, 1] < 0
    return np.asarray(sphere.vertices) + centre, np.asarray(sphere.faces[keep])


@pytest.fixture(scope="module")
def runs(tmp_path_factory, mano_root):
    """One synthetic root (2 object models), its first model made a bowl sheet; built with
    each repair mode."""
    from hoprep.datasets import open_dataset
    from hoprep.synth.obman import generate

    root = tmp_path_factory.mktemp("repair_root")
    generate(root, num=8, seed=1, workers=1, mano_root=mano_root, num_objects=2, progress=False)
    ds = open_dataset("obman", root, "train", check_images=False)
    ids = ds.ids()
    model = {i: ds.read(i).extra["sample_id"] for i in ids}
    _replace_model(root, ids[0], _bowl_like)
    bowl_ids = sorted(i for i in ids if model[i] == model[ids[0]])
    out = {}
    for mode in ("none", "orient", "solid"):
        o = tmp_path_factory.mktemp(f"repair_{mode}")
        s = build_sdf_samples("obman", root, "train", o, num_samples=400, mano_root=mano_root,
                              progress=False, checks=COARSE, object_repair=mode)
        out[mode] = (o, s)
    return root, ids, bowl_ids, out


def test_none_rejects_and_says_what_would_recover(runs):
    from cli.hoprep_commands.build_sdf_samples import repair_lines

    _, ids, bowl, out = runs
    o, s = out["none"]
    assert s["rejected"] == {i: checking.DOUBLE_SIDED for i in bowl}
    assert "object_repair" not in s["metadata"]
    ann = json.loads((o / "obman_train.json").read_text())["annotations"]
    assert len(ann) == len(ids) - len(bowl) and not any("object_repair" in a for a in ann)
    (line,) = repair_lines(s)
    assert f"{len(bowl)} pair(s)" in line and "--object-repair solid" in line


def test_none_keeps_the_fingerprint_and_metadata():
    """``none`` adds nothing to the options' fingerprint or metadata (resume markers of runs
    without the option stay valid; the store and summary metadata are unchanged)."""
    import dataclasses
    import hashlib

    import hoprep

    opts = BuildOptions("obman", "root", "train", "out")
    d = dataclasses.asdict(opts)
    for key in ("out", "lmdb", "object_repair"):
        d.pop(key)
    d["root"] = os.path.realpath("root")   # path options enter resolved
    d["version"] = hoprep.__version__
    old = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()
    assert opts.fingerprint() == old and "object_repair" not in opts.metadata()
    solid = dataclasses.replace(opts, object_repair=RepairOptions("solid"))
    assert solid.fingerprint() != old and solid.metadata()["object_repair"]["method"] == "solid"


def test_orient_cannot_recover_a_sheet_and_says_why(runs):
    _, _, bowl, out = runs
    _, s = out["orient"]
    assert s["rejected"] == {i: checking.REPAIR_FAILED for i in bowl}
    msg = s["rejected_details"][bowl[0]]["message"]
    assert "--object-repair orient failed its checks" in msg and "from the back" in msg
    assert s["metadata"]["object_repair"]["failed"] == len(bowl)


def test_solid_recovers_the_sheet_with_its_record(runs):
    from hoprep.datasets import open_dataset
    from hoprep.geometry import clean_mesh

    root, ids, bowl, out = runs
    o, s = out["solid"]
    assert s["counts"]["ok"] == len(ids) and not s["rejected"]
    rep = s["metadata"]["object_repair"]
    assert rep["pairs"] == {"solid": len(bowl)} and sorted(rep["records"]) == bowl
    ann = {a["file_name"]: a for a in json.loads((o / "obman_train.json").read_text())["annotations"]}
    for sid in ids:
        assert ("object_repair" in ann[sid]) == (sid in bowl)
    record = ann[bowl[0]]["object_repair"]
    assert record["method"] == "solid" and record["sheet_faces"] > 0 and not record["enclosed"]
    assert record["epsilon_m"] == pytest.approx(record["hausdorff_m"]) and record["epsilon_m"] > 0
    assert any("object mesh repaired (--object-repair solid)" in w for w in s["warnings"][bowl[0]])
    with SampleStore(o / "hoprep" / "obman_train" / "sdf_train.h5") as store:
        assert store.metadata["object_repair"]["records"][bowl[0]] == record
    # the samples are the eps-shell's field: udf to the sheet minus eps, in the pair's frame
    ds = open_dataset("obman", root, "train", check_images=False)
    for sid in bowl:
        rec = ds.read(sid)
        v, f, _ = clean_mesh(rec.obj_verts, rec.obj_faces)
        offset, scale = read_norm_file(pair_paths(o / "data" / "train", sid)["norm"])
        samples = read_sample_file(pair_paths(o / "data" / "train", sid)["obj"])
        rows = np.concatenate([samples["pos"], samples["neg"]])
        v_n = (v + offset) * scale[0]
        eps = ann[sid]["object_repair"]["epsilon_m"] * scale[0]
        expected = pathologies.udf(v_n, f, rows[:, :3].astype(np.float64)) - eps
        assert np.abs(rows[:, 3] - expected).max() < 2e-6


def test_unrepaired_pairs_are_byte_identical_across_modes(runs):
    _, ids, bowl, out = runs
    for sid in sorted(set(ids) - set(bowl)):
        for mesh in ("hand", "obj", "norm"):
            a = pair_paths(out["none"][0] / "data" / "train", sid)[mesh].read_bytes()
            for mode in ("orient", "solid"):
                assert pair_paths(out[mode][0] / "data" / "train", sid)[mesh].read_bytes() == a


# --------------------------------------------------------------------------- export-gt, hoeval


def test_export_gt_writes_the_solid_and_hoeval_tests_inside_it(tmp_path, mano_root):
    from hoeval.io import load_gt_sample, read_gt_index
    from hoeval.metrics.conventions import for_protocol
    from hoeval.metrics.sample import SampleContext
    from hoeval.score import gt_provenance
    from hoprep.datasets import open_dataset
    from hoprep.datasets.export import export_ground_truth
    from hoprep.synth.obman import generate

    root = tmp_path / "root"
    generate(root, num=8, seed=1, workers=1, mano_root=mano_root, num_objects=2, progress=False)
    ds = open_dataset("obman", root, "test", check_images=False, mano_root=str(mano_root))
    ids = ds.ids()
    model = {i: ds.read(i).extra["sample_id"] for i in ids}
    _replace_model(root, ids[0], _bowl_like, split="test")
    bowl = sorted(i for i in ids if model[i] == model[ids[0]])
    plain = export_ground_truth(ds, tmp_path / "plain", progress=False)
    ds = open_dataset("obman", root, "test", check_images=False, mano_root=str(mano_root))
    info = export_ground_truth(ds, tmp_path / "gt", progress=False, object_repair=RepairOptions("solid"))
    assert "mesh_obj_solid" not in plain and "object_repair" not in plain
    assert info["object_repair"]["pairs"] == {"solid": len(bowl)}
    index = read_gt_index(tmp_path / "gt")
    for sid in ids:
        gt = load_gt_sample(index, sid)
        assert (gt.obj_solid is not None) == (sid in bowl)
        assert ("object_repair" in index.annotations[sid]) == (sid in bowl)
    gt = load_gt_sample(index, bowl[0])
    ctx = SampleContext(bowl[0], gt, gt, for_protocol("gsdf"))
    assert len(ctx.inside_test("gt", "obj").vertices) == len(gt.obj_solid.vertices)
    assert len(ctx.mesh("gt", "obj").vertices) == len(gt.obj.vertices)   # surfaces: the original
    # inside the eps-shell (half eps off the sheet) is inside the solid
    rec = index.annotations[bowl[0]]["object_repair"]
    v, f = gt.obj.vertices, gt.obj.faces
    from hoprep.geometry import face_normals
    n = face_normals(v, f)[0]
    probe = v[f].mean(axis=1) + 0.5 * rec["epsilon_m"] * n
    assert ctx.inside("gt", "obj", probe).mean() > 0.95
    assert gt_provenance(index.root)["object_repair"]["method"] == "solid"
