"""Atomic file output: write to a temporary file in the same directory, then rename.

(And the one check that an input file exists, :func:`require_file`, whose error every
reader of the toolkit raises; :func:`file_problem` says why a path is not a readable file.)

A run that is killed half-way never leaves a half-written file behind, and a file that
already exists is only replaced once its successor is complete. A file that cannot be written
(no space left, read-only file system) raises :class:`hoprep.errors.OutputError` naming it, and
its temporary file is removed; the temporaries a killed process left are removed by the next
run (:func:`remove_stale_temps`).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import re
import secrets
import socket
import stat
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from hoprep.errors import HoprepError, InputError, OutputError

_UMASK = os.umask(0)
os.umask(_UMASK)


# OSError numbers that mean "this file cannot be written here" (not a bug of the caller).
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG, errno.EACCES,
                           errno.EPERM})
# Temporary files are named ``.STEM.PID-HOST.RANDOM.tmpSUFFIX``: a later run on the same host
# can tell the ones of a dead process (stale, removed) from those of a running one (kept).
_TEMP_NAME = re.compile(r"^\..+\.(\d+)-([A-Za-z0-9-]*)\.[a-z0-9_]{8}\.tmp(\.[^.]*)?$")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:32]


def is_write_error(exc: BaseException) -> bool:
    """Whether ``exc`` is an OSError meaning a file cannot be written here (full disk, quota,
    read-only file system, permissions), not a bug of the caller."""
    return isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS


def output_error(path: str | Path, exc: OSError) -> OutputError:
    """The :class:`OutputError` naming ``path`` for an OSError raised while writing it."""
    problem = exc.strerror or str(exc)
    return OutputError(path, problem[:1].lower() + problem[1:])


def _new_temp(path: Path) -> Path:
    """Create an empty temporary file next to ``path`` (same suffix); errors name the directory."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.{owner_tag()}.",
                                   suffix=f".tmp{path.suffix}", dir=path.parent)
        os.close(fd)
        # mkstemp creates files readable by the owner only; outputs are meant to be shared
        # (served reports, datasets on a cluster): give them the permissions open() would.
        os.chmod(tmp, 0o666 & ~_UMASK)
    except OSError as exc:
        raise output_error(path.parent, exc) from exc
    return Path(tmp)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    The temporary file keeps the suffix of ``path`` so that libraries choosing a format by
    extension (numpy, trimesh, cv2, h5py) behave as for the final name. On any error the
    temporary file is removed; an OSError meaning the file cannot be written (no space left,
    read-only file system, quota, permissions) becomes an :class:`OutputError` naming ``path``.
    """
    path = Path(path)
    tmp_path = _new_temp(path)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS:
            raise output_error(path, exc) from exc
        raise


def write_files_atomic(contents: Mapping[str | Path, bytes | str]) -> None:
    """Write several files so that either all of them are replaced or none is.

    Every file is first written in full to its temporary file; only when all are complete are
    they renamed into place (renames within a directory do not need space). Text is UTF-8.

    Raises
    ------
    OutputError
        Naming the first file that could not be written; no file of ``contents`` was changed.
    """
    temps: list[tuple[Path, Path]] = []
    try:
        for path, data in contents.items():
            path = Path(path)
            temps.append((_new_temp(path), path))
            try:
                temps[-1][0].write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
            except OSError as exc:
                raise output_error(path, exc) from exc
    except BaseException:
        for tmp, _ in temps:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise
    for tmp, path in temps:
        os.replace(tmp, path)


def require_file(path: str | Path) -> Path:
    """Return ``path`` as a Path, or raise ``InputError(path, problem)`` with
    :func:`file_problem`'s reason (``"file not found"`` when nothing is there)."""
    path = Path(path)
    problem = file_problem(path)
    if problem is not None:
        raise InputError(path, problem)
    return path


