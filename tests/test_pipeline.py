"""build-sdf-samples end to end on the synthetic benchmark: files, store, annotations, resume."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import igl
from conftest import load_norm_gsdf, to_camera, unpack_gsdf

import hoprep
from cli.hoprep_main import main as hoprep_main
from hoprep.datasets import open_dataset
from hoprep.pipeline import CheckOptions, build_sdf_samples, output_paths
from hoprep.store import SAMPLE_KEYS, SampleStore, pair_paths, read_sample_file

N = 1000  # points per mesh: small keeps the suite fast, the recipe is the same
# a coarse double-sided test (the default is 100 views of 100 x 100 rays)
CHECKS = CheckOptions(num_views=8, resolution=24)
CHECK_ARGS = ["--check-views", "8", "--check-resolution", "24"]


def pairs(out, sid, dataset="obman", split="train"):
    """The per-pair files of ``sid`` in the gSDF tree under ``out``."""
    return pair_paths(output_paths(out, split, dataset)["sdf_root"], sid)


@pytest.fixture(scope="module")
def obman_run(synth_obman, mano_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("sdf_obman")
    rc = hoprep_main(["build-sdf-samples", "obman", str(synth_obman), "--out", str(out),
                      "--split", "train", "--num-samples", str(N), "--mano-root", str(mano_root),
                      "--quiet", *CHECK_ARGS])
    return out, rc


def test_main_job_outputs_load_with_gsdf_rules(obman_run, synth_obman, mano_root):
    out, rc = obman_run
    paths = output_paths(out, "train", "obman")
    summary = json.loads(paths["summary"].read_text())
    ids = json.loads(paths["ids"].read_text())
    assert rc == 0 and summary["counts"]["failed"] == 0
    assert ids == sorted(ids) and len(ids) == summary["counts"]["ok"] >= 5
    rng = np.random.default_rng(0)
    for sid in ids:
        p = pairs(out, sid)
        for mesh in ("hand", "obj"):
            arrays = read_sample_file(p[mesh])  # the exact contract: keys, dtypes, shapes
            assert len(arrays["pos"]) + len(arrays["neg"]) == N
            samples, labels = unpack_gsdf(p[mesh], mesh == "hand", 200, rng)
            assert samples.shape == (200, 5) and np.isfinite(samples).all()
            assert labels.min() >= -1 and labels.max() <= 5
        offset, scale = load_norm_gsdf(p["norm"])
        assert offset.dtype == np.float32 and scale.shape == (1,)
    # labels: hand points near the surface carry finger labels, not only the palm
    hand = read_sample_file(pairs(out, ids[0])["hand"])
    assert len(np.unique(hand["lab_neg"][:, 0])) >= 4
    assert not hand["lab_pos_other"].any()
    assert not read_sample_file(pairs(out, ids[0])["obj"])["lab_pos"].any()


def test_distances_are_exact_in_metres(obman_run, synth_obman, mano_root):
    """Samples mapped back to the camera frame: |sdf| equals the distance to the record's mesh."""
    out, _ = obman_run
    sid = json.loads(output_paths(out, "train", "obman")["ids"].read_text())[0]
    record = open_dataset("obman", synth_obman, "train", mano_root=str(mano_root)).read(sid)
    offset, scale = load_norm_gsdf(pairs(out, sid)["norm"])
    samples, _ = unpack_gsdf(pairs(out, sid)["hand"], True, 400, np.random.default_rng(1))
    cam = to_camera(samples, offset, scale)
    # libigl's exact point-mesh distance and exact winding number, in metres, as the reference
    for col, verts, faces in ((3, record.hand_verts, record.hand_faces),
                              (4, record.obj_verts, record.obj_faces)):
        sq, _, _ = igl.point_mesh_squared_distance(cam[:, :3], verts, faces.astype(np.int64))
        np.testing.assert_allclose(np.abs(cam[:, col]), np.sqrt(sq), atol=1e-7)
        inside = np.abs(igl.winding_number(verts, faces.astype(np.int64), cam[:, :3])) >= 0.5
        far = np.abs(cam[:, col]) > 1e-5
        assert np.all((cam[far, col] < 0) == inside[far]), col  # negative inside


