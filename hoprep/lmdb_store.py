"""gSDF's LMDB stores, written from the finished pairs of a run (docs/build-sdf-samples.md).

gSDF trains from LMDB (``use_lmdb: True``): one environment per kind, key = the ASCII id, value =
raw bytes, plus a ``meta_info.json`` in the environment's folder that its loader reads
(``datasets/sdf_dataset.py``, ``datasets/base_dataset.py``; written by its
``preprocess/cocoify_*.py`` ``create_lmdb``):

``sdf_hand.lmdb``, ``sdf_obj.lmdb``
    float32 rows ``[x, y, z, sdf_hand, sdf_obj, label]``, positives first then negatives, zero
    rows after them up to the sample count (20,000 by default). The hand file's label is
    column 0 of ``lab_pos``/``lab_neg``, the object file's column 0 of ``lab_*_other``; the
    object file's own distance goes to column 4 and the hand distance to column 3, as the
    loader expects. ``meta_info.json``: ``name``, ``pos_num``, ``neg_num``, ``dim`` (6), ``keys``
    (sorted; ``pos_num[i]`` belongs to ``keys[i]``).
``rgb.lmdb``, ``segm.lmdb``
    the decoded image (``cv2.imread(..., IMREAD_UNCHANGED)``: uint8 H x W x C, BGR) as bytes;
    ``meta_info.json``: ``name``.

Each store is built in a temporary folder next to its final place and renamed into place when
complete, so a killed run leaves either the previous store or none, never half of one; the
stores of one run can be staged and renamed in together (:func:`write_lmdb`'s ``staged``,
:func:`swap_in_all`), so a store that fails leaves no mix of two runs' stores.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import lmdb
import numpy as np

from hoprep.errors import HoprepError, InputError, OutputError
from hoprep.io import is_stale, is_write_error, output_error, owner_tag
from hoprep.store import read_sample_file

#: Columns per SDF row (gSDF's ``meta_info['dim']``).
SDF_DIM = 6
_COMMIT_EVERY = 100
#: A store being written, ``.NAME.lmdb.tmpPID-HOST``, or one being replaced or removed,
#: ``.NAME.lmdb.oldPID-HOST`` (:func:`remove_stale`). Real stores never start with a dot.
_TEMP_STORE = re.compile(r"^\..+\.lmdb\.(?:tmp|old)(\d+)-([A-Za-z0-9-]*)$")
#: The same of older versions, which named no host: kept (:func:`remove_stale`).
_HOSTLESS_STORE = re.compile(r"^\..+\.lmdb\.(?:tmp|old)\d+$")

log = logging.getLogger(__name__)


def pack_sdf(arrays: dict[str, np.ndarray], is_hand: bool, rows: int) -> tuple[np.ndarray, int, int]:
    """One pair's samples as gSDF's LMDB value: (rows, 6) float32, and the pos / neg counts."""
    lab = "lab_{}" if is_hand else "lab_{}_other"
    parts = []
    for half in ("pos", "neg"):
        own, other = arrays[half], arrays[f"{half}_other"]
        labels = arrays[lab.format(half)][:, :1].astype(np.float32)
        if is_hand:
            parts.append(np.hstack([own, other, labels]))
        else:
            parts.append(np.hstack([own[:, :3], other, own[:, 3:4], labels]))
    real = np.vstack(parts).astype(np.float32)
    packed = np.zeros((max(rows, len(real)), SDF_DIM), np.float32)
    packed[:len(real)] = real
    return packed, len(arrays["pos"]), len(arrays["neg"])


def _put_all(env: lmdb.Environment, records: Iterable[tuple[str, bytes]]) -> None:
    """Put every record, committing every 100 (as gSDF's create_lmdb)."""
    txn = env.begin(write=True)
    try:
        for k, (key, value) in enumerate(records):
            txn.put(key.encode("ascii"), value)
            if (k + 1) % _COMMIT_EVERY == 0:
                txn.commit()
                txn = env.begin(write=True)
        txn.commit()
    except BaseException:
        txn.abort()
        raise


def write_lmdb(path: str | Path, records: Iterable[tuple[str, bytes]], meta: dict,
               map_size: int, staged: list[tuple[Path, Path]] | None = None) -> Path:
    """Write an LMDB environment at ``path`` (a folder) with ``meta_info.json``, atomically.

    ``records`` are ``(ascii key, bytes)`` pairs; ``map_size`` bounds the environment (twice
    the data is ample: values are stored in overflow pages with little overhead). With
    ``staged`` (a list) the finished store stays in its temporary folder and ``(temporary,
    path)`` is appended to the list, for :func:`swap_in_all` to put several stores in place
    together (or :func:`discard` to drop them).

    Raises
    ------
    OutputError
        Naming ``path`` when the store cannot be written: a full disk says "no space left on
        device" with the free bytes (LMDB itself may report it as an I/O error).
    """
    path = Path(path)
    tmp = _temp_store(path, "tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        try:
            tmp.mkdir(parents=True)
            env = lmdb.open(str(tmp), map_size=max(int(map_size), 1 << 20), subdir=True)
            try:
                _put_all(env, records)
            except lmdb.MapFullError as exc:
                raise HoprepError(f"{path}: LMDB map of {map_size} bytes too small ({exc})") from None
            finally:
                env.close()
            with open(tmp / "meta_info.json", "w", encoding="utf-8") as f:
                json.dump(meta, f, indent=2)
        except (lmdb.Error, OSError) as exc:
            if isinstance(exc, lmdb.MapFullError):
                raise
            raise _write_failure(path, exc) from exc
        if staged is None:
            _swap_in(tmp, path)
        else:
            staged.append((tmp, path))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _write_failure(path: Path, exc: BaseException) -> OutputError:
    """The :class:`OutputError` of a store that could not be written.

    LMDB reports a write that found the disk full as ``mdb_txn_commit: Input/output error``
    (it flushes its pages with ``pwrite``); the free space of the store's file system tells
    the two apart: under 1 MiB left, the disk is taken to be full.
    """
    if is_write_error(exc):
        return output_error(path, exc)
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    if free is not None and free < (1 << 20):
        return OutputError(path, f"no space left on device ({free} bytes free; LMDB said: {exc})")
    return OutputError(path, str(exc))


def swap_in_all(staged: list[tuple[Path, Path]]) -> None:
    """Put the stores :func:`write_lmdb` staged in place, replacing older ones (renames only)."""
    for tmp, path in staged:
        _swap_in(tmp, path)
    staged.clear()


def discard(staged: list[tuple[Path, Path]]) -> None:
    """Remove the temporary folders of staged stores (the stores in place are kept)."""
    for tmp, _ in staged:
        shutil.rmtree(tmp, ignore_errors=True)
    staged.clear()


def _temp_store(path: Path, kind: str) -> Path:
    """``.NAME.lmdb.tmpPID-HOST`` (``kind`` "tmp") or ``.NAME.lmdb.oldPID-HOST`` ("old") next to ``path``."""
    return path.with_name(f".{path.name}.{kind}{owner_tag()}")


def _swap_in(tmp: Path, path: Path) -> None:
    """Rename the finished ``tmp`` folder to ``path``, replacing an older store.

    A kill between the two renames leaves the older store in ``.NAME.lmdb.oldPID-HOST`` (and
    the new one in its temporary folder): the next run removes both (:func:`remove_stale`)
    and writes the store again.
    """
    old = _temp_store(path, "old")
    shutil.rmtree(old, ignore_errors=True)  # ours only: a dead process's of the same pid
    if path.exists():
        os.rename(path, old)
    os.rename(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def remove_stale(folder: Path) -> list[Path]:
    """Remove the temporary stores that dead processes of this host left in ``folder``.

    A temporary store is named ``.NAME.lmdb.tmpPID-HOST`` (being written) or
    ``.NAME.lmdb.oldPID-HOST`` (the store it replaces, or one being removed); one of a process
    that still runs (another run writing into the same folder) or of another host is kept, as
    :func:`hoprep.io.remove_stale_temps` does for files. Those of older versions
    (``.NAME.lmdb.tmpPID``, ``.NAME.lmdb.oldPID``) name no host, so whether their process
    runs cannot be told on a shared file system: they are kept, with a warning naming them.
    Returns the removed folders.
    """
    removed = []
    if folder.is_dir():
        for p in sorted(folder.glob(".*.lmdb.*")):
            m = _TEMP_STORE.match(p.name)
            if m and is_stale(m.group(1), m.group(2)) and p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
            elif _HOSTLESS_STORE.match(p.name):
                log.warning("%s: kept, a temporary LMDB store of an older hoprep that names no host; "
                            "remove it by hand if no run writes it", p)
    return removed


def write_sdf_lmdb(path: str | Path, name: str, files: dict[str, Path], is_hand: bool,
                   rows: int, staged: list[tuple[Path, Path]] | None = None) -> Path:
    """The ``sdf_hand`` / ``sdf_obj`` store of the npz ``files`` (``{id: path}``), streamed."""
    keys = sorted(files)
    meta = {"name": name, "pos_num": [], "neg_num": [], "dim": SDF_DIM, "keys": keys}

    def records() -> Iterator[tuple[str, bytes]]:
        for key in keys:
            packed, n_pos, n_neg = pack_sdf(read_sample_file(files[key]), is_hand, rows)
            meta["pos_num"].append(n_pos)
            meta["neg_num"].append(n_neg)
            yield key, packed.tobytes()

    # meta is complete when write_lmdb writes it, after the last record
    return write_lmdb(path, records(), meta, map_size=2 * rows * SDF_DIM * 4 * len(keys) + (1 << 22),
                      staged=staged)


def write_array_lmdb(path: str | Path, name: str, keys: list[str],
                     load: Callable[[str], np.ndarray],
                     staged: list[tuple[Path, Path]] | None = None) -> Path:
    """A store of uint8 images ``load(key)`` (decoded, H x W x C) as raw bytes, keys sorted."""
    keys = sorted(keys)
    if not keys:
        raise HoprepError(f"{path}: no images to store")
    first = load(keys[0])

    def records() -> Iterator[tuple[str, bytes]]:
        for key in keys:
            yield key, np.ascontiguousarray(first if key == keys[0] else load(key)).tobytes()

    return write_lmdb(path, records(), {"name": name}, map_size=4 * first.nbytes * len(keys) + (1 << 22),
                      staged=staged)


def read_image(path: Path) -> np.ndarray:
    """``cv2.imread(path, IMREAD_UNCHANGED)``, as gSDF's create_lmdb reads its images."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "cannot decode the image for the LMDB store")
    return image


def write_image_lmdb(path: str | Path, name: str, files: dict[str, Path],
                     staged: list[tuple[Path, Path]] | None = None) -> Path:
    """The ``rgb`` / ``segm`` store of the image ``files`` (``{id: path}``), decoded as gSDF does."""
    return write_array_lmdb(path, name, list(files), lambda key: read_image(files[key]), staged)