def file_problem(path: str | Path) -> str | None:
    """Why ``path`` is not a file that can be read, or None when it is a (regular) file.

    Said precisely: a symbolic link to a target that does not exist (a link farm whose share
    is not mounted), a link loop, a directory or a link to one, a FIFO or device, a missing
    file. No file is opened (a FIFO would block); no read permission shows when it is read.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symbolic link loop (the link resolves to itself)"
        if path.is_symlink():
            return (f"a symbolic link to {os.readlink(path)}, which does not exist (a share "
                    "that is not mounted?)")
        if exc.errno == errno.ENOENT:
            return "file not found"
        return f"cannot read file ({exc.strerror or exc})"
    if stat.S_ISDIR(mode):
        if path.is_symlink():
            return f"a symbolic link to the directory {os.readlink(path)}, not a file"
        return "a directory, not a file"
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        return f"not a regular file ({kind})"
    return None


def check_writable(directory: str | Path) -> Path:
    """Create ``directory`` if needed and check that a file can be created in it.

    Raises
    ------
    OutputError
        Naming the directory (read-only file system, no permission, no space for a new file).
    """
    directory = Path(directory)
    probe = _new_temp(directory / "write_check")
    probe.unlink()
    return directory


def remove_stale_temps(directory: str | Path) -> list[Path]:
    """Remove the temporary files that dead processes of this host left in ``directory``.

    Only files (or symbolic links: :func:`hoprep.layout.link_dir`'s) named like
    :func:`atomic_path`'s temporaries are considered, and only those of
    a process id that no longer runs on this host: a run that is still writing (another shard,
    another machine on a shared file system) keeps its files. Returns the removed paths.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(directory))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for entry in entries:
        m = _TEMP_NAME.match(entry.name)
        if m and is_stale(m.group(1), m.group(2)) and (entry.is_symlink() or entry.is_file()):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


def temp_name(path: str | Path) -> Path:
    """A fresh temporary name next to ``path`` in the pattern :func:`remove_stale_temps`
    recognises (``.STEM.PID-HOST.XXXXXXXX.tmp``), for temporaries that are not files."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{owner_tag()}.{secrets.token_hex(4)}.tmp")


def owner_tag() -> str:
    """``PID-HOST`` of this process, as the names of its temporaries carry it."""
    return f"{os.getpid()}-{_host()}"


def is_stale(pid: str | int, host: str) -> bool:
    """Whether a temporary of process ``pid`` on ``host`` is stale: this host's, and the process is gone."""
    return host == _host() and not _alive(int(pid))


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def json_text(obj: Any, indent: int | None = None) -> str:
    """``obj`` as JSON text, as :func:`write_json_atomic` writes it (numpy arrays become lists)."""
    return json.dumps(obj, indent=indent, default=_json_default)


