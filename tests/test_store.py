"""hoprep.store: the per-pair npz contract and the HDF5 sample store."""

from __future__ import annotations

import io
import pickle
import zipfile

import numpy as np
import pytest
from conftest import unpack_gsdf

from hoprep.errors import InputError
from hoprep.io import npz_bytes, write_npz_atomic
from hoprep.store import (SAMPLE_KEYS, SAMPLE_LEVELS, SampleStore, SampleStoreWriter, build_store, pair_paths,
                          read_norm_file, read_sample_file, split_samples, write_norm_file,
                          write_sample_file)


def _sphere_samples(rng, n, radius=0.5, hand=True):
    """Points around a sphere of ``radius`` (normalised units) with their exact signed distance."""
    p = rng.uniform(-1, 1, (n, 3))
    sdf = np.linalg.norm(p, axis=1) - radius
    other = np.linalg.norm(p - [0.3, 0, 0], axis=1) - 0.2
    lab = rng.integers(0, 6, (n, 4))
    zeros = np.zeros((n, 4), int)
    return split_samples(p, sdf, other, lab if hand else zeros, zeros if hand else lab), p, sdf


def _write_pair(out, id, rng, n=300):
    p = pair_paths(out, id)
    hand, _, _ = _sphere_samples(rng, n)
    obj, _, _ = _sphere_samples(rng, n + 17, hand=False)
    write_sample_file(p["hand"], hand)
    write_sample_file(p["obj"], obj)
    write_norm_file(p["norm"], rng.normal(size=3), [2.5])
    return hand, obj


def test_split_samples_follows_the_contract(tmp_path):
    arrays, p, sdf = _sphere_samples(np.random.default_rng(0), 500)
    assert np.all(arrays["pos"][:, 3] > 0) and np.all(arrays["neg"][:, 3] <= 0)
    assert len(arrays["pos"]) + len(arrays["neg"]) == 500
    np.testing.assert_array_equal(arrays["neg"][:, :3], p[sdf <= 0].astype(np.float32))
    write_sample_file(tmp_path / "a.npz", arrays)
    back = read_sample_file(tmp_path / "a.npz")
    assert list(back) == list(SAMPLE_KEYS)
    for k in SAMPLE_KEYS:
        assert back[k].dtype == arrays[k].dtype and np.array_equal(back[k], arrays[k])
    assert back["pos_other"].shape == (len(back["pos"]), 1) and back["lab_neg"].dtype == np.int32
    samples, labels = unpack_gsdf(tmp_path / "a.npz", True, 100, np.random.default_rng(1))
    assert samples.shape == (100, 5)
    # the fifth column is the distance to the other sphere, recomputed from the xyz
    other = np.linalg.norm(samples[:, :3] - [0.3, 0, 0], axis=1) - 0.2
    np.testing.assert_allclose(samples[:, 4], other, atol=1e-5)


def test_split_samples_is_numpy_row_selection_and_casts():
    """Each array is the numpy selection of its rows (sdf_self > 0, then the rest, in input
    order; a NaN distance goes with the negatives) cast as numpy casts: float32 rounding to
    nearest and int32, bit for bit."""
    rng = np.random.default_rng(4)
    n = 2001
    p, sdf, other = rng.normal(size=(n, 3)), rng.normal(size=n), 1e-3 * rng.normal(size=n)
    sdf[::7], sdf[5] = 0.0, np.nan
    lab, lab_other = rng.integers(-1, 16, (n, 4)), rng.integers(0, 16, (n, 4)).astype(np.int32)
    arrays = split_samples(p, sdf, other, lab, lab_other)
    for half, rows in (("pos", sdf > 0), ("neg", ~(sdf > 0))):
        expected = {half: np.concatenate([p[rows], sdf[rows, None]], axis=1).astype(np.float32),
                    f"{half}_other": other[rows, None].astype(np.float32),
                    f"lab_{half}": lab[rows].astype(np.int32),
                    f"lab_{half}_other": lab_other[rows].astype(np.int32)}
        for key, ref in expected.items():
            assert arrays[key].dtype == ref.dtype and arrays[key].shape == ref.shape
            assert np.array_equal(arrays[key].view(np.uint8), ref.view(np.uint8)), key


def _zip_read(path) -> dict[str, np.ndarray]:
    """An npz file's arrays read with ``zipfile`` and the npy format alone (no hoprep, no np.load)."""
    with zipfile.ZipFile(path) as zf:
        return {i.filename.removesuffix(".npy"): np.lib.format.read_array(zf.open(i), allow_pickle=False)
                for i in zf.infolist()}


