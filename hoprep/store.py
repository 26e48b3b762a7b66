"""SDF sample files: the per-pair npz contract and the consolidated HDF5 store.

Per-pair files (docs/sample-format.md#sample-files), all in the pair's normalised frame:

``sdf_hand/ID.npz``, ``sdf_obj/ID.npz``
    ``pos`` float32 (P, 4) [x, y, z, sdf_self] with sdf_self > 0, ``neg`` float32 (N, 4) with
    sdf_self <= 0, ``pos_other`` / ``neg_other`` float32 (P, 1) / (N, 1) signed distance to the
    other mesh, ``lab_pos`` / ``lab_neg`` int32 (P, 4) / (N, 4) hand-part labels of this mesh
    (zeros in the object file), ``lab_pos_other`` / ``lab_neg_other`` int32 labels w.r.t. the
    other mesh (zeros in the hand file). P >= 1 and N >= 1 (the training codes draw half of
    each batch from each).
``norm/ID.npz``
    ``offset`` float32 (3,) and ``scale`` float32 (1,): ``x_n = (x + offset) * scale``.

The HDF5 store (one file per split) holds the same arrays for every pair, concatenated per key
under ``hand/`` and ``obj/``, with ``hand/pos_index`` etc. (M + 1,) int64 row offsets so that one
pair is read with a slice. Signed distances are negative inside.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterable, Mapping

import h5py
import numba
import numpy as np

from hoprep.errors import InputError
from hoprep.io import atomic_path, output_error, write_npz_atomic

MESHES = ("hand", "obj")
SAMPLE_KEYS = ("pos", "neg", "pos_other", "neg_other",
               "lab_pos", "lab_neg", "lab_pos_other", "lab_neg_other")
# key -> (dtype, number of columns, which half: "pos" or "neg")
_SPEC = {
    "pos": (np.float32, 4, "pos"), "neg": (np.float32, 4, "neg"),
    "pos_other": (np.float32, 1, "pos"), "neg_other": (np.float32, 1, "neg"),
    "lab_pos": (np.int32, 4, "pos"), "lab_neg": (np.int32, 4, "neg"),
    "lab_pos_other": (np.int32, 4, "pos"), "lab_neg_other": (np.int32, 4, "neg"),
}
FORMAT_VERSION = 1
#: zlib level of each member of a sample file (:func:`write_sample_file`): the int32 labels
#: are deflated at level 3 (to about a tenth), the float32 members are stored, since deflate
#: saves 7-13 % of them and takes most of its time there; a file is 0.41 of its stored size,
#: written in 3x ``np.savez``'s time, where deflating every member at level 6 takes 14x for
#: 0.37 (bench/bench_npz.py, docs/benchmarks.md, *Sample file compression*).
SAMPLE_LEVELS = {key: (3 if key.startswith("lab_") else 0) for key in SAMPLE_KEYS}
# What numpy raises for an npz file that does not read back: damaged zip data (a bad CRC,
# a cut file), a missing member, bytes that are no array.
_READ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)


def split_samples(points: np.ndarray, sdf_self: np.ndarray, sdf_other: np.ndarray,
                  labels: np.ndarray, labels_other: np.ndarray) -> dict[str, np.ndarray]:
    """Split one mesh's samples by the sign of their own distance into the npz contract.

    Parameters
    ----------
    points : (n, 3) float
        Sample points, normalised frame.
    sdf_self, sdf_other : (n,) float
        Signed distances (negative inside, normalised units) to this mesh and to the other.
    labels, labels_other : (n, 4) int
        Hand-part labels w.r.t. this mesh and w.r.t. the other mesh (zeros where none apply).

    Returns
    -------
    dict
        The eight arrays of :data:`SAMPLE_KEYS`; ``pos`` rows have sdf_self > 0, ``neg`` rows
        sdf_self <= 0, in the order of the input points.
    """
    points = np.asarray(points)
    n = len(points)
    if points.shape != (n, 3):
        raise ValueError(f"points must be (n, 3), got {points.shape}")
    sdf_self, sdf_other = (np.asarray(a).reshape(-1) for a in (sdf_self, sdf_other))
    labels, labels_other = np.asarray(labels), np.asarray(labels_other)
    if len(sdf_self) != n or len(sdf_other) != n or labels.shape != (n, 4) or labels_other.shape != (n, 4):
        raise ValueError("sdf_self, sdf_other must be (n,) and labels, labels_other (n, 4)")
    arrays = _split(np.ascontiguousarray(points, dtype=np.float64),
                    np.ascontiguousarray(sdf_self, dtype=np.float64),
                    np.ascontiguousarray(sdf_other, dtype=np.float64),
                    np.ascontiguousarray(labels, dtype=np.int64),
                    np.ascontiguousarray(labels_other, dtype=np.int64))
    return dict(zip(("pos", "pos_other", "lab_pos", "lab_pos_other",
                     "neg", "neg_other", "lab_neg", "lab_neg_other"), arrays))


@numba.njit(cache=True)
def _split(points, sdf_self, sdf_other, labels, labels_other):
    """The eight arrays of :func:`split_samples` in one pass (float32 and int32 casts as
    numpy's ``astype``: round to nearest, wrap)."""
    n = points.shape[0]
    n_pos = 0
    for i in range(n):
        if sdf_self[i] > 0:
            n_pos += 1
    out = []
    for count in (n_pos, n - n_pos):
        out.append((np.empty((count, 4), np.float32), np.empty((count, 1), np.float32),
                    np.empty((count, 4), np.int32), np.empty((count, 4), np.int32)))
    at = np.zeros(2, np.int64)
    for i in range(n):
        half = 0 if sdf_self[i] > 0 else 1
        samples, other, lab, lab_other = out[half]
        r = at[half]
        at[half] += 1
        for k in range(3):
            samples[r, k] = np.float32(points[i, k])
        samples[r, 3] = np.float32(sdf_self[i])
        other[r, 0] = np.float32(sdf_other[i])
        for k in range(4):
            lab[r, k] = np.int32(labels[i, k])
            lab_other[r, k] = np.int32(labels_other[i, k])
    return out[0][0], out[0][1], out[0][2], out[0][3], out[1][0], out[1][1], out[1][2], out[1][3]


def check_samples(arrays: Mapping[str, np.ndarray], path: str | Path | None = None) -> None:
    """Raise :class:`InputError` unless ``arrays`` follow the per-mesh npz contract exactly."""
    if set(arrays) != set(SAMPLE_KEYS):
        raise InputError(path, f"sample file needs exactly the keys {list(SAMPLE_KEYS)}, got {sorted(arrays)}")
    rows = {"pos": len(arrays["pos"]), "neg": len(arrays["neg"])}
    for key, (dtype, cols, half) in _SPEC.items():
        a = arrays[key]
        if a.dtype != dtype or a.shape != (rows[half], cols):
            raise InputError(path, f"{key} must be {np.dtype(dtype).name} ({rows[half]}, {cols}), "
                                   f"got {a.dtype} {a.shape}")
    if rows["pos"] == 0 or rows["neg"] == 0:
        raise InputError(path, f"pos and neg must both be non-empty (got {rows['pos']} and {rows['neg']} rows)")
    for key in ("pos", "neg", "pos_other", "neg_other"):
        if not np.isfinite(arrays[key]).all():
            raise InputError(path, f"{key} holds NaN or inf")


def write_sample_file(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Check ``arrays`` against the contract and write them as an npz file, atomically.

    The members are zlib-deflated or stored as :data:`SAMPLE_LEVELS` says (plain ``np.load``
    reads them); the same arrays give a byte-identical file (with the same zlib library).
    """
    check_samples(arrays, path)
    write_npz_atomic(path, level=SAMPLE_LEVELS, **{k: arrays[k] for k in SAMPLE_KEYS})


def read_sample_file(path: str | Path) -> dict[str, np.ndarray]:
    """Read and check one ``sdf_hand/ID.npz`` or ``sdf_obj/ID.npz`` file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except _READ_ERRORS as exc:  # a damaged zip (a flipped bit: "Bad CRC-32") names the file
        raise InputError(path, f"cannot read sample file: {exc}") from exc
    check_samples(arrays, path)
    return arrays


def write_norm_file(path: str | Path, offset: np.ndarray, scale: float | np.ndarray) -> None:
    """Write ``norm/ID.npz``: ``offset`` float32 (3,), ``scale`` float32 (1,), atomically."""
    offset = np.asarray(offset, dtype=np.float32).reshape(-1)
    scale = np.asarray(scale, dtype=np.float32).reshape(-1)
    if offset.shape != (3,) or scale.shape != (1,) or not (np.isfinite(scale).all() and scale[0] > 0):
        raise ValueError(f"offset must be (3,) and scale one positive number, got {offset}, {scale}")
    write_npz_atomic(path, offset=offset, scale=scale)


def read_norm_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``norm/ID.npz`` and return ``(offset (3,) float32, scale (1,) float32)``."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            offset, scale = z["offset"], z["scale"]
    except _READ_ERRORS as exc:
        raise InputError(path, f"cannot read norm file (keys offset, scale): {exc}") from exc
    if offset.dtype != np.float32 or offset.shape != (3,) or scale.dtype != np.float32 or scale.shape != (1,):
        raise InputError(path, f"norm file needs offset float32 (3,) and scale float32 (1,), "
                               f"got {offset.dtype} {offset.shape} and {scale.dtype} {scale.shape}")
    return offset, scale


def pair_paths(out: str | Path, id: str) -> dict[str, Path]:
    """The three per-pair files of ``id`` under ``out``: keys ``hand``, ``obj``, ``norm``."""
    out = Path(out)
    return {"hand": out / "sdf_hand" / f"{id}.npz", "obj": out / "sdf_obj" / f"{id}.npz",
            "norm": out / "norm" / f"{id}.npz"}


class _WriteErrorSink(io.RawIOBase):
    """The file HDF5 writes the store through: an OSError of a write is kept, not raised.

    HDF5 cannot recover from a failed write: on a full disk it floods stderr with errors and
    crashes the process when the file is closed (or at exit). Behind this file object every
    write "succeeds" from HDF5's side (after the first failure the data go nowhere), so HDF5
    closes cleanly; :attr:`error` then says that the file is incomplete, and the writer
    raises and deletes it.
    """

    def __init__(self, fh: io.FileIO):
        super().__init__()
        self._fh = fh
        self._end = 0  # the end of the file as HDF5 sees it (past the real one after a failure)
        self.error: OSError | None = None

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == io.SEEK_END:
            return self._fh.seek(max(self._end, os.fstat(self._fh.fileno()).st_size) + offset)
        return self._fh.seek(offset, whence)

    def tell(self) -> int:
        return self._fh.tell()

    def readinto(self, buffer) -> int:
        n = self._fh.readinto(buffer) or 0
        view = memoryview(buffer).cast("B")
        if n < len(view) and self.error is not None:  # data that went nowhere read as zeros
            view[n:] = bytes(len(view) - n)
            self._fh.seek(len(view) - n, 1)
            n = len(view)
        return n

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        start = self._fh.tell()
        done = 0
        while self.error is None and done < len(view):  # a full disk may write part first
            try:
                done += self._fh.write(view[done:]) or 0
            except OSError as exc:
                self.error = exc
        self._fh.seek(start + len(view))
        self._end = max(self._end, start + len(view))
        return len(view)

    def truncate(self, size: int | None = None) -> int:
        try:
            return self._fh.truncate(size)
        except OSError as exc:
            self.error = self.error or exc
            return self.tell() if size is None else size

    def flush(self) -> None:
        try:
            self._fh.flush()
        except OSError as exc:
            self.error = self.error or exc


class SampleStoreWriter:
    """Write the consolidated HDF5 store, one pair at a time; the file appears on :meth:`close`.

    The data go to a temporary file next to ``path`` that is renamed onto ``path`` only when
    closed without error; a failed write (a full disk) raises :class:`hoprep.errors.OutputError`
    naming ``path`` and removes the temporary file. No timestamps are stored, so the same pairs in the same order give a
    byte-identical file.

    Parameters
    ----------
    path : path
        The ``.h5`` file to write.
    metadata : dict
        JSON-able run metadata stored as root attributes (toolkit version, sampling parameters,
        distance method, ...); nested values are stored as JSON strings.
    chunk_rows : int
        Rows per HDF5 chunk (a pair of 20,000 points spans a few chunks).
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Any] | None = None,
                 chunk_rows: int = 8192, compression_level: int = 4):
        self.path = Path(path)
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        self._fh = open(self._tmp, "w+b", buffering=0)
        self._sink = _WriteErrorSink(self._fh)
        self._f = h5py.File(self._sink, "w", track_order=False)
        self._ids: list[str] = []
        self._offsets: list[np.ndarray] = []
        self._scales: list[np.ndarray] = []
        self._rows = {(m, h): [0] for m in MESHES for h in ("pos", "neg")}
        for key, value in {"format_version": FORMAT_VERSION, **(metadata or {})}.items():
            self._f.attrs[key] = _attr_encode(value)
        for mesh in MESHES:
            for key, (dtype, cols, _) in _SPEC.items():
                self._f.create_dataset(f"{mesh}/{key}", shape=(0, cols), maxshape=(None, cols),
                                       dtype=dtype, chunks=(chunk_rows, cols), compression="gzip",
                                       compression_opts=compression_level, shuffle=True,
                                       track_times=False)

    def add(self, id: str, hand: Mapping[str, np.ndarray], obj: Mapping[str, np.ndarray],
            offset: np.ndarray, scale: np.ndarray) -> None:
        """Append one pair (arrays as :func:`read_sample_file` returns them)."""
        for mesh, arrays in (("hand", hand), ("obj", obj)):
            check_samples(arrays, f"{self.path}:{id}/{mesh}")
            for key, (_, _, half) in _SPEC.items():
                ds = self._f[f"{mesh}/{key}"]
                n0, a = ds.shape[0], arrays[key]
                ds.resize(n0 + len(a), axis=0)
                ds[n0:] = a
            for half in ("pos", "neg"):
                rows = self._rows[(mesh, half)]
                rows.append(rows[-1] + len(arrays[half]))
        self._ids.append(str(id))
        self._offsets.append(np.asarray(offset, np.float32).reshape(3))
        self._scales.append(np.asarray(scale, np.float32).reshape(1))

    def close(self) -> None:
        """Write ids, norms and the row index, then move the file into place."""
        try:
            self._finish()
        except BaseException as exc:
            self.abort()
            self._raise_write_error(exc)
            raise
        if self._sink.error is not None:
            self._ctx.__exit__(RuntimeError, RuntimeError("write failed"), None)
            raise output_error(self.path, self._sink.error) from self._sink.error
        self._ctx.__exit__(None, None, None)

    def _finish(self) -> None:
        f = self._f
        opts = {"track_times": False}
        f.create_dataset("ids", data=np.array(self._ids, dtype=object),
                         dtype=h5py.string_dtype("utf-8"), **opts)
        f.create_dataset("offset", data=np.array(self._offsets, np.float32).reshape(-1, 3), **opts)
        f.create_dataset("scale", data=np.array(self._scales, np.float32).reshape(-1, 1), **opts)
        for (mesh, half), rows in self._rows.items():
            f.create_dataset(f"{mesh}/{half}_index", data=np.array(rows, np.int64), **opts)
        self._close_file()

    def abort(self) -> None:
        """Drop the temporary file; ``path`` is left as it was."""
        try:
            self._close_file()
        except (OSError, RuntimeError):
            if self._sink.error is None:
                raise
        finally:
            self._ctx.__exit__(RuntimeError, RuntimeError("aborted"), None)

    def _close_file(self) -> None:
        self._f.close()
        try:
            self._fh.close()
        except OSError as exc:
            self._sink.error = self._sink.error or exc

    def __enter__(self) -> "SampleStoreWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        self.abort()
        self._raise_write_error(exc)

    def _raise_write_error(self, exc: BaseException) -> None:
        """Raise the OutputError of a failed write when ``exc`` is HDF5's error for it."""
        if self._sink.error is not None and isinstance(exc, (OSError, RuntimeError)):
            # HDF5's own error for a failed write says less than the OSError behind it
            raise output_error(self.path, self._sink.error) from self._sink.error


def build_store(out: str | Path, ids: Iterable[str], path: str | Path,
                metadata: Mapping[str, Any] | None = None) -> Path:
    """Build the HDF5 store at ``path`` from the per-pair npz files under ``out``.

    ``ids`` are stored in sorted order, so the file depends only on the npz contents.
    """
    with SampleStoreWriter(path, metadata) as w:
        for id in sorted(ids):
            p = pair_paths(out, id)
            w.add(id, read_sample_file(p["hand"]), read_sample_file(p["obj"]), *read_norm_file(p["norm"]))
    return Path(path)


def _attr_encode(v: Any) -> Any:
    """A metadata value as the writer stores it: numbers and strings as they are, else JSON."""
    return v if isinstance(v, (int, float, str)) else json.dumps(v)


def stored_metadata(metadata: Mapping[str, Any]) -> dict[str, Any]:
    """What :attr:`SampleStore.metadata` reads back from a store written with ``metadata``."""
    return {k: _attr_value(_attr_encode(v)) for k, v in {"format_version": FORMAT_VERSION, **metadata}.items()}


def _attr_value(v: Any) -> Any:
    """Undo the writer's encoding of metadata: numpy scalars to Python, JSON strings parsed."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v


class SampleStore:
    """Read-only access to an HDF5 sample store, one pair at a time.

    The file is opened lazily in the process that first reads from it (and again after a fork),
    so one ``SampleStore`` can be handed to PyTorch DataLoader workers.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(self.path, "sample store not found")
        self._f: h5py.File | None = None
        self._pid: int | None = None
        f = self._file()
        if "ids" not in f or "hand/pos_index" not in f:
            raise InputError(self.path, "not a hoprep sample store (missing ids or hand/pos_index)")
        self.ids: list[str] = [s.decode() if isinstance(s, bytes) else s for s in f["ids"][()]]
        self._pos = {id: i for i, id in enumerate(self.ids)}
        self.metadata = {k: _attr_value(v) for k, v in f.attrs.items()}

    def _file(self) -> h5py.File:
        if self._f is None or self._pid != os.getpid():
            self._f = h5py.File(self.path, "r")
            self._pid = os.getpid()
        return self._f

    def __len__(self) -> int:
        return len(self.ids)

    def read(self, key: int | str) -> dict[str, Any]:
        """One pair: ``{"hand": {8 arrays}, "obj": {8 arrays}, "offset": (3,), "scale": (1,)}``."""
        i = self._pos[key] if isinstance(key, str) else int(key)
        if not 0 <= i < len(self.ids):
            raise IndexError(f"pair index {i} out of range for {len(self.ids)} pairs")
        f = self._file()
        pair: dict[str, Any] = {"offset": f["offset"][i], "scale": f["scale"][i]}
        for mesh in MESHES:
            bounds = {h: f[f"{mesh}/{h}_index"][i:i + 2] for h in ("pos", "neg")}
            pair[mesh] = {key: f[f"{mesh}/{key}"][slice(*bounds[half])] for key, (_, _, half) in _SPEC.items()}
        return pair

    def close(self) -> None:
        if self._f is not None and self._pid == os.getpid():
            self._f.close()
        self._f = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_f"], state["_pid"] = None, None
        return state

    def __enter__(self) -> "SampleStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
