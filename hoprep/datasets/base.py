"""The adapter interface and the registry of datasets by name.

An adapter is one module in this package defining a :class:`Dataset` subclass decorated with
:func:`register`; :func:`open_dataset` finds it by name (the modules are discovered, so adding
a dataset touches one new file).
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import pkgutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from hoprep.datasets.record import Record
from hoprep.errors import HoprepError, InputError

log = logging.getLogger("hoprep.datasets")

_REGISTRY: dict[str, type[Dataset]] = {}


class SampleSkipped(HoprepError):
    """A sample that the adapter's selection rules leave out (not an error): no hand in the
    frame, object too far from the hand, ... ``reason`` is a short key for the counts."""

    def __init__(self, reason: str, message: str):
        self.reason = reason
        super().__init__(message)


def register(cls: type[Dataset]) -> type[Dataset]:
    """Class decorator: make ``cls`` available to :func:`open_dataset` as ``cls.name``."""
    _REGISTRY[cls.name] = cls
    return cls


def available() -> list[str]:
    """Names of the registered datasets, sorted."""
    _discover()
    return sorted(_REGISTRY)


def open_dataset(name: str, root: str | Path, split: str, **options: Any) -> Dataset:
    """Open dataset ``name`` (``"obman"``, ``"dexycb"``, ...) at ``root`` for ``split``.

    Options are adapter-specific keyword arguments (see each adapter's docstring and
    docs/readers.md); an unknown option raises :class:`HoprepError`.
    """
    _discover()
    if name not in _REGISTRY:
        raise InputError(None, f"unknown dataset {name!r}; available: {', '.join(sorted(_REGISTRY))}")
    cls = _REGISTRY[name]
    accepted = [p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "root", "split")]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise InputError(None, f"{name}: unknown option(s) {', '.join(unknown)}; "
                          f"accepted: {', '.join(accepted)}")
    return cls(root, split, **options)


def _discover() -> None:
    package = importlib.import_module("hoprep.datasets")
    for info in pkgutil.iter_modules(package.__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"hoprep.datasets.{info.name}")


class Dataset:
    """A dataset split: its sample ids, one-record reads, and a streaming iterator.

    Subclasses define ``name``, ``splits``, ``_candidate_ids()`` and ``read(id)``; they may
    raise :class:`SampleSkipped` from ``read`` (or ``_select``) to leave a sample out.

    Attributes
    ----------
    failures : dict[str, str]
        ``{id: "<file>: <problem>"}`` for samples that could not be read, filled by
        :meth:`iter_records` and :meth:`ids` (the listing's refusals among them: ids that
        cannot name a file or collide, listed names that are not a file).
    skipped : dict[str, int]
        Counts of samples left out by selection rules, by reason.
    """

    name = ""
    splits: tuple[str, ...] = ("train", "val", "test")

    def __init__(self, root: str | Path, split: str):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(self.root, f"{self.name} root directory not found")
        if split not in self.splits:
            raise InputError(None, f"{self.name}: unknown split {split!r}; expected one of {self.splits}")
        self.split = split
        #: The selection options in effect, JSON-ready (written to gt_info.json by the export).
        self.options: dict[str, Any] = {}
        self.failures: dict[str, str] = {}
        self.skipped: dict[str, int] = {}
        self._ids: list[str] | None = None

    # -- to implement -------------------------------------------------------------------
    def _candidate_ids(self) -> list[str]:
        """Ids before record-level selection (split rules, split file), in dataset order."""
        raise NotImplementedError

    def read(self, sample_id: str) -> Record:
        """Read one sample; raise :class:`InputError` (naming the file) when it is broken."""
        raise NotImplementedError

    def _select(self, record: Record) -> None:
        """Raise :class:`SampleSkipped` when a readable record is to be left out."""

    def _index_of(self, sample_id: str) -> int | None:
        """The integer index (COCO image id) an id gives before reading, when it is known."""
        return None

    #: Whether :meth:`object_key` reads a file per id (ObMan's metas; DexYCB's key is part of
    #: the id): a run that groups its pairs then shows a progress bar over the reads.
    object_key_reads = False

    def object_key(self, sample_id: str) -> str | None:
        """Which object model the pair of ``sample_id`` holds (a file path), or None when the
        adapter does not tell; used only to group pairs in the run order."""
        return None

    def _listing_source(self) -> Path:
        """The file or directory the ids are listed from (named when an id is refused)."""
        split_file = getattr(self, "split_file", None)
        return Path(split_file) if split_file is not None else self.root

    def _screened_ids(self) -> list[str]:
        """:meth:`_candidate_ids` less the refused ones, which go to :attr:`failures`.

        ``_candidate_ids`` records there what its listing met that is not a sample (a meta
        name that is not a file, a sequence whose folder is a dangling link); each failure
        new to :attr:`failures` is also a warning on the ``hoprep.datasets`` logger, so that
        the console names it.
        """
        from hoprep.datasets.files import screen_ids

        before = dict(self.failures)
        ids, refused = screen_ids(self._candidate_ids(), self._listing_source(), self._index_of)
        self.failures.update(refused)
        for sid, message in self.failures.items():
            if before.get(sid) != message:
                log.warning("%s", message)
        return ids

    @property
    def _selects_records(self) -> bool:
        """Whether :meth:`_select` needs the records (then :meth:`ids` reads the split)."""
        return False

    # -- shared ---------------------------------------------------------------------------
    def ids(self) -> list[str]:
        """The split's sample ids, in dataset order.

        When the adapter selects on record content (DexYCB's test-time contact filter), this
        reads every candidate once; failures found on the way go to :attr:`failures`.
        """
        if self._ids is None:
            if self._selects_records:
                self._ids = [r.id for r in self.iter_records()]
            else:
                self._ids = self._screened_ids()
        return list(self._ids)

    def num_candidates(self) -> int:
        """Number of samples :meth:`iter_records` will try (before record-level selection)."""
        return len(self._screened_ids())

    def iter_records(self, ids: Iterable[str] | None = None,
                     on_error: Callable[[str, str], None] | None = None) -> Iterator[Record]:
        """Yield the records of ``ids`` (default: the split), one at a time.

        A broken sample is skipped: its message goes to :attr:`failures` and to ``on_error(id,
        message)`` (default: a warning on the ``hoprep.datasets`` logger). Records are not
        kept, so memory does not grow with the number read. Explicit ``ids`` are read as
        given (no selection rule applies to them).
        """
        report = on_error or (lambda sid, msg: log.warning("%s", msg))
        explicit = ids is not None
        for sid in (list(ids) if explicit else self._screened_ids()):
            try:
                record = self.read(sid)
                if not explicit:
                    self._select(record)
            except SampleSkipped as exc:
                self.skipped[exc.reason] = self.skipped.get(exc.reason, 0) + 1
                continue
            except HoprepError as exc:
                self.failures[sid] = str(exc)
                report(sid, str(exc))
                continue
            self.failures.pop(sid, None)
            yield record

    def __len__(self) -> int:
        return len(self.ids())


def read_split_file(path: str | Path) -> list[str]:
    """A split file: a JSON list of id strings (or integers), e.g. gSDF's ``splits/test_6k.json``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputError(path, "split file not found") from exc
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable JSON split file ({exc})") from exc
    if not isinstance(data, list) or not all(isinstance(x, (str, int)) for x in data):
        raise InputError(path, "a split file must be a JSON list of id strings")
    return [str(x) for x in data]
