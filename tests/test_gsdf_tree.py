"""build-sdf-samples and export-gt write gSDF's own tree: names, split files, LMDB, isolation.

The readers below follow gSDF's loaders (``datasets/obman/obman.py``, ``datasets/dexycb/dexycb.py``,
``datasets/sdf_dataset.py``): they are written here from those rules, independently of
hoprep's writers.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import cv2
import lmdb
import numpy as np
import pytest

from cli.hoprep_main import main as hoprep_main
from hoprep.datasets import open_dataset
from hoprep.errors import HoprepError
from hoprep.lmdb_store import write_lmdb
from hoprep.store import SampleStore

N = 1000
CHECK_ARGS = ["--check-views", "8", "--check-resolution", "24", "--num-samples", str(N), "--quiet"]
SUBJECTS = ("20200709-subject-01", "20200813-subject-02", "20200820-subject-03")


def _files(root: Path) -> dict[str, str]:
    """sha256 of every regular file written under ``root`` (links into the dataset left out)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if any((root / q).is_symlink() for q in [*reversed(rel.parents)][1:] + [rel]):
            continue
        if p.is_file():
            out[str(rel)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _json(path: Path):
    return json.loads(path.read_text())


def _gsdf_read_sdf_lmdb(path: Path, key: str) -> np.ndarray:
    """gSDF's unpack_sdf_lmdb up to the split into samples: float32 rows from the meta."""
    env = lmdb.open(str(path), readonly=True, lock=False, readahead=False, meminit=False)
    meta = _json(path / "meta_info.json")
    with env.begin(write=False) as txn:
        buf = txn.get(key.encode("ascii"))
    env.close()
    i = meta["keys"].index(key)
    rows = np.array(np.frombuffer(buf, dtype=np.float32))
    total = meta["pos_num"][i] + meta["neg_num"][i]
    return rows.reshape(-1, meta["dim"])[:total], meta["pos_num"][i]


def _zip_read_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an npz file read with the zip format and the npy format alone."""
    with zipfile.ZipFile(path) as zf:
        return {info.filename[:-len(".npy")]: np.lib.format.read_array(zf.open(info), allow_pickle=False)
                for info in zf.infolist()}


def _check_sdf_lmdb(lmdb_dir: Path, name: str, npz: Path, key: str, is_hand: bool) -> None:
    rows, n_pos = _gsdf_read_sdf_lmdb(lmdb_dir, key)
    z = np.load(npz)
    assert all(np.array_equal(z[k], v) for k, v in _zip_read_npz(npz).items())
    # gSDF's create_lmdb: hand [pos|pos_other|lab_pos[:,0]]; object [xyz|pos_other|sdf|lab_pos_other[:,0]]
    for half, sl in (("pos", slice(0, n_pos)), ("neg", slice(n_pos, None))):
        own, other = z[half], z[f"{half}_other"][:, 0]
        lab = z[f"lab_{half}" if is_hand else f"lab_{half}_other"][:, 0]
        got = rows[sl]
        assert np.array_equal(got[:, :3], own[:, :3])
        assert np.array_equal(got[:, 3], own[:, 3] if is_hand else other)
        assert np.array_equal(got[:, 4], other if is_hand else own[:, 3])
        assert np.array_equal(got[:, 5], lab.astype(np.float32))
    meta = _json(lmdb_dir / "meta_info.json")
    assert meta["name"] == name and meta["dim"] == 6 and meta["keys"] == sorted(meta["keys"])


@pytest.fixture(scope="module")
def obman_tree(synth_obman, mano_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("obman_tree")
    base = ["--out", str(out), "--mano-root", str(mano_root)]
    assert hoprep_main(["build-sdf-samples", "obman", str(synth_obman), "--split", "train", *base, *CHECK_ARGS,
                        "--lmdb"]) == 0
    train_files = _files(out)
    # the test split with the default outputs: no LMDB
    assert hoprep_main(["build-sdf-samples", "obman", str(synth_obman), "--split", "test", *base, *CHECK_ARGS]) == 0
    assert hoprep_main(["export-gt", "obman", str(synth_obman), "--split", "test", *base, "--no-progress"]) == 0
    return out, train_files


def test_obman_splits_never_touch_each_other(obman_tree, synth_obman, mano_root):
    out, train_files = obman_tree
    ids = open_dataset("obman", synth_obman, "train", check_images=False).ids()
    test_ids = open_dataset("obman", synth_obman, "test", check_images=False).ids()
    assert set(ids) & set(test_ids), "the synthetic splits must share ids for this test to bite"
    after = _files(out)
    changed = [f for f, h in train_files.items() if after.get(f) != h]
    assert not changed and any(f.startswith("data/train/sdf_hand/") for f in train_files)
    # the resume markers are keyed by split too: a rerun of train finds every pair done
    summary = _json(out / "hoprep" / "obman_train" / "run_summary.json")
    assert hoprep_main(["build-sdf-samples", "obman", str(synth_obman), "--split", "train", "--out", str(out),
                        "--mano-root", str(mano_root), *CHECK_ARGS, "--lmdb"]) == 0
    again = _json(out / "hoprep" / "obman_train" / "run_summary.json")
    assert again["counts"]["skipped"] == summary["counts"]["ok"] + summary["counts"]["rejected"]
    summaries = lambda files: {f: h for f, h in files.items() if not f.endswith("run_summary.json")}  # noqa: E731
    assert summaries(_files(out)) == summaries(after)  # and the rerun rewrote the same bytes


def test_obman_tree_loads_the_way_gsdf_reads_it(obman_tree, synth_obman):
    out, _ = obman_tree
    for stage in ("train", "test"):
        coco = _json(out / f"obman_{stage}.json")
        anns = {a["id"]: a for a in coco["annotations"]}
        images = {im["id"]: im for im in coco["images"]}
        (split_path,) = (out / "splits").glob(f"{stage}_*.json")
        split = [int(i) for i in _json(split_path)]  # gSDF: [int(idx) for idx in split]
        assert sorted(split) == sorted(anns) and split_path.stem.split("_")[0] == stage
        for aid in split:
            name = images[anns[aid]["image_id"]]["file_name"]
            assert (out / "data" / stage / "rgb" / f"{name}.jpg").is_file()
            assert (out / "data" / stage / "segm" / f"{name}.png").is_file()
            if stage == "train":
                assert {"sdf_scale", "sdf_offset"} <= set(anns[aid])
                for mesh in ("sdf_hand", "sdf_obj"):
                    assert (out / "data" / "train" / mesh / f"{name}.npz").is_file()
            else:
                for mesh in ("mesh_hand", "mesh_obj"):
                    assert (out / "data" / "test" / mesh / f"{name}.obj").is_file()
    assert not list((out / "data" / "test").glob("*.lmdb"))  # LMDB only with --lmdb
    # our id list stays available under its own name
    ids = _json(out / "hoprep" / "obman_train" / "ids.json")
    assert ids == sorted(a["file_name"] for a in _json(out / "obman_train.json")["images"])


def test_obman_npz_files_read_without_hoprep(obman_tree):
    """The sample files (label members deflated, float members stored) read with plain
    ``np.load``, as gSDF's loaders do, and with ``zipfile`` + the npy format alone, equal to the
    HDF5 store's arrays, members dated 1980-01-01; the norm files likewise."""
    out, _ = obman_tree
    data = out / "data" / "train"
    ids = _json(out / "hoprep" / "obman_train" / "ids.json")
    with SampleStore(out / "hoprep" / "obman_train" / "sdf_train.h5") as store:
        for sid in ids:
            stored = store.read(sid)
            for mesh in ("hand", "obj"):
                path = data / f"sdf_{mesh}" / f"{sid}.npz"
                raw = _zip_read_npz(path)
                with np.load(path) as z:
                    assert sorted(z.files) == sorted(raw) == sorted(stored[mesh])
                    for key in z.files:
                        assert np.array_equal(z[key], raw[key]) and z[key].dtype == raw[key].dtype
                        assert np.array_equal(raw[key], stored[mesh][key]), (sid, mesh, key)
                with zipfile.ZipFile(path) as zf:
                    methods = {i.filename: i.compress_type for i in zf.infolist()}
                    assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
                assert methods == {f"{k}.npy": zipfile.ZIP_DEFLATED if k.startswith("lab_") else zipfile.ZIP_STORED
                                   for k in raw}
            norm = _zip_read_npz(data / "norm" / f"{sid}.npz")
            assert np.array_equal(norm["offset"], stored["offset"]) and np.array_equal(norm["scale"], stored["scale"])


def test_obman_lmdb_reads_back_equal_to_the_npz(obman_tree, synth_obman):
    out, _ = obman_tree
    data = out / "data" / "train"
    ids = _json(out / "hoprep" / "obman_train" / "ids.json")
    for name, is_hand in (("sdf_hand", True), ("sdf_obj", False)):
        meta = _json(data / f"{name}.lmdb" / "meta_info.json")
        assert meta["keys"] == ids and len(meta["pos_num"]) == len(ids)
        for sid in ids:
            _check_sdf_lmdb(data / f"{name}.lmdb", f"obman_{name}_train", data / name / f"{sid}.npz", sid, is_hand)
    # images: gSDF's load_img_lmdb reshapes the uint8 buffer to (256, 256, 3)
    for name, ext, meta_name in (("rgb", ".jpg", "obman_rgb_train"), ("segm", ".png", "obman_seg_train")):
        env = lmdb.open(str(data / f"{name}.lmdb"), readonly=True, lock=False)
        with env.begin() as txn:
            for sid in ids:
                img = np.frombuffer(txn.get(sid.encode("ascii")), np.uint8).reshape(256, 256, 3)
                ref = cv2.imread(str(synth_obman / "train" / name / f"{sid}{ext}"), cv2.IMREAD_UNCHANGED)
                assert np.array_equal(img, ref)
        env.close()
        assert _json(data / f"{name}.lmdb" / "meta_info.json") == {"name": meta_name}
    assert not list(out.rglob("*.tmp*"))


def test_hoeval_reads_the_export_in_the_tree(obman_tree):
    from hoeval.io import load_gt_sample, read_gt_index

    out, _ = obman_tree
    index = read_gt_index(out)  # the tree, not a folder of ours
    assert index.split == "test" and index.ids
    sample = load_gt_sample(index, index.ids[0])
    assert not sample.problems and sample.hand.vertices.shape == (778, 3)
    assert index.mesh_dir("mesh_hand").resolve() == (out / "data" / "test" / "mesh_hand").resolve()


def test_no_lmdb_flag_and_the_real_data_flags(synth_obman, mano_root, tmp_path):
    argv = ["build-sdf-samples", "obman", str(synth_obman), "--split", "val", "--out", str(tmp_path),
            "--mano-root", str(mano_root), "--shapenet-root", str(synth_obman / "ShapeNetCore.v2"),
            "--no-lmdb", "--no-check", *CHECK_ARGS]
    assert hoprep_main(argv) == 0
    assert (tmp_path / "obman_val.json").is_file() and not list(tmp_path.rglob("*.lmdb"))
    summary = _json(tmp_path / "hoprep" / "obman_val" / "run_summary.json")
    assert summary["counts"]["ok"] > 0
    assert dict(summary["options"]["dataset_options"])["shapenet_root"] == str(synth_obman / "ShapeNetCore.v2")


def test_dexycb_setups_share_sdf_data_without_overwriting(synth_dexycb, mano_root, tmp_path):
    out = tmp_path / "out"
    train = open_dataset("dexycb", synth_dexycb, "train", check_images=False).ids()[:4]
    test = open_dataset("dexycb", synth_dexycb, "test", check_images=False).ids()
    (tmp_path / "train.json").write_text(json.dumps(train))
    base = ["--out", str(out), "--mano-root", str(mano_root)]
    build = ["build-sdf-samples", "dexycb", str(synth_dexycb), *base, *CHECK_ARGS, "--lmdb"]
    assert hoprep_main([*build, "--split", "train", "--split-file", str(tmp_path / "train.json")]) == 0
    train_files = _files(out)
    # the same frames under setup s1 (same samples), the test split, its ground truth
    assert hoprep_main([*build, "--split", "train", "--setup", "s1", "--split-file", str(tmp_path / "train.json")]) == 0
    (tmp_path / "test.json").write_text(json.dumps(test[:2]))
    assert hoprep_main([*build, "--split", "test", "--split-file", str(tmp_path / "test.json")]) == 0
    assert hoprep_main(["export-gt", "dexycb", str(synth_dexycb), "--split", "test", *base, "--no-progress"]) == 0
    after = _files(out)
    assert not [f for f, h in train_files.items() if after.get(f) != h]
    # other samples for the same frames (another seed) are refused, naming the owner
    assert hoprep_main([*build, "--split", "train", "--setup", "s1", "--seed", "1",
                        "--split-file", str(tmp_path / "train.json")]) == 1
    summary = _json(out / "hoprep" / "dexycb_train_s1" / "run_summary.json")
    assert summary["counts"]["failed"] == len(train)
    assert all("dexycb_train_s0" in e for e in summary["failures"].values())
    refused = _files(out)
    assert {f: h for f, h in refused.items() if "_s1" not in f} == {f: h for f, h in after.items() if "_s1" not in f}
    # no pair of the refused run succeeded: s1's files of its earlier run are left as they were
    summary_s1 = str(Path("hoprep") / "dexycb_train_s1" / "run_summary.json")
    assert {f: h for f, h in refused.items() if f != summary_s1} == {f: h for f, h in after.items() if f != summary_s1}
    assert "no pair succeeded" in summary["nothing_built"]
    # gSDF's names: dexycb_train_s0.json, splits/train_s0_N.json of annotation ids, sdf_data, LMDB
    coco = _json(out / "dexycb_train_s0.json")
    images = {im["id"]: im["file_name"] for im in coco["images"]}
    split = [int(i) for i in _json(out / "splits" / f"train_s0_{len(train)}p.json")]
    assert sorted(split) == sorted(a["id"] for a in coco["annotations"])
    for aid in split:
        name = images[aid]
        parts = name.split("_")
        subject = SUBJECTS[int(parts[0]) - 1]  # gSDF's _SUBJECTS[int(id.split('_')[0]) - 1]
        image = out / "data" / subject / "_".join(parts[1:3]) / parts[-2] / f"color_{parts[-1].rjust(6, '0')}.jpg"
        assert image.is_file()
        for name_, is_hand in (("sdf_hand", True), ("sdf_obj", False)):
            _check_sdf_lmdb(out / "data" / f"{name_}_s0.lmdb", f"dexycb_{name_}_train_s0",
                            out / "data" / "sdf_data" / name_ / f"{name}.npz", name, is_hand)
    # rgb: gSDF crops the original colour image by the annotation's box (bilinear affine warp)
    anns = {a["file_name"]: a for a in coco["annotations"]}
    env = lmdb.open(str(out / "data" / "rgb_s0.lmdb"), readonly=True, lock=False)
    with env.begin() as txn:
        for name in train:
            got = np.frombuffer(txn.get(name.encode("ascii")), np.uint8).reshape(256, 256, 3)
            parts = name.split("_")
            original = cv2.imread(str(synth_dexycb / SUBJECTS[int(parts[0]) - 1] / "_".join(parts[1:3]) / parts[-2]
                                      / f"color_{int(parts[-1]):06d}.jpg"))
            x0, y0, w, h = anns[name]["bbox"]
            warp = np.array([[256 / w, 0, -x0 * 256 / w], [0, 256 / h, -y0 * 256 / h]])
            ref = cv2.warpAffine(original, warp, (256, 256), flags=cv2.INTER_LINEAR)
            assert np.abs(got.astype(int) - ref).max() <= 1 and got.std() > 0
            ours = cv2.imread(str(out / "hoprep" / "dexycb_train_s0" / "rgb" / f"{name}.jpg"))
            assert np.abs(got.astype(float) - ours).mean() < 3  # our JPEG crop shows the same
    env.close()
    # test split: no LMDB (gSDF's names carry no split), meshes where gSDF's evaluation reads them;
    # s1's stores and HDF5 store are those of its first run (the refused rerun left them)
    assert sorted(p.name for p in (out / "data").glob("*.lmdb")) == sorted(
        f"{k}_{setup}.lmdb" for k in ("rgb", "sdf_hand", "sdf_obj") for setup in ("s0", "s1"))
    assert (out / "hoprep" / "dexycb_train_s1" / "sdf_train.h5").exists()
    gt = _json(out / "hoprep" / "dexycb_test_s0" / "gt_ids.json")
    assert gt and all((out / "data" / "mesh_data" / "mesh_obj" / f"{i}.obj").is_file() for i in gt)
    assert (out / "dexycb_test_s0.json").is_file()


def test_lmdb_write_is_atomic(tmp_path):
    path = tmp_path / "sdf_hand.lmdb"
    write_lmdb(path, [("a", b"1234")], {"name": "old"}, map_size=1 << 20)

    def broken():
        yield "b", b"5678"
        raise HoprepError("killed")

    with pytest.raises(HoprepError):
        write_lmdb(path, broken(), {"name": "new"}, map_size=1 << 20)
    assert _json(path / "meta_info.json") == {"name": "old"}  # the previous store, whole
    assert [p.name for p in tmp_path.iterdir()] == ["sdf_hand.lmdb"]  # no half store left


def test_a_rerun_with_another_count_replaces_its_split_file(tmp_path):
    from hoprep.layout import Layout, write_split_file

    layout = Layout.of(tmp_path, "obman", "train")
    first = write_split_file(layout, [3, 1, 2])
    assert first.name == "train_3p.json" and _json(first) == ["00000001", "00000002", "00000003"]
    mine = tmp_path / "splits" / "train_87k.json"   # a file the user put there: never touched
    mine.write_text('["00000007"]')
    second = write_split_file(layout, [1, 2])
    assert second.name == "train_2p.json" and not first.exists() and mine.is_file()
    second.write_text('["00000001"]')                # edited since: kept
    third = write_split_file(layout, [1, 2, 3, 4])
    assert third.name == "train_4p.json" and second.is_file() and mine.is_file()


def test_split_tags_are_never_numbers(tmp_path):
    """gSDF's yacs configuration reads ``trainset_3d_split`` from the command line as a Python
    literal: a numeric tag would become an int and be refused against the string default."""
    import ast

    from hoprep.layout import Layout

    layout = Layout.of(tmp_path, "obman", "train")
    for n, tag in ((0, "0p"), (28, "28p"), (999, "999p"), (1000, "1k"), (87190, "87k")):
        found = layout.split_file(n).stem.removeprefix("train_")
        assert found == tag
        try:
            value = ast.literal_eval(found)
        except (ValueError, SyntaxError):
            value = found
        assert isinstance(value, str), found