def write_json_atomic(path: str | Path, obj: Any, indent: int | None = None) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (numpy arrays become lists)."""
    write_text_atomic(path, json_text(obj, indent=indent))


#: The zip timestamp of every member :func:`npz_bytes` writes (the earliest a zip can hold, as numpy's).
NPZ_DATE_TIME = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: Mapping[str, np.ndarray], level: int | Mapping[str, int] = 0) -> bytes:
    """``arrays`` as the bytes of an ``.npz`` file (a zip of ``NAME.npy`` members).

    ``level`` is the zlib level of every member, or a mapping from array name to level
    (names it leaves out are stored): 0 stores a member (``np.savez``'s file), 1-9 deflates
    it at that level (``np.savez_compressed`` uses 6). ``np.load`` reads any mix. Every member
    has the fixed date :data:`NPZ_DATE_TIME` and mode 0600, so the bytes depend only on the
    arrays (names, order, dtypes, shapes, values) and the levels (and, for deflated members,
    on the zlib library: another zlib build may pick other, equally valid, codes).
    """
    levels = {name: int(level.get(name, 0) if isinstance(level, Mapping) else level) for name in arrays}
    bad = {name: lv for name, lv in levels.items() if not 0 <= lv <= 9}
    if bad:
        raise ValueError(f"zlib levels must be 0 (stored) to 9, got {bad}")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", allowZip64=True) as zf:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=NPZ_DATE_TIME)
            info.external_attr = 0o600 << 16
            if levels[name]:
                zf.writestr(info, member.getbuffer(), zipfile.ZIP_DEFLATED, levels[name])
            else:
                zf.writestr(info, member.getbuffer(), zipfile.ZIP_STORED)
    return buf.getvalue()


def write_npz_atomic(path: str | Path, compressed: bool = False,
                     level: int | Mapping[str, int] | None = None, **arrays: np.ndarray) -> None:
    """Write ``arrays`` as an ``.npz`` file atomically (:func:`npz_bytes`).

    ``level`` is the zlib level of every member or per array name (0 stores, 1-9 deflates);
    without it, ``compressed`` deflates every member at level 6 (as ``np.savez_compressed``)
    and stores them otherwise. The same arrays at the same levels give a byte-identical file
    (with the same zlib).
    """
    write_bytes_atomic(path, npz_bytes(arrays, (6 if compressed else 0) if level is None else level))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


class LockRefused(HoprepError):
    """:func:`shared_lock` found the lock held by a live process of another key."""

    def __init__(self, path: Path, problem: str):
        self.path, self.problem = Path(path), problem
        super().__init__(f"{path}: {problem}")


@contextlib.contextmanager
def shared_lock(path: str | Path, key: str, what: str = "run") -> Iterator[Path]:
    """Hold the lock file ``path`` for ``key``, shared with the live holders of the same key.

    The file holds ``{"key": KEY, "holders": ["PID-HOST", ...]}``, read and rewritten under
    ``fcntl.flock``, so several processes of one key (the shards of one run) hold it
    together, while a process of another key is refused as long as one holder lives. A
    holder of this host whose process is gone (a killed run) is stale and dropped
    (:func:`is_stale`, as for the temporary files); another host's holder is taken to be
    alive. The last holder to leave removes the file.

    Raises
    ------
    LockRefused
        Naming ``path``, the other key's holders (pid and host) and what to do.
    OutputError
        The lock file cannot be created (read-only file system, ...).
    """
    path = Path(path)
    tag = owner_tag()

    def enter(rec: dict) -> dict:
        holders = [h for h in rec.get("holders", []) if not _stale_tag(h)]
        if holders and rec.get("key") != key:
            others = ", ".join(f"pid {h.split('-', 1)[0]} on host {h.split('-', 1)[1]}" for h in holders)
            raise LockRefused(path, f"locked by another {what} with other options ({others}); "
                                    f"wait for it to end or write into another --out")
        return {"key": key, "holders": holders + [tag]}

    _update_lock(path, enter)
    try:
        yield path
    finally:  # leaving never masks the run's own error; a holder left behind is stale later
        with contextlib.suppress(OSError, HoprepError):
            _update_lock(path, lambda rec: {**rec, "holders": [h for h in rec.get("holders", [])
                                                               if h != tag and not _stale_tag(h)]})


def _stale_tag(tag: Any) -> bool:
    m = re.fullmatch(r"(\d+)-([A-Za-z0-9-]*)", str(tag))
    return m is None or is_stale(m.group(1), m.group(2))


def _update_lock(path: Path, update) -> None:
    """Apply ``update(record) -> record`` to the lock file under an exclusive ``flock``.

    A record without holders removes the file. The file is opened, locked and then checked
    to still be the one at ``path`` (another process may have removed it meanwhile: then it
    is opened again), so no two processes update different copies.
    """
    import fcntl

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                try:
                    same = os.fstat(fd).st_ino == os.stat(path).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    continue
                with os.fdopen(os.dup(fd), "r+", encoding="utf-8") as f:
                    try:
                        rec = json.loads(f.read() or "{}")
                    except ValueError:
                        rec = {}
                    rec = update(rec if isinstance(rec, dict) else {})
                    if not rec.get("holders"):
                        os.unlink(path)
                        return
                    f.seek(0)
                    f.truncate()
                    f.write(json.dumps(rec))
                    f.flush()
                    os.fsync(f.fileno())
                return
            finally:
                os.close(fd)  # releases the flock
    except OSError as exc:
        if exc.errno in _WRITE_ERRNOS:
            raise output_error(path, exc) from exc
        raise