def test_store_and_annotations_match_the_npz_files(obman_run):
    out, _ = obman_run
    paths = output_paths(out, "train", "obman")
    ids = json.loads(paths["ids"].read_text())
    with SampleStore(paths["store"]) as store:
        assert store.ids == ids
        assert store.metadata["sampling"]["num_samples"] == N
        assert store.metadata["toolkit_version"] == hoprep.__version__
        assert sum(store.metadata["sign_methods"]["hand"].values()) == len(ids)
        assert "winding" in store.metadata["distance_method"]
        for sid in ids[:3]:
            pair = store.read(sid)
            for mesh in ("hand", "obj"):
                arrays = read_sample_file(pairs(out, sid)[mesh])
                for k in SAMPLE_KEYS:
                    assert np.array_equal(pair[mesh][k], arrays[k])
    coco = json.loads(paths["annotations"].read_text())
    anns = {a["file_name"]: a for a in coco["annotations"]}
    assert sorted(anns) == ids and len(coco["images"]) == len(ids)
    offset, scale = load_norm_gsdf(pairs(out, ids[0])["norm"])
    assert anns[ids[0]]["sdf_scale"] == float(scale[0])
    assert anns[ids[0]]["sdf_offset"] == offset.astype(float).tolist()
    assert anns[ids[0]]["bbox"] == [0.0, 0.0, 256.0, 256.0]


def test_default_outputs_and_their_bytes_per_pair(obman_run):
    """The default build writes no LMDB store; output_bytes counts its files, within the estimate."""
    from hoprep.pipeline.build import OUTPUT_PARTS, estimate_bytes, output_bytes
    from hoprep.pipeline.config import BuildOptions, SamplingOptions

    out, _ = obman_run
    summary = json.loads(output_paths(out, "train", "obman")["summary"].read_text())
    assert not list(Path(out).rglob("*.lmdb")) and not any(k.startswith("lmdb") for k in summary["outputs"])
    measured = output_bytes(out, "train", "obman")
    ids = json.loads(output_paths(out, "train", "obman")["ids"].read_text())
    npz = sum(pairs(out, sid)[m].stat().st_size for sid in ids for m in ("hand", "obj"))
    assert measured["pairs"] == len(ids) and measured["npz"]["bytes"] == npz
    store = output_paths(out, "train", "obman")["store"]
    assert measured["lmdb"]["bytes"] == 0 and measured["hdf5"]["bytes"] == store.stat().st_size
    assert measured["total"]["bytes"] == sum(measured[p]["bytes"] for p in OUTPUT_PARTS)
    estimate = estimate_bytes(BuildOptions("obman", "", "train", str(out), sampling=SamplingOptions(N)), len(ids))
    assert estimate["lmdb"] == 0 and measured["total"]["bytes"] <= estimate["total"]
    assert measured["hdf5"]["bytes"] <= estimate["hdf5"] and measured["npz"]["bytes"] <= estimate["npz"]


def test_workers_and_resume_give_identical_files(synth_obman, mano_root, obman_run, tmp_path):
    ref, _ = obman_run
    # with the LMDB stores (the reference has the default outputs: the pair files are the same)
    kw = dict(num_samples=N, mano_root=mano_root, progress=False, checks=CHECKS, lmdb=True)
    s2 = build_sdf_samples("obman", synth_obman, "train", tmp_path, workers=2, **kw)
    ids = json.loads(output_paths(ref, "train", "obman")["ids"].read_text())
    for sid in ids:
        for key, path in pairs(tmp_path, sid).items():
            assert path.read_bytes() == pairs(ref, sid)[key].read_bytes(), (sid, key)
    store = output_paths(tmp_path, "train", "obman")["store"]
    assert store.read_bytes() == output_paths(ref, "train", "obman")["store"].read_bytes()
    # a restart with the same options skips every pair and keeps the run files as they are
    before = run_file_stats(tmp_path)
    s3 = build_sdf_samples("obman", synth_obman, "train", tmp_path, workers=1, **kw)
    assert s3["counts"]["skipped"] == s2["counts"]["total"] - s2["counts"]["failed"]
    assert s3["run_files_kept"] and not s2["run_files_kept"]
    assert run_file_stats(tmp_path) == before  # same inodes and times: nothing rewritten
    assert {k: s3[k] for k in ("outputs", "metadata", "fingerprint")} == \
        {k: s2[k] for k in ("outputs", "metadata", "fingerprint")}
    assert store.read_bytes() == output_paths(ref, "train", "obman")["store"].read_bytes()
    # a run file that no longer holds the run's ids is written again, from the npz files
    lmdb_dir = Path(s3["outputs"]["lmdb_sdf_hand"])
    lmdb_bytes = (lmdb_dir / "data.mdb").read_bytes()
    ids_path = output_paths(tmp_path, "train", "obman")["ids"]
    ids_path.write_text(json.dumps(ids[:-1]))
    s4 = build_sdf_samples("obman", synth_obman, "train", tmp_path, workers=1, **kw)
    assert not s4["run_files_kept"] and json.loads(ids_path.read_text()) == ids
    assert (lmdb_dir / "data.mdb").read_bytes() == lmdb_bytes
    assert store.read_bytes() == output_paths(ref, "train", "obman")["store"].read_bytes()
    assert run_file_stats(tmp_path) != before


