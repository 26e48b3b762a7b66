"""The per-object cache of build-sdf-samples: hits and misses, atomic and concurrent writes,
the disk bound, and samples equal to the per-pair path's."""

from __future__ import annotations

import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
import trimesh

from hoprep.datasets import open_dataset
from hoprep.geometry import checks
from hoprep.geometry.similarity import model_frame
from hoprep.pipeline import build_sdf_samples, task as task_module
from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions, output_paths
from hoprep.pipeline.object_cache import ObjectCache, cache_dir, disk_usage
from hoprep.pipeline.task import PairTask
from hoprep.store import pair_paths

CHECKS = CheckOptions(num_views=8, resolution=24)


@pytest.fixture(scope="module")
def reused(tmp_path_factory, mano_root):
    """A synthetic ObMan root whose 7 train pairs share 2 object models."""
    from hoprep.synth.obman import generate

    root = tmp_path_factory.mktemp("obman_reused")
    generate(root, num=10, seed=1, workers=1, mano_root=mano_root, num_objects=2, progress=False)
    return root


def _records(root, mano_root):
    ds = open_dataset("obman", root, "train", mano_root=mano_root)
    return [ds.read(i) for i in ds.ids()]


def _pose(verts: np.ndarray, seed: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The model moved by a random rotation, rescaled and translated; (vertices, transform)."""
    rot = trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))
    m = rot.copy()
    m[:3, 3] = [0.1, -0.05, 0.6]
    return (scale * verts) @ rot[:3, :3].T + m[:3, 3], m


def test_model_frame_is_the_same_for_posed_and_rescaled_copies():
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    v = np.asarray(box.vertices) + [0.01, 0.02, 0.0]
    (a, ma), (b, mb) = _pose(v, 0, 1.0), _pose(v, 1, 1.7)
    ya, yb = model_frame(a, ma), model_frame(b, mb)
    assert np.abs(ya - yb).max() < 1e-12
    assert np.isclose(np.linalg.norm(ya, axis=1).max(), 1 / 1.03)
    with pytest.raises(Exception, match="rigid"):
        model_frame(a, np.diag([2.0, 1, 1, 1]))


def test_miss_then_memory_then_disk_hit_equal_to_clean_mesh(tmp_path):
    sphere = trimesh.creation.icosphere(2)
    v0, f = np.asarray(sphere.vertices) * 0.05, np.asarray(sphere.faces)
    f = np.concatenate([f, f[:3]])  # duplicate faces: cleaning has something to report
    d = cache_dir(tmp_path)
    cache = ObjectCache(d, CHECKS)
    results = []
    for seed, (cache_now, expect) in enumerate([(cache, "object_build"), (cache, None),
                                                (ObjectCache(d, CHECKS), "object_load")]):
        v, m = _pose(v0, seed, 1.0 + 0.1 * seed)
        timings: dict[str, float] = {}
        handle = cache_now.handle(_Pose(m), timings)
        got = handle.clean(v, f)
        want = checks.clean_mesh(v, f)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        assert got[2] == want[2] and got[2].duplicate_faces == 3
        stages = {k for k in timings if k.startswith("object_")}
        assert stages == ({expect} if expect == "object_build" else
                          set() if expect is None else {"object_load"}), stages
        results.append(handle.double_sided(None, None))
    assert results[0] == results[1] == results[2] and results[0].passed
    assert disk_usage(tmp_path)["entries"] == 1
    assert not list(d.glob("*/.*"))   # no temporary file left behind


def test_models_with_equal_faces_get_their_own_entries(tmp_path):
    sphere = trimesh.creation.icosphere(2)
    f = np.asarray(sphere.faces)
    round_v = np.asarray(sphere.vertices) * 0.05
    flat_v = round_v * [1.0, 1.0, 0.3]   # same faces, another shape
    cache = ObjectCache(tmp_path, CHECKS)
    for v in (round_v, flat_v, round_v, flat_v):
        timings: dict[str, float] = {}
        cache.handle(_Pose(np.eye(4)), timings).clean(v, f)
    assert len(list(tmp_path.glob("*/*.npz"))) == 2
    # from disk too, each finds its own
    fresh = ObjectCache(tmp_path, CHECKS)
    for v in (flat_v, round_v):
        timings = {}
        got = fresh.handle(_Pose(np.eye(4)), timings).clean(v, f)
        assert "object_build" not in timings and np.array_equal(got[0], checks.clean_mesh(v, f)[0])


def test_unreadable_entry_is_rebuilt_and_rewritten(tmp_path):
    sphere = trimesh.creation.icosphere(1)
    v, f = np.asarray(sphere.vertices) * 0.05, np.asarray(sphere.faces)
    ObjectCache(tmp_path, CHECKS).handle(_Pose(np.eye(4)), {}).clean(v, f)
    (path,) = tmp_path.glob("*/*.npz")
    path.write_bytes(b"half a file")   # e.g. a copy interrupted by hand
    timings: dict[str, float] = {}
    got = ObjectCache(tmp_path, CHECKS).handle(_Pose(np.eye(4)), timings).clean(v, f)
    assert "object_build" in timings and np.array_equal(got[1], checks.clean_mesh(v, f)[1])
    assert len(list(tmp_path.glob("*/*.npz"))) == 1 and np.load(path)["faces"].shape == f.shape


def _clean_in_process(args):
    directory, seed = args
    sphere = trimesh.creation.icosphere(3)
    v, m = _pose(np.asarray(sphere.vertices) * 0.05, seed, 1.0)
    out = ObjectCache(directory, CHECKS).handle(_Pose(m), {}).clean(v, np.asarray(sphere.faces))
    return out[1], dataclasses.asdict(out[2])


def test_concurrent_writers_of_one_entry(tmp_path):
    with ProcessPoolExecutor(4, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(_clean_in_process, [(tmp_path, s) for s in range(4)]))
    assert all(np.array_equal(r[0], results[0][0]) and r[1] == results[0][1] for r in results)
    files = list(tmp_path.glob("*/*"))
    assert len(files) == 1 and files[0].suffix == ".npz"   # one entry, no temporary file
    faces, _ = _clean_in_process((tmp_path, 9))
    assert np.array_equal(faces, results[0][0])


def test_disk_use_stays_under_the_bound(tmp_path):
    cache = ObjectCache(cache_dir(tmp_path), CHECKS, max_bytes=30_000)
    for k in range(6):
        sphere = trimesh.creation.icosphere(2)
        v = np.asarray(sphere.vertices) * (0.05 * (1 + 0.2 * k)) * [1, 1, 1 - 0.1 * k]
        cache.handle(_Pose(np.eye(4)), {}).clean(v, np.asarray(sphere.faces))
    usage = disk_usage(tmp_path, 30_000)
    assert 0 < usage["bytes"] <= 30_000 and 0 < usage["entries"] < 6


def test_samples_equal_with_and_without_the_cache(reused, mano_root, tmp_path):
    ids = open_dataset("obman", reused, "train", mano_root=mano_root).ids()
    sampling = SamplingOptions(num_samples=1500)
    outs = {}
    for name, per_object in (("previous", False), ("cold", True), ("warm", True)):
        task_module._OBJECTS.clear()
        out = tmp_path / ("cached" if name == "warm" else name)   # warm: the cold run's disk cache
        opts = BuildOptions("obman", str(reused), "train", str(out), mano_root=str(mano_root),
                            sampling=sampling, checks=CHECKS)
        task = PairTask(opts, per_object=per_object)
        outs[name] = (out, [task(i) for i in ids])
        if name == "cold":
            (tmp_path / "cold").rename(tmp_path / "cached")
            outs[name] = (tmp_path / "cached", outs[name][1])
    builds = sum("object_build" in o.timings for o in outs["cold"][1])
    assert builds == 2 and not any("object_build" in o.timings for o in outs["warm"][1])
    for name in ("cold", "warm"):
        for a, b in zip(outs["previous"][1], outs[name][1]):
            assert (a.status, a.reason, a.warnings) == (b.status, b.reason, b.warnings)
            if a.status != "ok":
                continue
            assert a.info["checks"]["obj"] == b.info["checks"]["obj"]
            for mesh in ("hand", "obj", "norm"):
                za = np.load(pair_paths(_sdf_root(outs["previous"][0]), a.id)[mesh])
                zb = np.load(pair_paths(_sdf_root(outs[name][0]), a.id)[mesh])
                assert za.files == zb.files
                for key in za.files:
                    _assert_same_samples(za[key], zb[key], key, (name, a.id, mesh, key))


def _assert_same_samples(a, b, key, where):
    """Same points, labels and signs; signed distances within 1e-7 before the files' float32
    rounding (the per-object path's object distances are the exact float64 minimum, the
    per-pair path's fcpw's float32 pick): within 1e-7 plus one float32 step in the files."""
    if key in ("pos", "neg"):
        assert np.array_equal(a[:, :3], b[:, :3]), where
        a, b = a[:, 3], b[:, 3]
    elif not key.endswith("_other") or key.startswith("lab"):
        assert np.array_equal(a, b), where
        return
    assert np.array_equal(np.sign(a), np.sign(b)), where
    assert (np.abs(a.astype(float) - b) <= 1e-7 + np.spacing(np.abs(a))).all(), where


def _sdf_root(out):
    return output_paths(out, "train", "obman")["sdf_root"]


def test_run_summary_reports_the_cache(reused, mano_root, tmp_path):
    summary = build_sdf_samples("obman", reused, "train", tmp_path, num_samples=500,
                                mano_root=mano_root, checks=CHECKS, progress=False)
    usage = summary["object_cache"]
    assert usage["entries"] == 2 and usage["bytes"] > 0
    assert usage == disk_usage(tmp_path) and cache_dir(tmp_path).is_dir()
    assert summary["timings_s"]["object_build"]["count"] == 2


@dataclasses.dataclass
class _Pose:
    """The one field of a Record the cache reads."""

    obj_transform: np.ndarray


def test_open_model_signs_from_the_model_frame_winding_number_equal_the_pair_ones():
    # a model with holes, shown in two poses: the second pair's signs come from the model's
    # hierarchy (mapped points) and equal those of a structure built on the pair alone
    from hoprep.geometry import normalize
    from hoprep.geometry.sdf import MeshDistance
    from hoprep.pipeline.object_cache import ObjectHandle

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    faces = np.delete(sphere.faces, [0, 5, 90], axis=0)
    cache = ObjectCache(None, CHECKS)
    pts = np.random.default_rng(5).normal(size=(2000, 3)) * 0.5
    for seed, scale in ((0, 1.0), (1, 1.3)):
        verts, m = _pose(sphere.vertices, seed, scale)
        handle = ObjectHandle(cache, m, {})
        v, f, _ = handle.clean(verts, faces)
        offset, s = normalize.normalization(v, v)
        vn = normalize.apply(v, offset, s)
        md = handle.distance(vn, f, offset, s)
        assert md._winding_guess is not None
        expected = MeshDistance(vn, f).signed_distance(pts).distance
        got = md.signed_distance(pts).distance
        assert np.array_equal(np.sign(got), np.sign(expected))
        assert np.abs(got - expected).max() < 1e-7   # exact closest triangle vs fcpw's pick
    assert handle.entry.winding is not None and handle.entry.tree_shape is not None


def test_only_the_warm_entries_keep_their_welding_and_hierarchy():
    from hoprep.geometry.sdf import MeshDistance
    from hoprep.pipeline.object_cache import WARM_ENTRIES, _Entry

    box = trimesh.creation.box()
    md = MeshDistance(box.vertices, box.faces)
    cache = ObjectCache(None, CHECKS)
    entries = []
    for k in range(WARM_ENTRIES + 3):
        e = _Entry(box.vertices.astype(np.float32), np.arange(len(box.vertices)),
                   np.asarray(box.faces), {}, None, None, topology=md.topology)
        e.winding_number()
        e.triangle_tree_shape()
        cache._remember((f"key{k}", 0), e)
        entries.append(e)
    warm = [e.topology is not None and e.winding is not None and e.tree_shape is not None
            for e in entries]
    assert warm == [False] * 3 + [True] * WARM_ENTRIES
    assert all(e.topology is e.winding is e.tree_shape is None for e in entries[:3])


def test_run_order_groups_pairs_by_object_model(reused, mano_root, tmp_path):
    opts = BuildOptions("obman", str(reused), "train", str(tmp_path), mano_root=str(mano_root))
    ids = open_dataset("obman", reused, "train", mano_root=mano_root).ids()
    models = {r.id: r.extra["obj_path"] for r in _records(reused, mano_root)}
    assert len(set(models.values())) == 2
    groups = PairTask(opts).order(ids)
    # one group per model, in id order within it, every id once
    assert len(groups) == 2 and sorted(i for g in groups for i in g) == sorted(ids)
    for group in groups:
        assert len({models[i] for i in group}) == 1 and group == sorted(group)
    # the per-pair path runs ids one by one; a broken meta goes to a first group of its own
    assert PairTask(opts, per_object=False).order(ids) == [[i] for i in ids]
    (reused / "train" / "meta" / f"{ids[-1]}.pkl").rename(tmp_path / "moved.pkl")
    try:
        task_module._DATASETS.clear()
        assert PairTask(opts).order(ids)[0] == [ids[-1]]
    finally:
        (tmp_path / "moved.pkl").rename(reused / "train" / "meta" / f"{ids[-1]}.pkl")


def test_the_cache_folder_is_not_rescanned_on_every_write(tmp_path, monkeypatch):
    from hoprep.pipeline import object_cache

    scans = []
    real = object_cache._evict
    monkeypatch.setattr(object_cache, "_evict", lambda d, m: scans.append(1) or real(d, m))
    cache = ObjectCache(cache_dir(tmp_path), CHECKS)
    sphere = trimesh.creation.icosphere(1)
    v = np.asarray(sphere.vertices) * 0.05
    # the same sphere with its faces in another order: another key, so another entry
    faces = [np.roll(np.asarray(sphere.faces), k, axis=0) for k in range(6)]
    for f in faces[:5]:
        cache.handle(_Pose(np.eye(4)), {}).clean(v, f)
    assert disk_usage(tmp_path)["entries"] == 5 and len(scans) == 1   # one scan: the first write
    # past the bound, the next write scans and evicts
    cache.max_bytes = 1
    cache.handle(_Pose(np.eye(4)), {}).clean(v, faces[5])
    assert len(scans) == 2 and disk_usage(tmp_path)["entries"] == 0


def test_warm_up_loads_a_worker_once_and_changes_no_file(reused, mano_root, tmp_path):
    ids = open_dataset("obman", reused, "train", mano_root=mano_root).ids()[:2]
    outs = {}
    for warm in (False, True):
        task_module._DATASETS.clear()
        task_module._WARM.clear()
        opts = BuildOptions("obman", str(reused), "train", str(tmp_path / str(warm)),
                            mano_root=str(mano_root), sampling=SamplingOptions(num_samples=500),
                            checks=CHECKS)
        task = PairTask(opts)
        if warm:
            task.warm_up()
            assert opts in task_module._WARM and task_module._DATASETS   # adapter opened
            task.warm_up()                                                # a no-op now
        outs[warm] = [task(i) for i in ids]
    for a, b in zip(outs[False], outs[True]):
        assert a.status == b.status == "ok"
        for mesh in ("hand", "obj", "norm"):
            za = np.load(pair_paths(_sdf_root(tmp_path / "False"), a.id)[mesh])
            zb = np.load(pair_paths(_sdf_root(tmp_path / "True"), a.id)[mesh])
            assert all(np.array_equal(za[k], zb[k]) for k in za.files)


def test_the_hand_test_casts_no_ray_exactly_where_the_hand_bounds_a_solid(reused, mano_root, tmp_path):
    """On the per-object path the hand's double-sided report says ``resolution`` 0 (no ray)
    exactly for the hands that bound a solid, as a fresh MeshDistance of the pair's normalised
    hand tells; the full test sees none of their faces from the back, and the other hands
    keep the staged test (here the full one: these checks' resolution is below the coarse
    pass's)."""
    from hoprep.geometry import MeshDistance
    from hoprep.pipeline import checking, stages

    ds = open_dataset("obman", reused, "train", mano_root=mano_root)
    opts = BuildOptions("obman", str(reused), "train", str(tmp_path), mano_root=str(mano_root),
                        sampling=SamplingOptions(num_samples=500), checks=CHECKS)
    task, kinds = PairTask(opts), []
    for sid in ds.ids():
        outcome = task(sid)
        if outcome.status != "ok":
            continue
        checked = checking.check_pair(ds.read(sid))
        pair = stages.normalise_pair(checked.hand_verts, checked.hand_faces, checked.obj_verts,
                                     checked.obj_faces, opts.sampling.radius_buffer)
        embedded = MeshDistance(pair.hand_verts, pair.hand_faces).embedded
        report = outcome.info["checks"]["double_sided_hand"]
        assert report["passed"] and report["resolution"] == (0 if embedded else CHECKS.resolution), sid
        if embedded:
            full = checks.double_sided_test(pair.hand_verts, pair.hand_faces, n_views=CHECKS.num_views,
                                            resolution=CHECKS.resolution, normalize=False)
            assert full.back_pixel_ratio == full.back_face_ratio == 0 == report["back_pixel_ratio"]
        kinds.append(embedded)
    assert len(kinds) >= 5 and 0 < sum(kinds) < len(kinds)   # both kinds (2 of 7 here)