def test_sample_files_deflate_the_labels_and_read_anywhere(tmp_path):
    arrays, _, _ = _sphere_samples(np.random.default_rng(4), 2000)
    write_sample_file(tmp_path / "a.npz", arrays)
    for back in (_zip_read(tmp_path / "a.npz"), dict(np.load(tmp_path / "a.npz"))):  # gSDF: np.load
        assert list(back) == list(SAMPLE_KEYS)
        assert all(back[k].dtype == arrays[k].dtype and np.array_equal(back[k], arrays[k]) for k in SAMPLE_KEYS)
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        infos = {i.filename: i for i in zf.infolist()}
    assert {i.date_time for i in infos.values()} == {(1980, 1, 1, 0, 0, 0)}
    for key in SAMPLE_KEYS:
        info = infos[f"{key}.npy"]
        assert info.compress_type == (zipfile.ZIP_DEFLATED if SAMPLE_LEVELS[key] else zipfile.ZIP_STORED)
        if key.startswith("lab_"):
            assert SAMPLE_LEVELS[key] > 0 and info.compress_size < info.file_size / 2
    # the bytes depend only on the arrays: the same arrays (fresh copies) give the same file
    write_sample_file(tmp_path / "b.npz", {k: v.copy() for k, v in arrays.items()})
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_npz_bytes_levels(tmp_path):
    arrays = {"x": np.arange(3000, dtype=np.int32).reshape(-1, 3) % 7, "y": np.linspace(0, 1, 50)}
    stored, deflated = npz_bytes(arrays, 0), npz_bytes(arrays, 6)
    mixed = npz_bytes(arrays, {"x": 1})
    assert len(deflated) < len(mixed) < len(stored)
    for data in (stored, deflated, mixed):
        (tmp_path / "c.npz").write_bytes(data)
        with np.load(tmp_path / "c.npz") as z:
            assert all(np.array_equal(z[k], v) for k, v in arrays.items())
    with zipfile.ZipFile(io.BytesIO(mixed)) as zf:
        assert [i.compress_type for i in zf.infolist()] == [zipfile.ZIP_DEFLATED, zipfile.ZIP_STORED]
    write_npz_atomic(tmp_path / "d.npz", compressed=True, **arrays)
    assert (tmp_path / "d.npz").read_bytes() == deflated
    with pytest.raises(ValueError, match="0 .stored. to 9"):
        npz_bytes(arrays, {"y": 10})


def test_contract_violations_name_the_file(tmp_path):
    arrays, _, _ = _sphere_samples(np.random.default_rng(0), 50)
    bad = dict(arrays, lab_pos=arrays["lab_pos"].astype(np.int64))
    with pytest.raises(InputError, match="lab_pos must be int32"):
        write_sample_file(tmp_path / "b.npz", bad)
    empty = split_samples(np.zeros((3, 3)), np.ones(3), np.ones(3), np.zeros((3, 4)), np.zeros((3, 4)))
    with pytest.raises(InputError, match="non-empty"):
        write_sample_file(tmp_path / "c.npz", empty)
    assert not (tmp_path / "b.npz").exists() and not (tmp_path / "c.npz").exists()
    np.savez(tmp_path / "d.npz", pos=arrays["pos"])
    with pytest.raises(InputError, match="d.npz"):
        read_sample_file(tmp_path / "d.npz")


def test_norm_file_roundtrip(tmp_path):
    write_norm_file(tmp_path / "n.npz", [0.1, 0.2, -0.3], 3.0)
    offset, scale = read_norm_file(tmp_path / "n.npz")
    assert offset.dtype == np.float32 and offset.shape == (3,) and scale.shape == (1,)
    np.testing.assert_allclose(offset, [0.1, 0.2, -0.3], rtol=1e-7)
    with pytest.raises(ValueError):
        write_norm_file(tmp_path / "m.npz", [0, 0, 0], 0.0)


def test_store_roundtrip_is_deterministic(tmp_path):
    rng = np.random.default_rng(3)
    ids = ["b02", "a01", "c03"]
    pairs = {i: _write_pair(tmp_path / "out", i, rng) for i in ids}
    meta = {"toolkit_version": "0.1.0", "sampling": {"num_samples": 300}, "distance_method": "exact"}
    p1 = build_store(tmp_path / "out", ids, tmp_path / "s1.h5", meta)
    p2 = build_store(tmp_path / "out", ids[::-1], tmp_path / "s2.h5", meta)
    assert p1.read_bytes() == p2.read_bytes()
    with SampleStore(p1) as st:
        assert st.ids == sorted(ids) and len(st) == 3
        assert st.metadata["sampling"] == {"num_samples": 300}
        assert st.metadata["distance_method"] == "exact"
        for i in ids:
            pair = st.read(i)
            for mesh, arrays in zip(("hand", "obj"), pairs[i]):
                for k in SAMPLE_KEYS:
                    assert np.array_equal(pair[mesh][k], arrays[k]), (i, mesh, k)
            offset, scale = read_norm_file(pair_paths(tmp_path / "out", i)["norm"])
            assert np.array_equal(pair["offset"], offset) and np.array_equal(pair["scale"], scale)
        assert np.array_equal(st.read(0)["hand"]["pos"], pairs["a01"][0]["pos"])
        with pytest.raises(IndexError):
            st.read(3)
        clone = pickle.loads(pickle.dumps(st))  # what a DataLoader worker receives
        assert clone._f is None and np.array_equal(clone.read("c03")["obj"]["neg"], pairs["c03"][1]["neg"])
        clone.close()


def test_writer_failure_leaves_no_file(tmp_path):
    arrays, _, _ = _sphere_samples(np.random.default_rng(0), 40)
    target = tmp_path / "s.h5"
    with pytest.raises(InputError):
        with SampleStoreWriter(target) as w:
            w.add("x", arrays, dict(arrays, pos=arrays["pos"][:, :3]), np.zeros(3), np.ones(1))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="not found"):
        SampleStore(target)


_FORKED_STORE = None


def _pos_sum(i):
    return float(_FORKED_STORE.read(i)["hand"]["pos"].sum())


def test_store_reads_in_forked_workers(tmp_path):
    """A store opened (and read) in the parent is read correctly by forked DataLoader-like workers."""
    import multiprocessing

    global _FORKED_STORE
    rng = np.random.default_rng(5)
    for i in ("p0", "p1", "p2"):
        _write_pair(tmp_path / "out", i, rng, n=100)
    _FORKED_STORE = SampleStore(build_store(tmp_path / "out", ["p0", "p1", "p2"], tmp_path / "s.h5"))
    expected = [_pos_sum(i) for i in range(3)]  # the parent's handle is open now
    with multiprocessing.get_context("fork").Pool(2) as pool:
        assert pool.map(_pos_sum, [0, 1, 2, 2, 1, 0]) == expected + expected[::-1]
    _FORKED_STORE.close()