def run_file_stats(out) -> dict[str, tuple[int, int]]:
    """(inode, mtime in ns) of every run-level file of the ObMan train build under ``out``."""
    paths = output_paths(out, "train", "obman")
    files = [paths[k] for k in ("store", "ids", "annotations")]
    files += sorted((out / "splits").glob("*.json")) + sorted(Path(out).glob("data/train/*.lmdb/*"))
    assert len(files) > 5
    return {str(f): (f.stat().st_ino, f.stat().st_mtime_ns) for f in files}


def test_killed_run_resumes_to_identical_files(synth_obman, mano_root, obman_run, tmp_path):
    """SIGKILL a CLI run after two pairs, restart it: finished pairs are skipped, bytes equal."""
    ref, _ = obman_run
    argv = [sys.executable, "-m", "cli.hoprep_main", "build-sdf-samples", "obman", str(synth_obman),
            "--out", str(tmp_path), "--num-samples", str(N), "--mano-root", str(mano_root),
            "--quiet", *CHECK_ARGS]
    state = output_paths(tmp_path, "train", "obman")["state"]
    proc = subprocess.Popen(argv, cwd=Path(__file__).parents[1], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(_markers(state)) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(_markers(state))
    ids = json.loads(output_paths(ref, "train", "obman")["ids"].read_text())
    assert 2 <= done < len(ids), "the run must be killed part-way"
    assert not output_paths(tmp_path, "train", "obman")["store"].exists()
    left = _marker_report(state)   # what the killed run left, for a failure's message
    summary = build_sdf_samples("obman", synth_obman, "train", tmp_path, num_samples=N,
                                mano_root=mano_root, progress=False, checks=CHECKS)
    assert summary["counts"]["skipped"] == done and summary["counts"]["ok"] == len(ids), left
    for sid in ids:
        for key, path in pairs(tmp_path, sid).items():
            assert path.read_bytes() == pairs(ref, sid)[key].read_bytes(), (sid, key)
    assert output_paths(tmp_path, "train", "obman")["store"].read_bytes() == \
        output_paths(ref, "train", "obman")["store"].read_bytes()


def _markers(state: Path) -> list[Path]:
    """The completion markers under ``state``. Not ``glob("*.json")`` alone: a marker being
    written is a temporary ``.ID.PID-HOST.XXXXXXXX.tmp.json`` (pathlib's glob matches names
    that start with a dot), and a kill in that moment leaves one, which is no marker."""
    return sorted(p for p in state.glob("*.json") if not p.name.startswith("."))


def _marker_report(state: Path) -> list[str]:
    """Each marker under ``state``: its id, status, fingerprint, and the recorded against the
    current sizes of its outputs (where a resume that skips too few would differ)."""
    lines = []
    for marker in _markers(state):
        rec = json.loads(marker.read_text())
        sizes = {k: (v, _size_or_none(state / k)) for k, v in rec.get("outputs", {}).items()}
        lines.append(f"{marker.name}: {rec['outcome'].get('status')} {rec.get('fingerprint')} {sizes}")
    return lines


def _size_or_none(path: Path):
    return path.stat().st_size if path.exists() else None


def test_dexycb_crops_and_cameras(synth_dexycb, mano_root, tmp_path):
    from hoprep import crop

    summary = build_sdf_samples("dexycb", synth_dexycb, "train", tmp_path, num_samples=N,
                                mano_root=mano_root, progress=False, checks=CHECKS, shard=(0, 8))
    paths = output_paths(tmp_path, "train", "dexycb")
    ids = json.loads((paths["ids"].with_name("ids.shard0of8.json")).read_text())
    assert ids and summary["counts"]["failed"] == 0
    for sid in ids:  # the DexYCB samples load with gSDF's rules too
        samples, _ = unpack_gsdf(pairs(tmp_path, sid, "dexycb")["obj"], False, 100, np.random.default_rng(0))
        assert np.isfinite(samples).all()
    coco = json.loads((tmp_path / "dexycb_train_s0.shard0of8.json").read_text())
    ann = coco["annotations"][0]
    assert sorted(a["file_name"] for a in coco["annotations"]) == ids
    import cv2
    image = cv2.imread(str(paths["rgb"] / f"{ann['file_name']}.jpg"))
    assert image.shape == (256, 256, 3)
    K_crop = np.array(ann["crop_intrinsics"])
    uv = crop.project(K_crop, np.array(ann["hand_joints_3d"]))
    assert np.all((uv > 0) & (uv < 256))  # the box holds the hand, 1.25 x margin
    R = np.array(ann["virtual_rotation"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(np.array(ann["virtual_intrinsics"])[:2, 2], [128, 128])
