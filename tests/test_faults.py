"""The fault suite: bad input and faults thrown at build-sdf-samples, export-gt, hoeval score,
leaderboard and report, each with the behaviour docs/reliability.md promises.

One small synthetic ObMan root (4 training pairs), one SDF build, one GT export and one
scored prediction are made once per session; every test damages a copy. Filesystem faults
(a full disk, a read-only file system) use a small tmpfs and need root (CI runs as root);
elsewhere they skip with the reason.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import pickle
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import lmdb
import numpy as np
import pytest
import trimesh
from conftest import obman_root

from cli.hoprep_main import main as hoprep_main
from hoeval.io import find_gt_info, load_gt_sample, load_mesh, load_prediction, read_gt_index
from hoeval.metrics import Conventions
from hoeval.report import build_leaderboard, load_run
from hoeval.score import score
from hoprep.datasets import open_dataset
from hoprep.datasets.export import export_ground_truth
from hoprep.geometry.meshio import read_obj
from hoprep.errors import HoprepError, InputError, OutputError, UnsafePickleError
from hoprep.io import atomic_path, owner_tag
from hoprep.layout import Layout
from hoprep.pipeline import CheckOptions, build_sdf_samples, output_paths
from hoprep.safe_pickle import restricted_load, restricted_loads
from hoprep.store import pair_paths

N = 300  # points per mesh: the recipe is the same, the suite stays fast
# with gSDF's LMDB stores (off by default): the faults below reach them too
KW = {"num_samples": N, "checks": CheckOptions(run=False), "progress": False, "lmdb": True}
CONV = Conventions(n_points=2000, protocol="exact")
METRICS = ["surface", "contact"]


# -- fixtures ------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def fault_root(tmp_path_factory, mano_root):
    """A synthetic ObMan root; its train split holds 4 pairs."""
    return obman_root(tmp_path_factory, mano_root, "fault_obman", 6)


@pytest.fixture(scope="session")
def built(fault_root, mano_root, tmp_path_factory):
    """One finished build of the train split (do not modify: copy it)."""
    out = tmp_path_factory.mktemp("fault_build")
    summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["ok"] == 4
    return out


@pytest.fixture(scope="session")
def gt_dir(fault_root, mano_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("fault_gt")
    export_ground_truth(open_dataset("obman", fault_root, "train", mano_root=mano_root), out,
                        progress=False)
    return out


@pytest.fixture(scope="session")
def perfect_pred(gt_dir, tmp_path_factory):
    """A prediction equal to the GT: meshes as binary PLY, joints and object centres."""
    pred = tmp_path_factory.mktemp("fault_pred")
    index = read_gt_index(gt_dir)
    for sid in index.ids:
        for part in ("hand", "obj"):
            v, f = read_obj(_gt_mesh(gt_dir, part, sid))
            _write_ply(pred / "sdf_mesh" / f"{sid}_{part}.ply", v, f)
        ann = index.annotations[sid]
        _write_json(pred / "hand_pose" / f"{sid}.json", {"joints": ann["hand_joints_3d"]})
        _write_json(pred / "obj_pose" / f"{sid}.json", {"center": ann["obj_center_3d"]})
    return pred


@pytest.fixture(scope="session")
def scored(perfect_pred, gt_dir, tmp_path_factory):
    """The perfect prediction scored (a run directory with summary.json, per_sample.csv)."""
    out = tmp_path_factory.mktemp("fault_scored")
    score(perfect_pred, gt_dir, out, conventions=CONV, metrics=METRICS, progress=False)
    return out


def _write_ply(path: Path, v, f) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f, process=False).export(path)


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _linked_copy(src: Path, dst: Path) -> Path:
    """A copy of a directory tree whose files are symlinks (cheap; replace a file to damage it)."""
    return Path(shutil.copytree(src, dst, copy_function=os.symlink))


def _replace(path: Path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


def _temps(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if ".tmp" in p.name]


def _ids(out: Path) -> list[str]:
    return json.loads(output_paths(out, "train", "obman")["ids"].read_text())


def _pairs(out: Path, sid: str) -> dict[str, Path]:
    """The per-pair files of ``sid`` in the build under ``out`` (gSDF's ``data/train/``)."""
    return pair_paths(output_paths(out, "train", "obman")["sdf_root"], sid)


def _gt_file(gt: Path, key: str) -> Path:
    """The file (or folder) the GT index of ``gt`` names under ``key`` (``ids``, ``failures``, ...)."""
    info = find_gt_info(gt)
    return info.parent / json.loads(info.read_text())[key]


def _gt_mesh(gt: Path, part: str, sid: str) -> Path:
    return read_gt_index(gt).mesh_dir(f"mesh_{part}") / f"{sid}.obj"


@contextlib.contextmanager
def _tmpfs(path: Path, size: str = "5m"):
    """A small tmpfs at ``path`` (root only), unmounted afterwards."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a tmpfs needs root (CI runs the suite as root)")
    path.mkdir(parents=True, exist_ok=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                      capture_output=True).returncode != 0:
        pytest.skip("mount -t tmpfs is not permitted here (a container without CAP_SYS_ADMIN)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _fill(directory: Path, leave: int) -> None:
    """Write a ballast file so that about ``leave`` bytes stay free under ``directory``."""
    free = shutil.disk_usage(directory).free
    with open(directory / "ballast", "wb") as fh:
        fh.write(b"\0" * max(free - leave, 0))


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


# -- 1, 2: a full disk -----------------------------------------------------------------------
def test_f01_disk_full_while_the_store_is_written(built, tmp_path, capsys):
    with _tmpfs(tmp_path / "fs") as fs:
        out = Path(shutil.copytree(built, fs / "out"))
        output_paths(out, "train", "obman")["store"].unlink()
        _fill(fs, leave=64 << 10)  # the npz files are there; the store does not fit
        summary_path = output_paths(out, "train", "obman")["summary"]
        summary_path.unlink()
        capsys.readouterr()
        rc = hoprep_main(_build_cli(_root_of(built), out, _mano_of(built)))
        line = _one_error_line(capsys.readouterr().err)
        assert rc == 1 and "sdf_train.h5" in line and "no space left" in line
        assert not _temps(out) and not output_paths(out, "train", "obman")["store"].exists()
        summary = json.loads(summary_path.read_text())  # written: it is small
        assert summary["store_written"] is False and "no space left" in summary["output_error"]
        assert summary["counts"]["skipped"] == 4  # the finished pairs were kept


@pytest.mark.slow
def test_f01_disk_full_during_the_pairs(fault_root, mano_root, tmp_path, capsys):
    with _tmpfs(tmp_path / "fs", size="2m") as fs:  # about two pairs' files at 20,000 points
        out = fs / "out"
        rc = hoprep_main(["build-sdf-samples", "obman", str(fault_root), "--out", str(out),
                          "--split", "train", "--num-samples", "20000", "--no-check", "--quiet",
                          "--mano-root", str(mano_root), "--no-space-check"])  # the disk fills mid-run
        err = capsys.readouterr().err
        assert rc == 1 and "no space left on device" in err and "Traceback" not in err
        assert not _temps(out)
        summary_path = output_paths(out, "train", "obman")["summary"]
        if summary_path.exists():  # else the one line says it could not be written either
            summary = json.loads(summary_path.read_text())
            assert summary["counts"]["failed"] >= 1 and summary["store_written"] is False
            assert all("no space left" in e for e in summary["failures"].values())
        else:
            assert "could not be written either" in _one_error_line(err)


def test_f02_disk_full_during_score_writes_both_or_neither(scored, perfect_pred, gt_dir, tmp_path):
    page = 4096  # tmpfs allocates whole pages
    assert (scored / "per_sample.csv").stat().st_size <= page < (scored / "summary.json").stat().st_size
    with _tmpfs(tmp_path / "fs") as fs:
        _fill(fs, leave=2 * page)  # room for the CSV, not for the summary as well
        with pytest.raises(OutputError, match=r"summary\.json: cannot write: no space left"):
            score(perfect_pred, gt_dir, fs / "eval", conventions=CONV, metrics=METRICS,
                  progress=False)
        assert sorted(p.name for p in (fs / "eval").iterdir()) == []


# -- 3, 4, 17: the listing of a split ----------------------------------------------------------
def test_f03_hidden_meta_file_is_ignored(fault_root, mano_root, tmp_path):
    root = _linked_copy(fault_root, tmp_path / "root")
    (root / "train" / "meta" / "._00000000.pkl").write_bytes(b"\x00\x05\x16\x07AppleDouble")
    summary = build_sdf_samples("obman", root, "train", tmp_path / "out", mano_root=mano_root, **KW)
    assert summary["counts"]["ok"] == 4 and summary["counts"]["total"] == 4
    assert summary["listing_failures"] == {}


def test_f04_ids_with_one_integer_index_are_refused_before_any_work(fault_root, mano_root, tmp_path):
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta"
    for name in ("23.pkl", "00000023.pkl"):
        os.symlink(os.readlink(meta / "00000001.pkl"), meta / name)
    ds = open_dataset("obman", root, "train", mano_root=mano_root)
    assert "23" not in ds.ids() and "00000023" not in ds.ids() and len(ds.ids()) == 4
    for sid in ("23", "00000023"):
        assert str(meta) in ds.failures[sid] and "integer index 23" in ds.failures[sid]
    info = export_ground_truth(ds, tmp_path / "gt", progress=False)
    coco = json.loads(_gt_file(tmp_path / "gt", "annotations").read_text())
    image_ids = [im["id"] for im in coco["images"]]
    assert len(image_ids) == len(set(image_ids)) == info["n_samples"] == 4


def test_f17_path_like_ids_are_refused_per_id(fault_root, mano_root, gt_dir, perfect_pred, tmp_path):
    split_file = tmp_path / "split.json"
    split_file.write_text(json.dumps(["..", "../..", "00000001", "00000002"]))
    ds = open_dataset("obman", fault_root, "train", mano_root=mano_root, split_file=split_file)
    assert ds.ids() == ["00000001", "00000002"]
    assert all(str(split_file) in ds.failures[i] for i in ("..", "../.."))
    # the ground truth's ids.json
    gt = _linked_copy(gt_dir, tmp_path / "gt")
    ids_path = _gt_file(gt, "ids")
    ids = json.loads(ids_path.read_text())
    _replace(ids_path, json.dumps(ids + ["../../etc/passwd"]).encode())
    res = score(perfect_pred, gt, tmp_path / "eval", conventions=CONV, metrics=["surface"],
                progress=False)
    status = {r["id"]: r["status"] for r in res.rows}
    assert str(ids_path) in status["../../etc/passwd"] and "cannot name a file" in status["../../etc/passwd"]
    assert sum(s == "ok" or s.startswith("pred corners") for s in status.values()) == len(ids)


# -- 5, 6, 7, 8, 9, 15: build-sdf-samples --------------------------------------------------------
def test_f05_object_of_degenerate_faces_fails_at_the_mesh_check(fault_root, mano_root, tmp_path):
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = restricted_load(root / "train" / "meta" / "00000000.pkl")
    obj = root / str(meta["obj_path"])
    v, f = read_obj(obj)
    v = np.outer(v[:, 0], [1.0, 2.0, 3.0])  # every vertex on one line: no face has an area
    _replace(obj, ("".join(f"v {float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in v)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)).encode())
    out = tmp_path / "out"
    summary = build_sdf_samples("obman", root, "train", out, mano_root=mano_root, **KW)
    error = summary["failures"]["00000000"]
    assert str(obj) in error and "zero surface area" in error
    assert not any(p.exists() for p in _pairs(out, "00000000").values())
    assert summary["counts"]["ok"] == 3 and all(p.is_file() for p in _pairs(out, "00000001").values())


@pytest.mark.slow
def test_f06_resume_is_keyed_on_the_resolved_path(fault_root, mano_root, built, tmp_path, monkeypatch):
    work = tmp_path / "work"
    shutil.copytree(built, work / "out")
    monkeypatch.chdir(work)
    rel = build_sdf_samples("obman", fault_root, "train", "out", mano_root=mano_root, **KW)
    monkeypatch.chdir(tmp_path)
    spelled = build_sdf_samples("obman", fault_root, "train", "work/../work/out",
                                mano_root=mano_root, **KW)
    absolute = build_sdf_samples("obman", fault_root, "train", work / "out", mano_root=mano_root, **KW)
    assert rel["counts"]["skipped"] == spelled["counts"]["skipped"] == absolute["counts"]["skipped"] == 4
    moved = shutil.move(work / "out", tmp_path / "moved")  # a moved output directory resumes too
    assert build_sdf_samples("obman", fault_root, "train", moved, mano_root=mano_root,
                             **KW)["counts"]["skipped"] == 4


def test_f07_malformed_markers_are_recomputed_with_a_warning(fault_root, mano_root, built, tmp_path, caplog):
    out = Path(shutil.copytree(built, tmp_path / "out"))
    state = output_paths(out, "train", "obman")["state"]
    (state / "00000000.json").write_text("[]")
    (state / "00000001.json").write_text('{"fingerprint": "abc"}')
    store = output_paths(out, "train", "obman")["store"].read_bytes()
    with caplog.at_level(logging.WARNING, logger="hoprep.runner"):
        summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["skipped"] == 2 and summary["counts"]["ok"] == 4
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert str(state / "00000000.json") in warned and str(state / "00000001.json") in warned
    assert output_paths(out, "train", "obman")["store"].read_bytes() == store  # deterministic


def test_f08_rerun_without_success_leaves_the_earlier_run_files(fault_root, mano_root, built, tmp_path, capsys):
    """Every pair of the rerun fails: the run says so and exits 1, and the earlier run's store,
    annotations, id list, split file, links and LMDB stores stay as they were (they are
    another run's files; an empty result must not replace them). Its summary records the
    failures."""
    out = Path(shutil.copytree(built, tmp_path / "out", symlinks=True))
    before = _tree(out, but=("run_summary.json",))
    root = _linked_copy(fault_root, tmp_path / "root")
    for meta in (root / "train" / "meta").glob("*.pkl"):
        _replace(meta, b"not a pickle")
    capsys.readouterr()
    rc = hoprep_main(_build_cli(root, out, mano_root))
    stdout = capsys.readouterr().out
    assert rc == 1 and "0 pairs written" in stdout
    assert "no pair succeeded (4 failed, 0 rejected; e.g. 00000000: " in stdout and "left as they were" in stdout
    assert _tree(out, but=("run_summary.json",)) == before
    summary = json.loads(output_paths(out, "train", "obman")["summary"].read_text())
    assert summary["counts"]["ok"] == 0 and summary["counts"]["failed"] == 4
    assert summary["store_written"] is False and summary["run_files_kept"] is True
    assert "not a readable pickle" in summary["nothing_built"]


def test_f09_stale_temp_files_are_removed_at_the_next_start(fault_root, mano_root, built, tmp_path):
    out = Path(shutil.copytree(built, tmp_path / "out"))
    paths, layout = output_paths(out, "train", "obman"), Layout.of(out, "obman", "train")
    # a process killed with SIGKILL while it writes every kind of file (the store, summary,
    # annotations, split file, a sample file) and then an LMDB store
    files = [paths["store"], paths["summary"], paths["annotations"], layout.split_file(4),
             _pairs(out, "00000000")["hand"]]
    code = ("import os, sys\nfrom hoprep.io import atomic_path\nfrom hoprep.lmdb_store import write_lmdb\n"
            "for p in sys.argv[2:]:\n    t = atomic_path(p).__enter__(); t.write_bytes(b'x' * 1000)\n"
            "def records():\n    yield 'a', b'x'\n    os.kill(os.getpid(), 9)\n"
            "write_lmdb(sys.argv[1], records(), {}, 1 << 20)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(layout.lmdb("sdf_hand")), *map(str, files)],
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert proc.returncode == -9 and len(_temps(out)) == len(files) + 1
    # another machine's (a shared file system): kept
    foreign = [paths["store"].with_name(f".sdf_train.{os.getpid()}-otherhost.abcdefgh.tmp.h5"),
               layout.lmdb("sdf_obj").with_name(f".sdf_obj.lmdb.tmp{os.getpid()}-otherhost")]
    foreign[0].write_bytes(b"")
    foreign[1].mkdir()
    summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["skipped"] == 4 and sorted(_temps(out)) == sorted(foreign)


def _dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def _planted_temps(directory: Path, stem: str, suffix: str) -> tuple[Path, list[Path]]:
    """A stale temporary (dead pid, this host) and two kept ones (this pid; another host's)."""
    host = owner_tag().split("-", 1)[1]
    directory.mkdir(parents=True, exist_ok=True)
    stale, *kept = (directory / f".{stem}.{tag}.abcdefgh.tmp{suffix}" for tag in
                    (f"{_dead_pid()}-{host}", owner_tag(), f"{_dead_pid()}-otherhost"))
    for p in (stale, *kept):
        p.write_bytes(b"x")
    return stale, kept


def test_f09_export_gt_removes_stale_temps_at_the_start(fault_root, mano_root, gt_dir, tmp_path):
    out = Path(shutil.copytree(gt_dir, tmp_path / "gt", symlinks=True))
    layout = Layout.of(out, "obman", "train")
    planted = [_planted_temps(d, stem, ".json") for d, stem in (
        (out, "obman_train"), (layout.split_file(0).parent, "train_4p"), (layout.extras, "gt_info"),
        (layout.mesh_dir("mesh_hand"), "00000000"), (layout.mesh_dir("mesh_obj"), "00000000"))]
    export_ground_truth(open_dataset("obman", fault_root, "train", mano_root=mano_root), out,
                        progress=False)
    assert not any(stale.exists() for stale, _ in planted)
    assert sorted(_temps(out)) == sorted(p for _, kept in planted for p in kept)
    assert layout.annotations.read_bytes() == Layout.of(gt_dir, "obman", "train").annotations.read_bytes()


def test_f09_score_removes_stale_temps_at_the_start(perfect_pred, gt_dir, scored, tmp_path):
    stale, kept = _planted_temps(tmp_path / "eval", "summary", ".json")
    score(perfect_pred, gt_dir, tmp_path / "eval", conventions=CONV, metrics=METRICS, progress=False)
    assert not stale.exists() and sorted(_temps(tmp_path / "eval")) == sorted(kept)
    assert (tmp_path / "eval" / "per_sample.csv").read_bytes() == (scored / "per_sample.csv").read_bytes()


def _lmdb_items(path: Path) -> list[tuple[bytes, bytes]]:
    with contextlib.closing(lmdb.open(str(path), readonly=True, lock=False)) as env, env.begin() as txn:
        return list(txn.cursor())


def test_f09_kill_between_the_lmdb_renames_is_cleaned(fault_root, mano_root, built, tmp_path, caplog):
    """A kill after the old store was renamed away, before the new one was renamed in: both
    folders are removed at the next start and the store is written again; the hostless
    temporaries of older versions are kept, with a warning."""
    out = Path(shutil.copytree(built, tmp_path / "out", symlinks=True))
    store = Layout.of(out, "obman", "train").lmdb("sdf_hand")
    code = ("import os, sys\nfrom hoprep.lmdb_store import write_lmdb\nrename, n = os.rename, []\n"
            "def killed_second(a, b):\n    n.append(1)\n    if len(n) == 2: os.kill(os.getpid(), 9)\n"
            "    rename(a, b)\nos.rename = killed_second\n"
            "write_lmdb(sys.argv[1], [('a', b'x')], {}, 1 << 20)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(store)],
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    left = sorted(p.name.rsplit(".", 1)[1][:3] for p in store.parent.glob(f".{store.name}.*"))
    assert proc.returncode == -9 and not store.exists() and left == ["old", "tmp"]
    hostless = [store.with_name(f".sdf_obj.lmdb.{kind}{_dead_pid()}") for kind in ("tmp", "old")]
    for p in hostless:
        p.mkdir()
    with caplog.at_level(logging.WARNING, logger="hoprep.lmdb_store"):
        build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert sorted(p for p in store.parent.iterdir() if p.name.startswith(".")) == sorted(hostless)
    assert all(f"{p}: kept" in caplog.text for p in hostless)
    assert _lmdb_items(store) == _lmdb_items(Layout.of(built, "obman", "train").lmdb("sdf_hand"))


@pytest.mark.slow
def test_concurrent_runs_on_one_output_directory(fault_root, mano_root, built, tmp_path):
    """Already survived: two shards run at once into one OUT (each removing stale temporaries
    at its start, neither touching the other's), then a whole-split run skips every pair."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cli.hoprep_main", "build-sdf-samples", "obman", str(fault_root),
           "--out", str(out), "--split", "train", "--num-samples", str(N), "--no-check",
           "--quiet", "--mano-root", str(mano_root)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    procs = [subprocess.Popen(cmd + ["--shard", f"{k}/2"], env=env) for k in (0, 1)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["skipped"] == 4 and not _temps(out)
    for sid in _ids(built):
        for key, path in _pairs(out, sid).items():
            assert path.read_bytes() == _pairs(built, sid)[key].read_bytes(), (sid, key)
    assert output_paths(out, "train", "obman")["store"].read_bytes() == \
        output_paths(built, "train", "obman")["store"].read_bytes()


def test_f15_read_only_output_fails_before_the_first_pair(fault_root, mano_root, tmp_path):
    with _tmpfs(tmp_path / "fs") as fs:
        (fs / "out").mkdir()
        subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True)
        with pytest.raises(OutputError, match="cannot write: read-only file system") as exc:
            build_sdf_samples("obman", fault_root, "train", fs / "out", mano_root=mano_root, **KW)
        assert str(fs / "out") in str(exc.value)
        assert not output_paths(fs / "out", "train", "obman")["state"].exists()  # not a pair was tried


def test_f15_read_only_score_output_fails_before_the_first_sample(perfect_pred, gt_dir, tmp_path):
    with _tmpfs(tmp_path / "fs") as fs:
        subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True)
        with pytest.raises(OutputError, match="read-only file system") as exc:
            score(perfect_pred, gt_dir, fs / "eval", conventions=CONV, progress=False)
        assert "run_tasks" not in {entry.name for entry in exc.traceback}  # raised before it


# -- 10, 11, 16, 18, 19: readers and scoring ------------------------------------------------------
def test_f10_obj_with_a_latin1_comment_is_read(gt_dir, tmp_path):
    sid = read_gt_index(gt_dir).ids[0]
    src = _gt_mesh(gt_dir, "obj", sid).read_bytes()
    path = tmp_path / "latin1.obj"
    path.write_bytes(b"# mod\xe8le export\xe9 par un outil\n" + src)
    ref = load_mesh(_gt_mesh(gt_dir, "obj", sid))
    mesh = load_mesh(path)
    assert np.array_equal(mesh.vertices, ref.vertices) and np.array_equal(mesh.faces, ref.faces)
    assert np.array_equal(read_obj(path)[0], ref.vertices)


def test_f11_two_annotations_for_one_id_name_the_file_and_the_id(gt_dir, tmp_path):
    gt = _linked_copy(gt_dir, tmp_path / "gt")
    ann_path = _gt_file(gt, "annotations")
    coco = json.loads(ann_path.read_text())
    twin = dict(coco["annotations"][0], obj_center_3d=[15.0, 0.0, 0.5])
    coco["annotations"].append(twin)
    _replace(ann_path, json.dumps(coco).encode())
    index = read_gt_index(gt)
    sample = load_gt_sample(index, twin["file_name"])
    assert sample.center is None
    why = sample.problems["center"]
    assert str(ann_path) in why and repr(twin["file_name"]) in why and "2 annotations" in why
    other = load_gt_sample(index, index.ids[1])
    assert other.center is not None and "center" not in other.problems


def test_f16_export_gt_refuses_a_millimetre_object(fault_root, mano_root, tmp_path):
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = restricted_load(root / "train" / "meta" / "00000002.pkl")
    obj = root / str(meta["obj_path"])
    v, f = read_obj(obj)
    _replace(obj, ("".join(f"v {float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in v * 1000)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)).encode())
    ds = open_dataset("obman", root, "train", mano_root=mano_root)
    info = export_ground_truth(ds, tmp_path / "gt", progress=False)
    failures = json.loads(_gt_file(tmp_path / "gt", "failures").read_text())
    assert "wrong units" in failures["00000002"] and info["n_samples"] == 3
    assert "00000002" not in json.loads(_gt_file(tmp_path / "gt", "ids").read_text())
    assert not _gt_mesh(tmp_path / "gt", "obj", "00000002").exists()


def test_f18_two_mesh_files_for_one_part_warn_in_the_status(perfect_pred, gt_dir, tmp_path):
    pred = _linked_copy(perfect_pred, tmp_path / "pred")
    sid = read_gt_index(gt_dir).ids[0]
    v, f = read_obj(_gt_mesh(gt_dir, "hand", sid))
    (pred / "sdf_mesh" / f"{sid}_hand.obj").write_bytes(_gt_mesh(gt_dir, "hand", sid).read_bytes())
    sample = load_prediction(pred, sid)
    assert sample.hand is not None and np.allclose(sample.hand.vertices, v, atol=1e-6)
    assert sample.problems["hand_mesh"] == f"warning: used {sid}_hand.ply, ignored {sid}_hand.obj"


def test_f19_zero_area_predicted_hand(perfect_pred, gt_dir, tmp_path):
    pred = _linked_copy(perfect_pred, tmp_path / "pred")
    sid = read_gt_index(gt_dir).ids[0]
    v, f = read_obj(_gt_mesh(gt_dir, "hand", sid))
    ply = pred / "sdf_mesh" / f"{sid}_hand.ply"
    ply.unlink()
    _write_ply(ply, np.outer(v[:, 0], [1.0, 1.0, 1.0]) + [0.0, 0.0, 0.5], f)
    res = score(pred, gt_dir, tmp_path / "eval", conventions=CONV, metrics=METRICS, progress=False)
    row = next(r for r in res.rows if r["id"] == sid)
    assert "hand_mesh" in row["status"] and "zero surface area" in row["status"]
    assert "obj_mesh" not in row["status"]  # the object is not blamed
    assert np.isnan(row["contact_ratio_pct"]) and np.isnan(row["pen_depth_cm"])
    assert np.isnan(row["cd_obj_cm2"])  # scale-translation: the object gets the hand's transform
    assert all(np.isfinite(r["contact_ratio_pct"]) for r in res.rows if r["id"] != sid)


# -- 13, 20: leaderboard and report ---------------------------------------------------------------
def _edited_run(scored: Path, tmp_path: Path, edit) -> Path:
    """A copy of the scored run whose summary.json went through ``edit(summary)``."""
    run = Path(shutil.copytree(scored, tmp_path / "run"))
    summary = json.loads((run / "summary.json").read_text())
    edit(summary)
    (run / "summary.json").write_text(json.dumps(summary))
    return run


@pytest.mark.slow
def test_f13_run_name_is_escaped_in_md_and_csv(scored, tmp_path):
    run = _edited_run(scored, tmp_path, lambda s: s.update(
        run_name="evil<script>alert(1)</script>\nsecond line|pipe"))
    build_leaderboard([run], tmp_path / "lb", progress=False)
    md = (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "<script>" not in md and "&lt;script&gt;" in md
    row = next(line for line in md.splitlines() if "evil" in line)
    assert "second line" in row and "pipe" in row and row.count(" | ") >= 3 and "\\|pipe" in row
    page = (tmp_path / "lb" / "leaderboard.html").read_text()  # already survived: the page
    assert "<script>alert" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    csv_text = (tmp_path / "lb" / "leaderboard.csv").read_text()
    assert len(csv_text.splitlines()) == 2  # header and one row: no newline inside a field
    assert "evil<script>alert(1)</script> second line|pipe" in csv_text


@pytest.mark.slow
def test_f13_csv_field_is_not_a_spreadsheet_formula(scored, tmp_path):
    run = _edited_run(scored, tmp_path, lambda s: s.update(run_name='=HYPERLINK("x")'))
    build_leaderboard([run], tmp_path / "lb", progress=False)
    assert "'=HYPERLINK" in (tmp_path / "lb" / "leaderboard.csv").read_text()


def test_f20_non_numeric_metric_names_the_file_and_the_key(scored, tmp_path):
    run = _edited_run(scored, tmp_path, lambda s: s["metrics"]["cd_hand_cm2"].update(mean="abc"))
    with pytest.raises(InputError) as exc:
        load_run(run)
    assert str(run / "summary.json") in str(exc.value) and "metrics.cd_hand_cm2.mean" in str(exc.value)


# -- 14 and the malicious pickles that were already refused ------------------------------------------
class _Reduce:
    """Pickles into ``fn(*args)``."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def _allocations():
    core = getattr(np, "_core", None) or np.core
    return [_Reduce(bytearray, 300_000_000), _Reduce(bytes, 300_000_000),
            _Reduce(list, range(10 ** 9)), _Reduce(core.multiarray._reconstruct, np.ndarray,
                                                   (10 ** 9,), b"b")]


@pytest.mark.parametrize("case", range(4))
@pytest.mark.parametrize("protocol", [2, 5])
def test_f14_pickle_asking_for_uncarried_memory_is_refused(case, protocol):
    data = pickle.dumps(_allocations()[case], protocol=protocol)
    assert len(data) < 200
    with pytest.raises(UnsafePickleError):  # protocol 2 names range as xrange: refused too
        restricted_loads(data)


def test_f14_newobj_of_a_large_array_is_refused():
    # copyreg.__newobj__(ndarray, shape): protocol 2's way to call ndarray.__new__
    data = (b"\x80\x02ccopyreg\n__newobj__\ncnumpy\nndarray\nJ\x00\xca\x9a;\x85\x86R.")
    with pytest.raises(UnsafePickleError, match="memory the file does not carry"):
        restricted_loads(data)


@pytest.mark.parametrize("payload", [
    _Reduce(os.system, "touch {marker}"),
    _Reduce(subprocess.call, ["touch", "{marker}"]),
    _Reduce(eval, "open({marker!r}, 'w')"),
    _Reduce(__import__, "os"),
], ids=["os.system", "subprocess.call", "eval", "__import__"])
def test_malicious_meta_pickle_is_refused_per_pair(payload, fault_root, mano_root, tmp_path):
    """Already survived: a code-running meta file fails its pair, never runs, the others build."""
    marker = tmp_path / "ran"
    args = tuple(a.format(marker=str(marker)) if isinstance(a, str) else
                 [x.format(marker=str(marker)) for x in a] if isinstance(a, list) else a
                 for a in payload.args)
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta" / "00000001.pkl"
    _replace(meta, pickle.dumps({"verts_3d": _Reduce(payload.fn, *args)}, protocol=2))
    summary = build_sdf_samples("obman", root, "train", tmp_path / "out", mano_root=mano_root, **KW)
    assert summary["counts"]["ok"] == 3 and str(meta) in summary["failures"]["00000001"]
    assert not marker.exists()


# -- already survived: the atomic writers ---------------------------------------------------------
def test_interrupted_atomic_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert path.read_text() == "old" and _temps(tmp_path) == []


def _root_of(built: Path) -> Path:
    return Path(json.loads(output_paths(built, "train", "obman")["summary"].read_text())["options"]["root"])


def _mano_of(built: Path) -> Path:
    return Path(json.loads(output_paths(built, "train", "obman")["summary"].read_text())["options"]["mano_root"])


def test_f09_link_dir_removes_a_killed_runs_temporary_link(tmp_path):
    from hoprep.layout import link_dir

    host = owner_tag().split("-", 1)[1]
    target = tmp_path / "images"
    target.mkdir()
    parent = tmp_path / "data" / "train"
    parent.mkdir(parents=True)
    # what a run killed between making its temporary link and renaming it leaves behind
    stale = parent / f".rgb.{_dead_pid()}-{host}.abcdefgh.tmp"
    kept = parent / f".rgb.{_dead_pid()}-otherhost.abcdefgh.tmp"   # another host's: alive for all we know
    for p in (stale, kept):
        os.symlink(target, p, target_is_directory=True)
    link_dir(parent / "rgb", target)
    assert (parent / "rgb").is_symlink() and (parent / "rgb").resolve() == target.resolve()
    assert not os.path.lexists(stale) and os.path.lexists(kept)
    assert sorted(p.name for p in parent.iterdir()) == sorted(["rgb", kept.name])


# -- ground truth and score folders ---------------------------------------
def _tree_state(root: Path) -> dict[str, bytes | str]:
    """Every file's bytes and every link's target under ``root`` (links not followed)."""
    state: dict[str, bytes | str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            rel = str(path.relative_to(root))
            if path.is_symlink():
                state[rel] = os.readlink(path)
            else:
                state[rel] = path.read_bytes() if path.is_file() else "(folder)"
    return state


def _hoeval(argv: list[str], capsys) -> tuple[int, str]:
    from cli.hoeval_main import main as hoeval_main

    capsys.readouterr()
    rc = hoeval_main(argv)
    return rc, capsys.readouterr().err


def _killed_run(code: str, *args) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter whose ``os.replace`` kills the process (SIGKILL)
    after the rename that ``kill_after(dst)`` (defined by ``code``) says is the last."""
    prelude = ("import os, sys\nreplace = os.replace\n"
               "def killing_replace(src, dst, **kw):\n    replace(src, dst, **kw)\n"
               "    if kill_after(str(dst)): os.kill(os.getpid(), 9)\n"
               "os.replace = killing_replace\n")
    return subprocess.run([sys.executable, "-c", prelude + code, *map(str, args)],
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})


@pytest.mark.parametrize("damage", ["empty", "unreadable"])
def test_export_gt_of_an_empty_split_is_refused_and_touches_nothing(damage, fault_root, mano_root,
                                                                    gt_dir, tmp_path, capsys):
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta"
    for path in meta.glob("*.pkl"):
        path.unlink() if damage == "empty" else _replace(path, b"not a pickle")
    out = Path(shutil.copytree(gt_dir, tmp_path / "gt", symlinks=True))
    before = _tree_state(out)
    capsys.readouterr()
    rc = hoprep_main(["export-gt", "obman", str(root), "--out", str(out), "--split", "train",
                      "--mano-root", str(mano_root), "--no-progress"])
    err = capsys.readouterr().err
    line = err.strip().splitlines()[-1]
    assert rc == 1 and line.startswith(f"hoprep export-gt: error: {meta}: "), err
    if damage == "unreadable":  # each sample's own line, then the one error line
        assert "of 4 listed, 4 unreadable" in line and err.count("skipped") == 4
    assert _tree_state(out) == before
    assert len(read_gt_index(out).ids) == 4  # the earlier export still scores


@pytest.mark.slow
def test_killed_re_export_is_refused_by_score_until_exported_again(fault_root, mano_root, gt_dir,
                                                                   perfect_pred, tmp_path, capsys):
    out = Path(shutil.copytree(gt_dir, tmp_path / "gt", symlinks=True))
    code = ("meshes = []\ndef kill_after(dst):\n    meshes.append(dst.endswith('.obj'))\n"
            "    return sum(meshes) == 1\n"
            "from hoprep.datasets import open_dataset\n"
            "from hoprep.datasets.export import export_ground_truth\n"
            "export_ground_truth(open_dataset('obman', sys.argv[1], 'train', mano_root=sys.argv[2]),"
            " sys.argv[3], progress=False)\n")
    proc = _killed_run(code, fault_root, mano_root, out)  # killed after its first mesh
    assert proc.returncode == -9
    info = find_gt_info(out)
    assert json.loads(info.read_text())["export_state"] == "in progress"
    rc, err = _hoeval(["score", str(perfect_pred), "--gt", str(out), "--out", str(tmp_path / "eval"),
                       "--points", "2000", "--metrics", "surface", "--no-progress"], capsys)
    line = _one_error_line(err)
    assert rc == 1 and line.startswith(f"hoeval score: error: {info}: ") and "did not finish" in line
    assert not (tmp_path / "eval").exists()
    export_ground_truth(open_dataset("obman", fault_root, "train", mano_root=mano_root), out,
                        progress=False)
    assert json.loads(info.read_text())["export_state"] == "complete"
    assert read_gt_index(out).ids == read_gt_index(gt_dir).ids


def _km(path: Path) -> None:
    """Rewrite the predicted mesh ``path`` (binary PLY) in kilometres."""
    mesh = trimesh.load(path, process=False)
    path.unlink()
    _write_ply(path, mesh.vertices * 1e-3, mesh.faces)


@pytest.mark.parametrize("protocol", ["gsdf", "exact"])
def test_meshes_in_kilometres_are_refused_naming_the_unit(protocol, perfect_pred, gt_dir, tmp_path):
    from hoeval.metrics.conventions import for_protocol

    pred = _linked_copy(perfect_pred, tmp_path / "pred")
    both, obj_only = read_gt_index(gt_dir).ids[:2]
    for sid, parts in ((both, ("hand", "obj")), (obj_only, ("obj",))):
        for part in parts:
            _km(pred / "sdf_mesh" / f"{sid}_{part}.ply")
    res = score(pred, gt_dir, tmp_path / "eval", conventions=for_protocol(protocol, n_points=2000),
                metrics=["surface"], progress=False)
    rows = {r["id"]: r for r in res.rows}
    for sid, parts in ((both, ("hand", "obj")), (obj_only, ("obj",))):
        for part in parts:
            assert (f"pred {part}_mesh: {pred / 'sdf_mesh' / f'{sid}_{part}.ply'}: bounding box is "
                    in rows[sid]["status"]), rows[sid]["status"]
        assert rows[sid]["status"].count("wrong units? meshes must be in metres, not kilometres") == len(parts)
        assert np.isnan(rows[sid]["cd_obj_cm2"])
    assert np.isnan(rows[both]["cd_hand_cm2"]) and np.isfinite(rows[obj_only]["cd_hand_cm2"])
    assert all(r["status"] == "ok" for sid, r in rows.items() if sid not in (both, obj_only))
    assert res.summary["metrics"]["cd_obj_cm2"]["count"] == len(rows) - 2  # the refused ones not in it


def _scored_value(scored: Path, metric: str, sid: str) -> float:
    run = load_run(scored)
    return float(run.values(metric)[run.ids.index(sid)])


def test_gt_object_in_kilometres_is_refused(perfect_pred, gt_dir, scored, tmp_path):
    gt = _linked_copy(gt_dir, tmp_path / "gt")
    sid = read_gt_index(gt).ids[0]
    path = _gt_mesh(gt, "obj", sid)
    v, f = read_obj(path)
    _replace(path, ("".join(f"v {float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in v * 1e-3)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)).encode())
    res = score(perfect_pred, gt, tmp_path / "eval", conventions=CONV, metrics=["surface"],
                progress=False)
    row = next(r for r in res.rows if r["id"] == sid)
    assert row["status"].startswith(f"gt obj_mesh: {path}: bounding box is ")
    assert "(< 0.002 m): wrong units? meshes must be in metres, not kilometres" in row["status"]
    assert np.isnan(row["cd_obj_cm2"]) and row["cd_hand_cm2"] == _scored_value(scored, "cd_hand_cm2", sid)


def _nested(depth: int) -> str:
    return '{"joints": ' + "[" * depth + "]" * depth + "}"


def test_deeply_nested_json_names_the_file_and_the_meshes_are_scored(perfect_pred, gt_dir, scored, tmp_path):
    pred = _linked_copy(perfect_pred, tmp_path / "pred")
    sid = read_gt_index(gt_dir).ids[0]
    hand_pose = pred / "hand_pose" / f"{sid}.json"
    _replace(hand_pose, _nested(100_000).encode())
    res = score(pred, gt_dir, tmp_path / "eval", conventions=CONV,
                metrics=["surface", "hand_joints"], progress=False)
    row = next(r for r in res.rows if r["id"] == sid)
    assert row["status"] == f"pred joints: {hand_pose}: not readable JSON (nested too deeply)"
    assert np.isnan(row["e_hand_cm"])
    assert all(row[m] == _scored_value(scored, m, sid) for m in ("cd_hand_cm2", "cd_obj_cm2"))


def test_deeply_nested_gt_and_summary_json_name_the_file(gt_dir, scored, tmp_path):
    gt = _linked_copy(gt_dir, tmp_path / "gt")
    ann_path = _gt_file(gt, "annotations")
    _replace(ann_path, _nested(100_000).encode())
    with pytest.raises(InputError, match="nested too deeply") as exc:
        read_gt_index(gt)
    assert exc.value.path == ann_path
    run = _linked_copy(scored, tmp_path / "run")
    _replace(run / "summary.json", _nested(100_000).encode())
    with pytest.raises(InputError, match="nested too deeply") as exc:
        load_run(run)
    assert exc.value.path == run / "summary.json"


def test_score_records_the_hash_of_its_csv(scored):
    import hashlib

    summary = json.loads((scored / "summary.json").read_text())
    assert summary["per_sample_sha256"] == hashlib.sha256((scored / "per_sample.csv").read_bytes()).hexdigest()
    assert tuple(load_run(scored).ids) == read_gt_index(summary["gt_dir"]).ids


@pytest.mark.slow
def test_score_killed_between_its_renames_is_refused_by_every_reader(scored, perfect_pred, gt_dir,
                                                                     tmp_path, capsys):
    pred = _linked_copy(perfect_pred, tmp_path / "pred")
    sid = read_gt_index(gt_dir).ids[0]
    (pred / "sdf_mesh" / f"{sid}_obj.ply").unlink()  # another run: other rows
    run = Path(shutil.copytree(scored, tmp_path / "run"))
    code = ("renames = []\ndef kill_after(dst):\n    renames.append(dst)\n    return len(renames) == 1\n"
            "from hoeval.metrics import Conventions\nfrom hoeval.score import score\n"
            "score(sys.argv[1], sys.argv[2], sys.argv[3], conventions=Conventions(n_points=2000),"
            " metrics=['surface', 'contact'], progress=False)\n")
    proc = _killed_run(code, pred, gt_dir, run)
    assert proc.returncode == -9
    assert (run / "per_sample.csv").read_bytes() != (scored / "per_sample.csv").read_bytes()
    assert (run / "summary.json").read_bytes() == (scored / "summary.json").read_bytes()
    with pytest.raises(InputError) as exc:
        load_run(run)
    message = str(exc.value)
    assert str(run / "per_sample.csv") in message and str(run / "summary.json") in message
    assert "different runs" in message
    for argv in (["report", str(run), "--gallery", "0"],
                 ["leaderboard", str(scored), str(run), "--out", str(tmp_path / "lb")]):
        rc, err = _hoeval(argv + ["--no-progress"], capsys)
        line = _one_error_line(err)
        assert rc == 1 and str(run / "per_sample.csv") in line and str(run / "summary.json") in line
    assert not (run / "report.html").exists() and not (tmp_path / "lb" / "leaderboard.md").exists()


@pytest.mark.slow  # three worker processes start (3-5 s each)
def test_score_with_a_killed_worker_scores_every_sample(scored, perfect_pred, gt_dir, tmp_path):
    """SIGKILL of a worker of a real two-worker score while its samples are in flight: each
    sample lost with the pool is scored again on a fresh worker; the files are those of one
    worker."""
    import multiprocessing
    import signal
    import threading
    import time

    killed: list[int] = []
    done = threading.Event()

    def kill_the_first_worker():  # the pool's workers are this process's only children
        while not killed and not done.is_set():
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)
                break
            time.sleep(0.01)

    killer = threading.Thread(target=kill_the_first_worker)
    killer.start()
    try:
        res = score(perfect_pred, gt_dir, tmp_path / "eval", conventions=CONV, metrics=METRICS,
                    workers=2, progress=False)
    finally:
        done.set()
        killer.join()
    assert len(killed) == 1 and res.summary["status_counts"]["error"] == 0
    assert (tmp_path / "eval" / "per_sample.csv").read_bytes() == (scored / "per_sample.csv").read_bytes()


class _KillsItsWorker:
    """A runner task that kills its own process (SIGKILL) at one id, every time it is run."""

    def __init__(self, fatal: str):
        self.fatal = fatal

    def __call__(self, id):
        from hoprep.runner import Outcome

        if id == self.fatal:
            os.kill(os.getpid(), 9)
        return Outcome(id)

    def outputs(self, id):
        return []


@pytest.mark.slow  # three pools start, one after the other (each worker imports this module)
def test_a_worker_killed_by_one_id_fails_only_that_id():
    from hoprep.runner import run_tasks

    ids = [f"{i:03d}" for i in range(8)]  # all in flight at once (4 x 2 workers)
    summ = run_tasks(_KillsItsWorker("004"), ids, workers=2, progress=False)
    assert [o.id for o in summ.by_status("failed")] == ["004"]
    assert summ.outcomes[4].error.startswith("worker process died, twice")
    assert summ.counts["ok"] == 7  # the others in flight with it were run again, alone


# -- run files: locks, empty splits, markers, disk -------------------------
def _tree(root: Path, but: tuple[str, ...] = ()) -> dict[str, object]:
    """Every entry under ``root``: a file's bytes, a link's target, a folder's name (``but``:
    names left out). Two equal trees mean nothing under ``root`` was touched."""
    tree: dict[str, object] = {}
    for p in sorted(root.rglob("*")):
        if p.name in but:
            continue
        rel = str(p.relative_to(root))
        tree[rel] = (os.readlink(p) if p.is_symlink() else "dir" if p.is_dir() else p.read_bytes())
    return tree


def _build_cli(root: Path, out: Path, mano_root: Path, *extra: str) -> list[str]:
    return ["build-sdf-samples", "obman", str(root), "--out", str(out), "--split", "train",
            "--num-samples", str(N), "--no-check", "--quiet", "--mano-root", str(mano_root), "--lmdb", *extra]


def test_empty_meta_directory_is_refused_and_touches_nothing(fault_root, mano_root, built, tmp_path, capsys):
    out = Path(shutil.copytree(built, tmp_path / "out", symlinks=True))
    before = _tree(out)
    root = tmp_path / "r"
    for name in ("meta", "rgb", "segm"):
        (root / "train" / name).mkdir(parents=True)
    capsys.readouterr()
    rc = hoprep_main(_build_cli(root, out, mano_root))
    line = _one_error_line(capsys.readouterr().err)
    assert rc == 1 and str(root / "train" / "meta") in line and "lists no obman train pair" in line
    assert _tree(out) == before


def test_split_file_with_no_usable_id_is_refused_and_touches_nothing(fault_root, mano_root, built,
                                                                     tmp_path, capsys):
    out = Path(shutil.copytree(built, tmp_path / "out", symlinks=True))
    before = _tree(out)
    for name, ids in (("empty.json", []), ("unusable.json", ["..", "../.."])):
        split_file = tmp_path / name
        split_file.write_text(json.dumps(ids))
        capsys.readouterr()
        rc = hoprep_main(_build_cli(fault_root, out, mano_root, "--split-file", str(split_file)))
        line = _one_error_line(capsys.readouterr().err)
        assert rc == 1 and str(split_file) in line, line
        assert ("none of the 2 listed ids can be used" in line) == bool(ids), line
        assert _tree(out) == before


_HOLD_LOCK = ("import sys, time\nfrom hoprep.io import shared_lock\n"
              "with shared_lock(sys.argv[1], sys.argv[2]):\n    print('held', flush=True)\n    time.sleep(600)\n")


def test_run_with_other_options_is_refused_while_another_holds_the_lock(fault_root, mano_root, built,
                                                                        tmp_path, capsys):
    """A live run of other options (another seed) holds the split's lock: the run stops with
    one line naming the lock file and that run's pid and host, and touches nothing. Once that
    run is killed (SIGKILL: its holder entry stays in the file), the lock is stale and the
    next run takes it over; the shards of one run share it (test_concurrent_runs_...)."""
    from hoprep.pipeline.build import lock_path

    out = Path(shutil.copytree(built, tmp_path / "out", symlinks=True))
    before = _tree(out)
    lock = lock_path(Layout.of(out, "obman", "train"))
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(lock), "another-fingerprint"],
                              stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    try:
        assert holder.stdout.readline().strip() == "held"
        capsys.readouterr()
        rc = hoprep_main(_build_cli(fault_root, out, mano_root))
        line = _one_error_line(capsys.readouterr().err)
        assert rc == 1 and str(lock) in line and f"pid {holder.pid} on host" in line, line
        assert {k: v for k, v in _tree(out).items() if "run.lock" not in k} == before
    finally:
        subprocess.run(["kill", "-9", str(holder.pid)], check=True)
        holder.wait()
    assert lock.is_file()  # the killed holder left its entry
    summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["skipped"] == 4 and not lock.exists()  # taken over, then released


def test_run_files_are_made_only_from_this_runs_markers(fault_root, mano_root, built, tmp_path):
    """A marker of another fingerprint is not done (the pair is computed again); a marker
    rewritten under another fingerprint while the run ran stops the run files naming it."""
    from hoprep.pipeline.build import _write_annotations

    out = Path(shutil.copytree(built, tmp_path / "out"))
    state = output_paths(out, "train", "obman")["state"]
    rec = json.loads((state / "00000001.json").read_text())
    (state / "00000001.json").write_text(json.dumps({**rec, "fingerprint": "0" * 64}))
    summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["skipped"] == 3 and summary["counts"]["ok"] == 4
    assert json.loads((state / "00000001.json").read_text())["fingerprint"] == summary["fingerprint"]
    (state / "00000002.json").write_text(json.dumps({**rec, "fingerprint": "0" * 64}))
    with pytest.raises(HoprepError, match=r"00000002\.json: written by a run with other options"):
        _write_annotations(tmp_path / "a.json", state, _ids(out), summary["fingerprint"])


def test_bit_flipped_sample_file_is_named_and_computed_again(fault_root, mano_root, built, tmp_path, caplog):
    out = Path(shutil.copytree(built, tmp_path / "out"))
    flipped = _pairs(out, "00000001")["hand"]
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0x10  # same size: the marker's sizes still match
    _replace(flipped, bytes(data))
    with pytest.raises(InputError, match="cannot read sample file") as exc:
        from hoprep.store import read_sample_file
        read_sample_file(flipped)
    assert exc.value.path == flipped
    (output_paths(out, "train", "obman")["state"] / "00000002.json").unlink()  # the store is rebuilt
    with caplog.at_level(logging.WARNING, logger="hoprep.pipeline"):
        summary = build_sdf_samples("obman", fault_root, "train", out, mano_root=mano_root, **KW)
    assert summary["counts"]["ok"] == 4 and summary["counts"]["skipped"] == 2
    assert f"{flipped}: cannot read sample file" in caplog.text and "00000001 is computed again" in caplog.text
    assert flipped.read_bytes() == _pairs(built, "00000001")["hand"].read_bytes()
    assert output_paths(out, "train", "obman")["store"].read_bytes() == \
        output_paths(built, "train", "obman")["store"].read_bytes()


def test_disk_full_during_the_lmdb_stores_names_the_store_and_keeps_the_old_ones(built, tmp_path, capsys):
    with _tmpfs(tmp_path / "fs", size="8m") as fs:
        out = Path(shutil.copytree(built, fs / "out", symlinks=True))
        paths, layout = output_paths(out, "train", "obman"), Layout.of(out, "obman", "train")
        stores = {name: _lmdb_items(layout.lmdb(name)) for name in ("rgb", "segm", "sdf_hand", "sdf_obj")}
        store = paths["store"].read_bytes()
        paths["store"].unlink()  # the run files are written again
        _fill(fs, leave=len(store) + (256 << 10))  # the HDF5 store fits, the image stores do not
        capsys.readouterr()
        rc = hoprep_main(_build_cli(_root_of(built), out, _mano_of(built)))
        stdout = capsys.readouterr().out
        summary = json.loads(paths["summary"].read_text())
        error = summary["outputs"]["lmdb_error"]
        assert rc == 1 and "no space left on device" in error and ".lmdb" in error, error
        assert f"LMDB stores not written: {error}" in stdout
        assert paths["store"].read_bytes() == store  # the other run files stand
        # all four stores or none: the earlier ones are intact, no temporary is left
        assert {name: _lmdb_items(layout.lmdb(name)) for name in stores} == stores
        assert not _temps(out) and not list(layout.lmdb("rgb").parent.glob(".*.lmdb.*"))


def test_run_that_does_not_fit_is_refused_before_the_first_pair(fault_root, mano_root, tmp_path, capsys):
    with _tmpfs(tmp_path / "fs") as fs:
        out = fs / "out"
        rc = hoprep_main(["build-sdf-samples", "obman", str(fault_root), "--out", str(out),
                          "--split", "train", "--num-samples", "20000", "--no-check", "--quiet",
                          "--mano-root", str(mano_root)])
        line = _one_error_line(capsys.readouterr().err)
        assert rc == 1 and "not enough free space" in line and "--no-space-check" in line
        m = re.search(r"needs about [\d.]+ MB \((\d+) bytes.*and [\d.]+ MB \((\d+) bytes\) are free", line)
        assert m and int(m.group(2)) == shutil.disk_usage(fs).free < int(m.group(1)), line
        assert not out.exists()  # refused before anything was made


def test_estimate_bounds_the_written_output(built, capsys):
    """The printed estimate is an upper bound of what a build writes, within a factor 2 of
    it (the rgb / segm links hold no bytes of ours); output_bytes counts every file."""
    from hoprep.pipeline.build import OUTPUT_PARTS, estimate_bytes, output_bytes
    from hoprep.pipeline.config import BuildOptions, SamplingOptions

    opts = BuildOptions("obman", str(_root_of(built)), "train", str(built), sampling=SamplingOptions(N),
                        lmdb=True)
    files = [p for p in Path(built).rglob("*") if p.is_file() and not p.is_symlink()
             and ".hoprep_object_cache" not in p.parts and p.name != "run_summary.json"]
    written = sum(p.stat().st_size for p in files)
    estimate = estimate_bytes(opts, 4)
    assert written <= estimate["total"] <= 2 * written, (written, estimate)
    measured = output_bytes(built, "train", "obman")
    summary = output_paths(built, "train", "obman")["summary"].stat()
    assert measured["pairs"] == 4 and measured["total"]["bytes"] == written + summary.st_size
    assert measured["total"]["disk_bytes"] == sum(p.stat().st_blocks * 512 for p in files) + summary.st_blocks * 512
    assert sum(measured[part]["per_pair"] for part in OUTPUT_PARTS) == pytest.approx(measured["total"]["bytes"] / 4)
    for part in ("npz", "hdf5", "lmdb"):
        assert 0 < measured[part]["bytes"] <= estimate[part], part
    without = estimate_bytes(dataclasses.replace(opts, lmdb=False), 4)
    assert without["lmdb"] == 0 and without["total"] == estimate["total"] - estimate["lmdb"]
    rc = hoprep_main(["build-sdf-samples", "obman", str(_root_of(built)), "--out", str(built),
                      "--split", "train", "--num-samples", str(N), "--no-check", "--lmdb",
                      "--mano-root", str(_mano_of(built))])
    assert rc == 0
    err = capsys.readouterr().err
    assert "obman train: 4 pairs, estimated output" in err and "0 to compute" in err and " free on " in err


def test_resume_with_the_dataset_root_spelled_otherwise(fault_root, mano_root, built, tmp_path, monkeypatch):
    out = Path(shutil.copytree(built, tmp_path / "out"))
    monkeypatch.chdir(fault_root.parent)
    os.symlink(mano_root, tmp_path / "mano_link")
    summary = build_sdf_samples("obman", fault_root.name, "train", out, mano_root=tmp_path / "mano_link",
                                **KW)
    assert summary["counts"]["skipped"] == 4


@pytest.mark.slow
def test_edited_input_is_computed_again_with_one_warning(fault_root, mano_root, tmp_path, caplog):
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta" / "00000002.pkl"
    _replace(meta, meta.read_bytes())  # a file of its own, to edit
    out = tmp_path / "out"
    first = build_sdf_samples("obman", root, "train", out, mano_root=mano_root, **KW)
    samples = _pairs(out, "00000002")["hand"].read_bytes()
    st = meta.stat()
    os.utime(meta, ns=(st.st_atime_ns, st.st_mtime_ns + 10 ** 9))  # saved again, one second later
    with caplog.at_level(logging.WARNING, logger="hoprep.runner"):
        again = build_sdf_samples("obman", root, "train", out, mano_root=mano_root, **KW)
    assert first["counts"]["ok"] == again["counts"]["ok"] == 4 and again["counts"]["skipped"] == 3
    lines = [r.getMessage() for r in caplog.records if "input files changed" in r.getMessage()]
    assert lines == [f"1 ids whose input files changed since their completion marker are computed "
                     f"again (e.g. 00000002: {os.path.realpath(meta)})"]
    assert _pairs(out, "00000002")["hand"].read_bytes() == samples


@pytest.mark.slow
def test_two_runs_with_other_seeds_into_one_output_do_not_mix(fault_root, mano_root, tmp_path):
    """Seed 1 (2 workers) and seed 0 (1 worker) started into one OUT while the first runs: the
    second is refused at its start (or, had the first already ended, runs after it); either
    way every id the run files list has the summary's fingerprint in its marker, and the
    HDF5 store and the LMDB store hold that marker's npz samples."""
    from hoprep.lmdb_store import pack_sdf
    from hoprep.pipeline.build import lock_path
    from hoprep.store import SampleStore, read_sample_file

    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    cmd = [sys.executable, "-m", "cli.hoprep_main", *_build_cli(fault_root, out, mano_root)]
    first = subprocess.Popen(cmd + ["--seed", "1", "--workers", "2"], env=env, stderr=subprocess.PIPE, text=True)
    lock = lock_path(Layout.of(out, "obman", "train"))
    while not lock.exists() and first.poll() is None:
        time.sleep(0.01)
    second = subprocess.run(cmd + ["--seed", "0"], env=env, capture_output=True, text=True, timeout=300)
    assert first.wait(timeout=300) == 0
    if second.returncode:  # refused: one line naming the lock and the first run
        line = _one_error_line(second.stderr)
        assert str(lock) in line and f"pid {first.pid} on host" in line, line
    paths = output_paths(out, "train", "obman")
    summary = json.loads(paths["summary"].read_text())
    assert summary["options"]["seed"] == (1 if second.returncode else 0)
    layout = Layout.of(out, "obman", "train")
    with contextlib.closing(lmdb.open(str(layout.lmdb("sdf_hand")), readonly=True, lock=False)) as env_, \
            env_.begin() as txn, SampleStore(paths["store"]) as store:
        for sid in _ids(out):
            marker = json.loads((paths["state"] / f"{sid}.json").read_text())
            assert marker["fingerprint"] == summary["fingerprint"], sid
            hand = read_sample_file(_pairs(out, sid)["hand"])
            assert np.array_equal(store.read(sid)["hand"]["pos"], hand["pos"]), sid
            packed, _, _ = pack_sdf(hand, True, N)
            assert txn.get(sid.encode()) == packed.tobytes(), sid


# -- listings, hostile files and messages -----------------------------------
def test_listed_names_that_are_not_files_are_listing_failures(fault_root, mano_root, tmp_path, caplog):
    """A link farm whose share is offline (a dangling link), a link loop, a directory named
    like a meta file and a link to a directory: each is a listing failure naming the path and
    the reason, in the run summary and as a warning (which the console prints), and the exit
    code is 1; the four pairs are built."""
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta"
    os.symlink(tmp_path / "share" / "00000010.pkl", meta / "00000010.pkl")
    os.symlink(meta / "00000011.pkl", meta / "00000011.pkl")
    (meta / "00000012.pkl").mkdir()
    os.symlink(tmp_path, meta / "00000013.pkl")
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING, logger="hoprep.datasets"):
        rc = hoprep_main(_build_cli(root, out, mano_root, "--no-lmdb"))
    warned = [r.getMessage() for r in caplog.records if r.name == "hoprep.datasets"]
    summary = json.loads(output_paths(out, "train", "obman")["summary"].read_text())
    listing = summary["listing_failures"]
    assert rc == 1 and summary["counts"]["ok"] == 4 and sorted(listing) == [
        "00000010", "00000011", "00000012", "00000013"]
    reasons = {"00000010": "which does not exist", "00000011": "symbolic link loop",
               "00000012": "a directory, not a file", "00000013": "link to the directory"}
    for sid, reason in reasons.items():
        assert listing[sid].startswith(f"{meta / sid}.pkl: ") and reason in listing[sid]
        assert warned.count(listing[sid]) == 1
    assert str(tmp_path / "share" / "00000010.pkl") in listing["00000010"]


@pytest.mark.slow
def test_dexycb_sequence_behind_a_dangling_link_is_a_failure_and_keeps_the_split(tmp_path, mano_root):
    """A DexYCB sequence folder that is a link to an offline share is a listing failure
    naming it, and still counts in the split rule's sequence index (s0 keeps every 5th
    sequence for val/test): the other sequences keep their split."""
    from hoprep.synth.dexycb import generate

    root = tmp_path / "dexycb"
    generate(root, seed=0, num_subjects=1, num_sequences=6, num_serials=1, num_frames=5,
             workers=1, mano_root=mano_root)
    kw = {"mano_root": mano_root, "check_images": False, "frame_step": 1}
    before = open_dataset("dexycb", root, "train", **kw).ids()
    subject = next(p for p in root.iterdir() if "subject" in p.name)
    first = sorted(p for p in subject.iterdir() if p.is_dir())[0]
    shutil.rmtree(first)
    os.symlink(tmp_path / "share" / first.name, first)
    ds = open_dataset("dexycb", root, "train", **kw)
    key = f"{int(subject.name.rsplit('-', 1)[1])}_{first.name}"
    assert ds.ids() == [i for i in before if not i.startswith(key)] != before
    assert ds.failures[key].startswith(f"{first}: ") and "which does not exist" in ds.failures[key]


def _no_dac_override(code: str) -> str:
    """Python source that runs ``code`` as root without the capabilities that let root read
    any file (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH), dropped from the bounding, permitted
    and effective sets: file permissions then hold for root as for a service account."""
    return ("import ctypes, os, sys\nlibc = ctypes.CDLL(None, use_errno=True)\n"
            "for cap in (1, 2):\n    assert libc.prctl(24, cap, 0, 0, 0) == 0  # PR_CAPBSET_DROP\n"
            "class H(ctypes.Structure):\n    _fields_ = [('v', ctypes.c_uint32), ('pid', ctypes.c_int)]\n"
            "class D(ctypes.Structure):\n    _fields_ = [('e', ctypes.c_uint32), ('p', ctypes.c_uint32), "
            "('i', ctypes.c_uint32)]\n"
            "h, d = H(0x20080522, 0), (D * 2)()\nassert libc.capget(ctypes.byref(h), d) == 0\n"
            "d[0].e &= ~6; d[0].p &= ~6; d[0].i &= ~6\nassert libc.capset(ctypes.byref(h), d) == 0\n"
            + code)


@pytest.mark.slow
def test_unreadable_meta_fails_its_pair_and_the_others_are_built(fault_root, mano_root, tmp_path):
    """A meta file without read permission (mode 000, read by a process without the
    capabilities that let root ignore permissions: real EACCES, as a service account meets
    it) fails its own pair, the error naming the file; the grouping step (which reads every
    meta) and the three other pairs go on."""
    if os.geteuid() != 0:
        pytest.skip("the capability drop needs root (CI runs the suite as root)")
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta" / "00000001.pkl"
    _replace(meta, (fault_root / "train" / "meta" / "00000001.pkl").read_bytes())
    meta.chmod(0)
    out = tmp_path / "out"
    probe = _no_dac_override(f"try:\n    open({str(meta)!r}, 'rb')\nexcept PermissionError:\n"
                             "    sys.exit(0)\nsys.exit(3)\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    if subprocess.run([sys.executable, "-c", probe], env=env).returncode != 0:
        pytest.skip("capabilities cannot be dropped here")
    code = _no_dac_override("from cli.hoprep_main import main\nsys.exit(main(sys.argv[1:]))\n")
    proc = subprocess.run([sys.executable, "-c", code,
                           *_build_cli(root, out, mano_root, "--no-lmdb")], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    summary = json.loads(output_paths(out, "train", "obman")["summary"].read_text())
    assert summary["counts"]["ok"] == 3 and list(summary["failures"]) == ["00000001"]
    assert f"{meta}: cannot read file (Permission denied)" in summary["failures"]["00000001"]
    assert "Traceback" not in proc.stderr


def test_memory_bomb_meta_fails_its_own_pair(fault_root, mano_root, tmp_path):
    """A meta of a few hundred bytes whose ``coords_3d`` is a list holding one list twice,
    60 levels deep (2**60 values once converted), fails its pair naming the file; the others
    are built."""
    x = [0.0, 0.0, 0.0]
    for _ in range(60):
        x = [x, x]
    root = _linked_copy(fault_root, tmp_path / "root")
    meta = root / "train" / "meta" / "00000001.pkl"
    good = restricted_load(fault_root / "train" / "meta" / "00000001.pkl")
    _replace(meta, pickle.dumps({**good, "coords_3d": x}, protocol=2))
    summary = build_sdf_samples("obman", root, "train", tmp_path / "out", mano_root=mano_root, **KW)
    assert summary["counts"]["ok"] == 3 and list(summary["failures"]) == ["00000001"]
    assert f"{meta}: pickle nests containers more than 32 deep" in summary["failures"]["00000001"]


def _object_file(root: Path, sid: str) -> Path:
    return root / str(restricted_load(root / "train" / "meta" / f"{sid}.pkl")["obj_path"])


def test_millimetre_object_names_its_mesh_file(fault_root, mano_root, tmp_path):
    root = _linked_copy(fault_root, tmp_path / "root")
    obj = _object_file(root, "00000002")
    v, f = read_obj(obj)
    _replace(obj, ("".join(f"v {float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in v * 1000)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)).encode())
    summary = build_sdf_samples("obman", root, "train", tmp_path / "out", mano_root=mano_root, **KW)
    error = summary["failures"]["00000002"]
    assert f"{obj}: the object mesh of 00000002 is " in error and "wrong units" in error
    export_ground_truth(open_dataset("obman", root, "train", mano_root=mano_root), tmp_path / "gt",
                        progress=False)
    failures = json.loads(_gt_file(tmp_path / "gt", "failures").read_text())
    assert failures["00000002"].startswith(f"{obj}: the object mesh of 00000002 is ")


@pytest.mark.parametrize("damage, problem", [
    ("gzip", "gzip-compressed; decompress it"),
    ("1e30", "non-finite or out-of-range coordinate (1e+30) at vertex 5 (0-based;"),
    ("NaN", "non-finite or out-of-range coordinate (NaN) at vertex 5 (0-based;"),
])
def test_object_file_messages_name_the_real_problem(fault_root, mano_root, tmp_path, damage, problem):
    """A gzip'd OBJ once said "no faces", a vertex at 1e30 "zero surface area"."""
    import gzip

    root = _linked_copy(fault_root, tmp_path / "root")
    obj = _object_file(root, "00000001")
    text = obj.read_bytes()
    if damage == "gzip":
        data = gzip.compress(text)
    else:
        lines = text.decode().splitlines(True)
        at = [i for i, line in enumerate(lines) if line.startswith("v ")][5]
        lines[at] = "v 0.01 1e30 0.02\n" if damage == "1e30" else "v 0.01 nan 0.02\n"
        data = "".join(lines).encode()
    _replace(obj, data)
    ds = open_dataset("obman", root, "train", mano_root=mano_root, check_images=False)
    assert [r.id for r in ds.iter_records(on_error=lambda *_: None)] == ["00000000", "00000002", "00000004"]
    assert ds.failures["00000001"].startswith(f"{obj}: {problem}")


def test_nan_in_a_mano_model_names_the_file_and_the_array(tmp_path):
    """Checked once, at load: before, every pair of the model failed in the hand fit with
    "SVD did not converge"."""
    from hoprep.mano.loader import load_mano
    from hoprep.mano.standin import build_standin_model

    model = dict(build_standin_model())
    model["weights"] = np.array(model["weights"])
    model["weights"][100, 3] = np.nan
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps(model, protocol=2))
    with pytest.raises(InputError) as exc:
        load_mano(tmp_path, "right")
    assert str(exc.value) == (f"{path}: key 'weights' holds 1 NaN or infinite values (a MANO "
                              "model's arrays are finite)")


@pytest.mark.slow
def test_unwritable_package_and_home_cache_the_kernels_in_the_temporary_directory(tmp_path):
    """A service account: the package installed read-only and a read-only HOME (a read-only
    tmpfs, which holds for root too). numba refused to import the geometry ("cannot cache
    function ...: no locator available"); now one warning names the temporary folder the
    kernels are cached in, and a kernel runs and is cached there."""
    with _tmpfs(tmp_path / "fs", "40m") as fs:
        shutil.copytree(Path(__file__).parents[1] / "hoprep", fs / "hoprep",
                        ignore=shutil.ignore_patterns("__pycache__"))
        (fs / "home").mkdir()
        subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True)
        (tmp_path / "tmp").mkdir()
        env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
        env.update(HOME=str(fs / "home"), TMPDIR=str(tmp_path / "tmp"), PYTHONPATH=str(fs))
        code = ("import numpy as np\nfrom hoprep.geometry import _arrays\n"
                "print(_arrays.bounds(np.eye(3))[1].tolist())\n")
        proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == "[1.0, 1.0, 1.0]"
        cache = tmp_path / "tmp" / f"hoprep-numba-cache-{os.getuid()}"
        line = _one_error_line(proc.stderr)
        assert line.startswith(f"{cache}: caching numba's compiled kernels here: ")
        assert str(fs / "hoprep" / "geometry" / "__pycache__") in line
        assert list(cache.rglob("_arrays._bounds-*.nbi"))


def test_unreadable_prediction_record_stops_the_score_naming_it(perfect_pred, gt_dir, tmp_path):
    """``prediction.json`` says whether ground truth was used at test time: never dropped."""
    pred = _linked_copy(perfect_pred, tmp_path / "pred")
    (pred / "prediction.json").write_text('{"recon_center": ')
    with pytest.raises(InputError, match="prediction.json: not readable JSON"):
        score(pred, gt_dir, tmp_path / "eval", conventions=CONV, metrics=METRICS, progress=False)
    assert not (tmp_path / "eval" / "summary.json").exists()


# -- signals, workers and arguments ------------------------------------------
def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of process ``pid`` from /proc, or None when it is gone."""
    try:
        fields = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], int(fields[1])


def _children(pid: int) -> set[int]:
    return {int(d.name) for d in Path("/proc").iterdir()
            if d.name.isdigit() and (_proc_stat(int(d.name)) or ("", 0))[1] == pid}


def _running(pids) -> set[int]:
    """The processes of ``pids`` still running (a zombie, never reaped in a container whose
    first process does not reap, has ended)."""
    return {p for p in pids if (st := _proc_stat(p)) is not None and st[0] != "Z"}


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError:
        return b""


def _workers_started(proc: subprocess.Popen, n: int, loaded: bytes = b"",
                     timeout: float = 60.0) -> set[int]:
    """Wait until ``proc`` has ``n`` pool workers (children running multiprocessing's spawn
    entry point) that each mapped a library whose path holds ``loaded`` (their start-up
    imports under way); all its children then (the workers and the resource tracker)."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the run ended before its workers started"
        kids = _children(proc.pid)
        spawned = [k for k in kids if b"spawn_main" in _read(Path("/proc") / str(k) / "cmdline")
                   and loaded in _read(Path("/proc") / str(k) / "maps")]
        if len(spawned) >= n:
            return kids
        time.sleep(0.01)
    raise AssertionError("the workers did not start")


@contextlib.contextmanager
def _cli_run(args: list[str]):
    """A real `python -m cli.hoprep_main ARGS` in its own session (a process group, as a shell
    job, with SIGINT at its default as a terminal's job has it: a test run started in the
    background of a script inherits SIGINT ignored, which the runner keeps); on the way out
    every process left of it is killed, the test's orphans included."""
    import signal

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "cli.hoprep_main", *args], env=env,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen: set[int] = set()
    try:
        yield proc, seen
    finally:
        for pid in _running(seen | {proc.pid}):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, 9)
        proc.communicate()


def _gone_within(pids: set[int], seconds: float) -> set[int]:
    """The processes of ``pids`` still running after ``seconds``."""
    import time

    deadline = time.monotonic() + seconds
    while _running(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return _running(pids)


@pytest.mark.parametrize("signum", [15, 9], ids=["SIGTERM", "SIGKILL"])
@pytest.mark.slow
def test_s12_workers_end_with_their_parent(signum, fault_root, mano_root, tmp_path):
    """SIGTERM to the parent of a `build-sdf-samples --workers 2` run ends its workers and the
    resource tracker, and the run exits 143 with one line; SIGKILL (no handler can run) ends
    them too (the parent-death signal of each worker)."""
    with _cli_run(_build_cli(fault_root, tmp_path / "out", mano_root, "--workers", "2")) as (proc, seen):
        seen |= _workers_started(proc, 2)
        os.kill(proc.pid, signum)
        proc.wait(timeout=30)
        assert _gone_within(seen, 5.0) == set()
        err = proc.stderr.read()
    if signum == 15:
        assert proc.returncode == 143 and err == "hoprep: terminated\n", err


@pytest.mark.slow
def test_s15_ctrl_c_during_worker_start_up_is_one_line(fault_root, mano_root, tmp_path):
    """Ctrl-C (SIGINT to the whole process group) while the workers import: one line, exit
    130, within a few seconds, every worker gone."""
    import time

    with _cli_run(_build_cli(fault_root, tmp_path / "out", mano_root, "--workers", "2")) as (proc, seen):
        seen |= _workers_started(proc, 2, loaded=b"numpy")
        os.killpg(proc.pid, 2)
        t0 = time.monotonic()
        proc.wait(timeout=30)
        elapsed = time.monotonic() - t0
        assert _gone_within(seen, 5.0) == set()
        out, err = proc.stdout.read(), proc.stderr.read()
    assert (proc.returncode, err, out) == (130, "hoprep: interrupted\n", "")
    assert elapsed < 5.0


_BAD_OPTIONS = [
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--workers", "0"),
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--num-samples", "0"),
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--num-samples", "1"),
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--num-samples", "-5"),
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--num-samples", "2"),
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--check-views", "0"),
    ("hoprep", ["build-sdf-samples", "obman", "ROOT", "--out", "OUT"], "--check-resolution", "0"),
    ("hoprep", ["build-sdf-samples", "dexycb", "ROOT", "--out", "OUT"], "--frame-step", "0"),
    ("hoprep", ["export-gt", "dexycb", "ROOT", "--out", "OUT"], "--frame-step", "-1"),
    ("hoprep", ["synth", "obman", "--out", "OUT", "--num", "4"], "--workers", "0"),
    ("hoprep", ["synth", "obman", "--out", "OUT"], "--num", "0"),
    ("hoprep", ["synth", "obman", "--out", "OUT", "--num", "4"], "--num-objects", "0"),
    ("hoprep", ["synth", "obman", "--out", "OUT", "--num", "4"], "--share-penetrating", "1.5"),
    ("hoprep", ["synth", "obman", "--out", "OUT", "--num", "4"], "--share-separated", "nan"),
    ("hoprep", ["synth", "dexycb", "--out", "OUT"], "--num-subjects", "11"),
    ("hoprep", ["synth", "dexycb", "--out", "OUT"], "--num-serials", "0"),
    ("hoprep", ["synth", "dexycb", "--out", "OUT"], "--num-sequences", "0"),
    ("hoprep", ["synth", "dexycb", "--out", "OUT"], "--num-frames", "1"),
    ("hoprep", ["demo", "--out", "OUT"], "--num", "2"),
    ("hoprep", ["demo", "--out", "OUT"], "--workers", "-1"),
    ("hoeval", ["score", "PRED", "--gt", "GT"], "--workers", "0"),
    ("hoeval", ["score", "PRED", "--gt", "GT"], "--voxel", "0"),
    ("hoeval", ["score", "PRED", "--gt", "GT"], "--voxel", "inf"),
    ("hoeval", ["score", "PRED", "--gt", "GT"], "--points", "0"),
    ("hoeval", ["score", "PRED", "--gt", "GT"], "--iou-points", "-3"),
    ("hoeval", ["leaderboard", "RUN", "--out", "OUT"], "--n-boot", "10"),
    ("hoeval", ["leaderboard", "RUN", "--out", "OUT"], "--gallery", "-1"),
    ("hoeval", ["report", "RUN"], "--gallery", "-1"),
]


@pytest.mark.parametrize("prog, args, option, value", _BAD_OPTIONS,
                         ids=[f"{a[0]} {o} {v}" for _, a, o, v in _BAD_OPTIONS])
def test_s19_out_of_range_numbers_are_usage_errors(prog, args, option, value, capsys):
    """A number no run can use is refused when the command line is parsed: exit 2 and a usage
    line naming the option, before anything is read or written (not one failure per pair)."""
    from cli import hoeval_main, hoprep_main

    argv = [*args, option, value]
    parser = (hoprep_main if prog == "hoprep" else hoeval_main).build_parser(argv)
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument {option}: must be" in err, err


def test_s19_the_smallest_usable_num_samples_is_accepted(fault_root, mano_root, tmp_path):
    """The minimum --num-samples the parser takes (one surface point drawn twice, one
    uniform point) builds a pair: the check refuses no count the recipe can split."""
    from cli.hoprep_commands.build_sdf_samples import min_num_samples
    from hoprep.geometry.sampling import near_surface_count

    n = min_num_samples()
    assert near_surface_count(n) == 2 and n - near_surface_count(n) == 1
    argv = _build_cli(fault_root, tmp_path / "out", mano_root, "--workers", "1")
    argv[argv.index("--num-samples") + 1] = str(n)
    from cli.hoprep_main import build_parser
    assert build_parser(argv).parse_args(argv).num_samples == n


def test_s20_console_lists_ten_failures_then_the_rest_and_the_refused_ids(fault_root, mano_root,
                                                                           tmp_path, capsys):
    """20 failing ids: 10 lines, then "... and 12 more (see .../run_summary.json)"; the refused
    colliding ids (2, 00000002) each get a line; an id holding a newline or an escape stays on
    its line (escaped). export-gt lists its failures the same way."""
    ids = [f"{i:08d}" for i in range(100, 120)] + ["2", "00000002", "a\nb", "\x1b[31mred"]
    split = tmp_path / "split.json"
    split.write_text(json.dumps(ids))
    out = tmp_path / "out"
    argv = _build_cli(fault_root, out, mano_root, "--workers", "1") + ["--split-file", str(split)]
    assert hoprep_main(argv) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("0 pairs written, 0 rejected, 22 failed, 2 refused (0 already done)")
    # The failure lines, then the one line saying that the earlier run files were left alone.
    assert lines[-1].startswith("  no pair succeeded"), lines
    assert all(line.startswith(("  failed ", "  refused ", "  ... and ")) for line in lines[1:-1]), lines
    assert sum(line.startswith("  failed ") for line in lines) == 10
    summary = output_paths(out, "train", "obman")["summary"]
    assert f"  ... and 12 more (see {summary})" in lines
    refused = [line for line in lines if line.startswith("  refused ")]
    assert [line.split(":")[0] for line in refused] == ["  refused 00000002", "  refused 2"]
    assert "  failed \\x1b[31mred: " in "\n".join(lines) and "\x1b" not in "\n".join(lines)

    # export-gt refuses a split without one usable id (nothing to export), so its listing gets
    # the split's real pairs too.
    real = sorted(p.stem for p in (fault_root / "train" / "meta").glob("*.pkl"))
    split.write_text(json.dumps(real + ids))
    assert hoprep_main(["export-gt", "obman", str(fault_root), "--split", "train", "--out",
                        str(tmp_path / "gt"), "--no-progress", "--mano-root", str(mano_root),
                        "--split-file", str(split)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert sum(line.startswith("  failed ") for line in lines) == 10
    assert lines[-1] == "  ... and 14 more (see hoprep/obman_train/gt_failures.json)", lines
    assert all(line.startswith(("  failed ", "  ... and ")) for line in lines[1:]), lines
