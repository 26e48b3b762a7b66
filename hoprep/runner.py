"""Generic batch orchestration: run one task per id, in a process pool or on a Dask cluster.

The runner knows nothing of geometry. A *task* is a picklable object with two methods:

``task(id) -> Outcome``
    does the work for one id and returns what happened (``ok`` or ``rejected``, with a reason,
    warnings, per-stage timings and a small JSON-able ``info`` dict). Any exception it raises is
    caught, recorded as a failure of that id, and the run goes on.
``task.outputs(id) -> list[Path]``
    the files the task writes for that id (empty for a rejected id is fine).
``task.order(ids, progress) -> list[list[str]]`` (optional)
    the ids still to do (the same ids) in groups, in the order to run them: a task whose ids
    share expensive inputs (the object models of a dataset) groups them. A local pool sends
    each group (split into :data:`MAX_GROUP` ids at most) to one worker, which runs it in
    order, so that its in-memory caches hit and no two workers build the same input at once;
    a Dask cluster gets one task per group.
    Results and files do not depend on the grouping or the order.
``task.warm_up()`` (optional)
    loads what every process needs before its first id (models, compiled kernels), so that
    no id's timings carry a process's start-up: each worker of a local pool calls it once at
    its start, a local run once before its first id, a Dask worker before each group (the
    task's to make a repeat cheap). An exception in it is ignored: the ids then meet the
    same problem and each reports it as its own failure.

Worker processes of a local pool are each confined to their share of the cores this
process may use (:func:`confine_worker`): the native libraries of the geometry stages
(fcpw's closest-point queries, libigl's winding numbers) run threads of their own on every
core a process may use, so ``workers`` processes on as many cores would otherwise run
``workers`` times as many busy threads as cores.

Resume: after an id succeeds (or is rejected) the runner writes a completion marker
``state_dir/ID.json`` LAST and atomically; it holds the outcome, the sizes of the declared
outputs and a fingerprint of the run's arguments. A restarted run with the same fingerprint
skips every id whose marker is present and whose outputs still have the recorded sizes, and
reuses the recorded outcome, so a killed-and-restarted run ends with the same files and the
same summary counts as an uninterrupted one. Failed ids get no marker and are retried. A task
that records the size and mtime of an id's input files in ``Outcome.info["inputs"]``
(:func:`input_stats`) gets the id computed again when one of them changed (one warning per
run gives the count).

Results are collected by id and reported in sorted-id order, so they do not depend on the
number of workers or on completion order.

Signals: SIGINT (Ctrl-C) and SIGTERM stop a run promptly (:class:`Interrupted`): the work not
started is cancelled, the outcome of every id that finished is collected (its marker
written: a worker reports each id as it finishes, not its group at the end) and the worker
processes are ended. Workers ignore SIGINT (the terminal sends it to all of them; the parent
decides) and end with their parent even when it is killed outright (Linux: the parent-death
signal; elsewhere a thread that watches the parent).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import pickle
import select
import signal
import struct
import sys
import threading
import time
import traceback
from collections import Counter
from concurrent.futures import CancelledError, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

from tqdm.auto import tqdm

from hoprep.errors import HoprepError, InputError, OutputError
from hoprep.io import check_writable, remove_stale_temps, write_json_atomic

STATUSES = ("ok", "rejected", "failed")
log = logging.getLogger("hoprep.runner")


@dataclasses.dataclass
class Outcome:
    """What happened to one id.

    Attributes
    ----------
    id : str
    status : str
        ``"ok"``, ``"rejected"`` (a deliberate, reasoned refusal, e.g. a failed mesh check) or
        ``"failed"`` (an exception; set by the runner).
    reason : str or None
        Short machine-readable reason of a rejection (counted in the summary).
    error : str or None
        ``"ExceptionType: message"`` of a failure.
    warnings : list of str
    timings : dict of str to float
        Seconds spent per stage (see :func:`stage`).
    info : dict
        Small JSON-able data the caller collects after the run (e.g. annotation fields).
    skipped : bool
        True when the outcome was read back from a completion marker (resume).
    """

    id: str
    status: str = "ok"
    reason: str | None = None
    error: str | None = None
    warnings: list[str] = dataclasses.field(default_factory=list)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    info: dict[str, Any] = dataclasses.field(default_factory=dict)
    skipped: bool = False

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("skipped")
        return d


class Task(Protocol):
    def __call__(self, id: str) -> Outcome: ...

    def outputs(self, id: str) -> list[Path]: ...


def worker_cores(index: int, workers: int, cores: Sequence[int]) -> set[int]:
    """The cores of worker ``index`` of ``workers``: an equal share of ``cores`` (at least one;
    with more workers than cores, worker ``index`` shares core ``index % len(cores)``)."""
    cores = sorted(cores)
    if workers >= len(cores):
        return {cores[index % len(cores)]}
    per = len(cores) // workers
    return set(cores[index * per:(index + 1) * per])


def confine_worker(cores: set[int]) -> None:
    """Confine this process's native threads to ``cores``.

    fcpw's batch query runs threads of its own, and they run on the process's allowed cores
    (its affinity: confined to one core, a query takes as much CPU time as wall time);
    libigl's ``parallel_for`` reads ``IGL_NUM_THREADS`` at its first use. Both are set here,
    before the first query. A platform without ``sched_setaffinity`` (macOS) keeps the
    default.
    """
    os.environ["IGL_NUM_THREADS"] = str(len(cores))
    if hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cores)


@contextlib.contextmanager
def stage(timings: dict[str, float], name: str) -> Iterator[None]:
    """Add the wall time of the ``with`` body to ``timings[name]`` (seconds)."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0


def parse_shard(text: str) -> tuple[int, int]:
    """Parse ``"K/N"`` (0 <= K < N) into ``(K, N)``."""
    try:
        k, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise InputError(None, f"--shard must look like K/N (e.g. 0/4), got {text!r}") from None
    _check_shard((k, n))
    return k, n


def _check_shard(shard: tuple[int, int]) -> None:
    k, n = shard
    if n < 1 or not 0 <= k < n:
        raise InputError(None, f"shard {k}/{n}: need N >= 1 and 0 <= K < N")


def select_shard(ids: Iterable[str], shard: tuple[int, int] | None) -> list[str]:
    """The ids of shard ``(k, n)``: every n-th id of the sorted list, starting at the k-th.

    Round-robin over the sorted ids, so the shards are disjoint, cover all ids, differ in size
    by at most one, and do not depend on the order the ids were given in.
    """
    ids = sorted(set(ids))
    if shard is None:
        return ids
    _check_shard(shard)
    k, n = shard
    return ids[k::n]


def _warm_up(task: Task) -> None:
    """``task.warm_up()`` if the task has one (module docstring); its errors are the ids'."""
    warm = getattr(task, "warm_up", None)
    if warm is None:
        return
    try:
        warm()
    except Exception as exc:  # noqa: BLE001 - the ids report their own errors
        log.debug("warm-up failed, left to the ids: %s: %s", type(exc).__name__, exc)


def _run_one(task: Task, id: str) -> Outcome:
    """Run ``task(id)``; an exception becomes a ``failed`` outcome instead of ending the run."""
    t0 = time.perf_counter()
    try:
        out = task(id)
        if not isinstance(out, Outcome) or out.status not in ("ok", "rejected"):
            raise TypeError(f"task returned {out!r}, expected an Outcome with status ok/rejected")
    except Exception as exc:  # noqa: BLE001 - one bad id must not end a batch run
        tb = traceback.format_exc(limit=-3)
        out = Outcome(id=id, status="failed", error=f"{type(exc).__name__}: {exc}",
                      info={"traceback": tb})
    out.id = id
    out.timings["total"] = time.perf_counter() - t0
    return out


class _Markers:
    """Completion markers ``state_dir/ID.json``, tied to a fingerprint of the run arguments."""

    def __init__(self, state_dir: Path, fingerprint: str):
        self.dir = Path(state_dir)
        self.fingerprint = fingerprint
        self._base: str | None = None
        self._real_dirs: dict[str, str] = {}
        #: ``(id, first changed input)`` of the markers whose inputs changed (:meth:`load`).
        self.changed: list[tuple[str, str]] = []

    def path(self, id: str) -> Path:
        return self.dir / f"{id}.json"

    def load(self, task: Task, id: str) -> Outcome | None:
        """The recorded outcome of ``id`` when its marker and outputs are complete, else None.

        A marker that is not what :meth:`save` writes (hand-edited, from another tool, cut
        short) is ignored with a warning naming it: the id is computed again.
        """
        path = self.path(id)
        try:
            rec = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return _bad_marker(path, f"not readable JSON ({exc})")
        try:
            outcome, sizes = _marker_fields(rec)
        except (TypeError, ValueError) as exc:
            return _bad_marker(path, str(exc))
        if rec.get("fingerprint") != self.fingerprint:
            return None
        expected = self._sizes(task, id) if outcome.status == "ok" else {}
        if sizes != expected or any(s is None for s in sizes.values()):
            return None
        changed = changed_input(outcome.info.get("inputs"))
        if changed is not None:
            self.changed.append((id, changed))
            return None
        outcome.skipped = True
        return outcome

    def _sizes(self, task: Task, id: str) -> dict[str, int | None]:
        """Sizes of the declared outputs, keyed by their path relative to the state directory.

        Relative to the (resolved) state directory, so the same run reached through a
        relative or an absolute path, from another working directory, or after the output
        directory was moved, finds its markers valid.
        """
        if self._base is None:
            self._base = os.path.realpath(self.dir)
        sizes = {}
        for p in task.outputs(id):
            parent, name = os.path.split(os.fspath(p))
            if parent not in self._real_dirs:  # one realpath per directory, not per file
                self._real_dirs[parent] = os.path.relpath(os.path.realpath(parent or "."), self._base)
            sizes[os.path.join(self._real_dirs[parent], name)] = _size(p)
        return sizes

    def load_all(self, task: Task, ids: list[str], keep_info: bool) -> dict[str, Outcome]:
        """The outcomes of the ids already done, by id."""
        done = {}
        for i in ids:
            out = self.load(task, i)
            if out is not None:
                if not keep_info:
                    out.info = {}
                done[i] = out
        if self.changed:
            first, path = self.changed[0]
            log.warning("%d ids whose input files changed since their completion marker are "
                        "computed again (e.g. %s: %s)", len(self.changed), first, path)
        return done

    def save(self, task: Task, out: Outcome) -> None:
        outputs = self._sizes(task, out.id) if out.status == "ok" else {}
        missing = [p for p, s in outputs.items() if s is None]
        if missing:
            raise HoprepError(f"task reported success for {out.id} but did not write {missing[0]}")
        write_json_atomic(self.path(out.id), {"fingerprint": self.fingerprint,
                                              "outcome": out.to_json(), "outputs": outputs})


def read_marker(state_dir: str | Path, id: str, fingerprint: str | None = None) -> Outcome:
    """The outcome recorded in the completion marker of ``id`` (``skipped`` set).

    With ``fingerprint``, a marker written under another one (a run with other options) is
    refused too: the run-level files of a run are made only from its own markers.
    """
    path = Path(state_dir) / f"{id}.json"
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
        outcome, _ = _marker_fields(rec)
    except (OSError, UnicodeDecodeError, ValueError, TypeError) as exc:
        raise HoprepError(f"{path}: no readable completion marker ({exc})") from None
    if fingerprint is not None and rec.get("fingerprint") != fingerprint:
        raise HoprepError(f"{path}: written by a run with other options (fingerprint "
                          f"{str(rec.get('fingerprint'))[:12]}, this run's {fingerprint[:12]}) "
                          "while this run ran; run it again")
    outcome.skipped = True
    return outcome


def input_stats(paths: Iterable[str | Path]) -> dict[str, list[int]]:
    """``{resolved path: [size, mtime_ns]}`` of a task's input files, for ``Outcome.info["inputs"]``.

    A task that records them there gets its id computed again when any of them changes
    (:func:`changed_input`); a missing file is recorded as ``[-1, -1]``.
    """
    stats = {}
    for p in paths:
        real = os.path.realpath(p)
        try:
            st = os.stat(real)
            stats[real] = [st.st_size, st.st_mtime_ns]
        except OSError:
            stats[real] = [-1, -1]
    return stats


def changed_input(recorded: Any) -> str | None:
    """The first input of ``recorded`` (:func:`input_stats`) whose size or mtime differ now, or None."""
    if not isinstance(recorded, dict):
        return None
    for path, old in recorded.items():
        if input_stats([path]).get(os.path.realpath(path)) != old:
            return path
    return None


def rerun_ids(task: Task, ids: Sequence[str], state_dir: str | Path, fingerprint: str) -> list[Outcome]:
    """Compute ``ids`` again in this process, replacing their markers (ids whose recorded
    outputs turned out unreadable: they are not done). Returns their new outcomes."""
    markers = _Markers(Path(state_dir), fingerprint)
    outcomes = []
    if ids:
        _warm_up(task)
    for i in ids:
        markers.path(i).unlink(missing_ok=True)
        out = _run_one(task, i)
        if out.status != "failed":
            try:
                markers.save(task, out)
            except OutputError as exc:
                out = Outcome(i, status="failed", error=f"{type(exc).__name__}: {exc}", timings=out.timings)
        outcomes.append(out)
    return outcomes


_OUTCOME_FIELDS = {f.name for f in dataclasses.fields(Outcome)} - {"skipped"}


def _marker_fields(rec: Any) -> tuple[Outcome, dict]:
    """The outcome and output sizes of a marker record; ValueError/TypeError when malformed."""
    if not isinstance(rec, dict) or not isinstance(rec.get("outcome"), dict) \
            or not isinstance(rec.get("outputs", {}), dict):
        raise ValueError("expected an object with 'fingerprint', 'outcome' and 'outputs'")
    fields = rec["outcome"]
    if set(fields) - _OUTCOME_FIELDS or not isinstance(fields.get("id"), str) \
            or fields.get("status") not in ("ok", "rejected"):
        raise ValueError("its 'outcome' is not a recorded ok/rejected outcome")
    return Outcome(**fields), rec.get("outputs", {})


def _bad_marker(path: Path, problem: str) -> None:
    log.warning("%s: ignoring the completion marker (%s); the id is computed again", path, problem)
    return None


def _size(path: Path | str) -> int | None:
    try:
        return os.stat(path).st_size
    except FileNotFoundError:
        return None


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM): the ids that finished are recorded (their
    markers written), the others were cancelled and the worker processes ended.

    A ``KeyboardInterrupt``, so that code catching Ctrl-C catches it; ``signum`` is the
    signal (a command exits ``128 + signum``: 130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


#: The signal that asked the running pool to stop (set by the handler :func:`_stop_signals`
#: installs; the pool's loop checks it between two short waits).
_STOP: list[int] = []
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def _stop_signals(defer: bool) -> Iterator[None]:
    """While active, SIGINT and SIGTERM stop the run: with ``defer`` the handler only records
    the signal in :data:`_STOP` (the pool's loop stops at its next check, so the handler never
    interrupts the loop halfway through starting a worker or collecting an outcome);
    otherwise it raises :class:`Interrupted` at once (a run in this process).

    Only in the main thread (the only one where Python runs signal handlers); a signal
    ignored on entry (a background job's SIGINT) stays ignored; the previous handlers are
    restored on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001 - the signal module's signature
        if not defer:
            raise Interrupted(signum)
        _STOP[:] = [signum]

    previous = {s: signal.getsignal(s) for s in _STOP_SIGNALS}
    _STOP.clear()
    for s, old in previous.items():
        if old is not signal.SIG_IGN:
            signal.signal(s, handler)
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old if old is not None else signal.SIG_DFL)
        _STOP.clear()


def _check_stop() -> None:
    """Raise :class:`Interrupted` when a signal asked the run to stop."""
    if _STOP:
        raise Interrupted(_STOP[0])


def run_tasks(task: Task, ids: Sequence[str], *, workers: int = 1, shard: tuple[int, int] | None = None,
              scheduler: str | None = None, state_dir: str | Path | None = None,
              fingerprint: str = "", progress: bool = True, desc: str = "pairs",
              mp_context: str = "spawn", keep_info: bool = True,
              id_source: str | Path | None = None) -> "RunSummary":
    """Run ``task`` over ``ids`` and return the summary.

    Parameters
    ----------
    task : Task
        Picklable callable with an ``outputs(id)`` method (module docstring).
    ids : sequence of str
        All ids; duplicates are dropped and the list is sorted before sharding.
    workers : int
        Processes in the local pool; 1 runs in this process (no pickling, easiest to debug).
    shard : (k, n) or None
        Run only shard k of n (:func:`select_shard`).
    scheduler : str or None
        Address of a Dask distributed scheduler (``tcp://host:8786``); ``workers`` is then
        ignored and the cluster's workers run the tasks.
    state_dir : path or None
        Where completion markers live; None disables resume.
    fingerprint : str
        Identifies the run's arguments; markers written under another fingerprint are ignored.
    keep_info : bool
        Keep each ``Outcome.info`` in the returned summary. With False (and a ``state_dir``)
        the info of finished ids lives only in their markers (:func:`read_marker`), so the
        memory of a run over 100k ids does not grow with what the tasks report.
    id_source : path or None
        The file the ids came from, named in the failure of an id that cannot name a file
        (such ids fail one by one; the others run).

    Raises
    ------
    Interrupted
        SIGINT or SIGTERM arrived (module docstring): the outcomes of the ids that finished
        were collected (markers written), the rest cancelled; no summary is returned.
    """
    if workers < 1:
        raise InputError(None, f"workers must be >= 1, got {workers}")
    todo_all = select_shard(ids, shard)
    t0 = time.perf_counter()
    where = f"{id_source}: " if id_source is not None else ""
    results = {i: Outcome(i, status="failed", error=where + problem)
               for i in todo_all if (problem := id_problem(i)) is not None}
    prepare_outputs(task, [i for i in todo_all if i not in results], state_dir)
    markers = _Markers(Path(state_dir), fingerprint) if state_dir is not None else None
    if markers is not None:
        results.update(markers.load_all(task, [i for i in todo_all if i not in results], keep_info))
    todo = [i for i in todo_all if i not in results]
    groups = _grouped(task, todo, progress)
    bar = tqdm(total=len(todo_all), initial=len(results), desc=desc, disable=not progress,
               dynamic_ncols=True)

    first = [True]

    def collect(out: Outcome) -> None:
        if first[0]:  # the rate starts with the first result: worker start-up and a first
            first[0] = False  # compilation of the kernels stay out of the ETA
            bar.reset()
            bar.update(len(results))
        if markers is not None and out.status != "failed":
            try:
                markers.save(task, out)
            except OutputError as exc:  # e.g. a full disk: the id is not done, the run goes on
                out = Outcome(out.id, status="failed", error=f"{type(exc).__name__}: {exc}",
                              timings=out.timings)
            if not keep_info:
                out.info = {}
        results[out.id] = out
        bar.update(1)

    local = scheduler is None and (workers == 1 or len(todo) <= 1)
    if not local and scheduler is None:
        _warn_if_oversubscribed(workers)
    stopped = None
    with bar, _stop_signals(defer=scheduler is None and not local):
        if scheduler is not None:
            stopped = _run_dask(task, groups, scheduler, collect)
        elif local:
            if todo:
                _warm_up(task)
            for i in (i for g in groups for i in g):
                collect(_run_one(task, i))
        else:
            _run_pool(task, groups, workers, mp_context, collect)
            _check_stop()  # a signal during the last outcomes is not lost
    ordered = [results[i] for i in todo_all]
    return RunSummary.from_outcomes(ordered, wall_s=time.perf_counter() - t0, workers=workers,
                                    shard=shard, scheduler=scheduler, stopped=stopped)


#: Most ids a local pool sends to one worker at once (a longer group of ``task.order`` is
#: split): what a dead worker's in-flight failures and the pool's load balance can lose.
MAX_GROUP = 64


def _grouped(task: Task, todo: list[str], progress: bool) -> list[list[str]]:
    """``task.order(todo, progress)`` checked to hold the same ids, long groups split; one id
    per group (in sorted order) for a task without ``order`` or when the check fails."""
    if not hasattr(task, "order"):
        return [[i] for i in todo]
    groups = [list(g) for g in task.order(list(todo), progress)]
    if sorted(i for g in groups for i in g) != todo:
        log.warning("task.order() did not return the same ids; running them in sorted order")
        return [[i] for i in todo]
    return [g[k:k + MAX_GROUP] for g in groups for k in range(0, len(g), MAX_GROUP)]


def id_problem(id: str) -> str | None:
    """Why ``id`` cannot name a file (empty, a path separator, a leading dot), or None."""
    if not id or "/" in id or "\\" in id or id.startswith(".") or "\0" in id:
        return f"id {id!r} cannot name a file (empty, a path separator or a leading dot)"
    return None


def prepare_outputs(task: Task, ids: Sequence[str], state_dir: str | Path | None) -> None:
    """Before the first id: check that the outputs can be written, drop stale temporaries.

    The state directory and the directories of the first id's outputs are created and a file
    is created in each (an :class:`~hoprep.errors.OutputError` naming the directory when
    that fails: a read-only file system, no permission), and the temporary files a killed
    run left there (:func:`hoprep.io.remove_stale_temps`) are removed.
    """
    dirs = [Path(state_dir)] if state_dir is not None else []
    if ids:
        dirs += [Path(p).parent for p in task.outputs(ids[0])]
    for d in dict.fromkeys(dirs):
        check_writable(d)
        for path in remove_stale_temps(d):
            log.info("removed %s, left by a killed run", path)


def finish_run(summary_path: str | Path, summary: dict[str, Any], error: OutputError | None) -> None:
    """Write a run summary; then raise ``error`` (an output that could not be written), if any.

    The summary is written even when an output failed, so the run's outcome is on disk; when
    the summary cannot be written either, the error says so.
    """
    if error is not None:
        summary = {**summary, "output_error": str(error)}
    try:
        write_json_atomic(summary_path, summary, indent=1)
    except OutputError as exc:
        if error is None:
            raise
        raise HoprepError(f"{error}; the run summary could not be written either ({exc.problem})") from exc
    if error is not None:
        raise HoprepError(f"{error} (run summary: {summary_path})") from error


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask; else the machine's count)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _warn_if_oversubscribed(workers: int) -> None:
    """One warning when more worker processes are asked for than the process has cores: each
    worker runs single-threaded, so the extra ones only share cores (and add memory)."""
    cores = usable_cores()
    if workers > cores:
        log.warning("%d workers asked for, but this process may use %d CPU core%s: the extra "
                    "workers share cores and add memory without speeding the run up",
                    workers, cores, "" if cores == 1 else "s")


def _run_pool(task: Task, groups: list[list[str]], workers: int, mp_context: str,
              collect: Callable[[Outcome], None]) -> None:
    """Run ``groups`` of ids in a process pool, each group in one worker; when a worker dies,
    the ids in flight are run again, each once, alone (:func:`_retry_alone`), then a new pool
    goes on."""
    it = _Groups(groups)
    while (lost := _pool_pass(task, it, workers, mp_context, collect)) is not None:
        if lost:
            _retry_alone(task, lost, mp_context, collect)


class _Groups:
    """The groups of ids still to submit; one taken but refused by a pool that broke meanwhile
    goes back to the front (:meth:`put_back`) for the next pool."""

    def __init__(self, groups):
        self._it, self._back = iter(groups), []

    def __iter__(self):
        return self

    def __next__(self):
        return self._back.pop() if self._back else next(self._it)

    def put_back(self, group) -> None:
        self._back.append(group)


def _retry_alone(task: Task, ids: list[str], mp_context: str,
                 collect: Callable[[Outcome], None]) -> None:
    """Run ``ids`` (in flight when a worker died) again, one at a time in a one-worker pool.

    Which id killed the worker cannot be told (every id in flight is lost with a broken pool,
    the other workers' too), so each gets one more try, alone: an id whose worker dies again
    is the one that kills it and fails; the ids after it go on in a fresh worker.
    """
    it = _Groups([[i] for i in ids])
    while (lost := _pool_pass(task, it, 1, mp_context, collect, window=1)) is not None:
        for i in lost:
            collect(Outcome(i, status="failed",
                            error="worker process died, twice: also when run alone"))


_INSTALLED: list = []  # the task of this worker process and its outcome pipe (the initializer's)


def _install_task(guard: "_ParentGuard", task: Task, slots, workers: int, cores: Sequence[int],
                  sink: "_OutcomePipe") -> None:
    """The pool's initializer: SIGINT ignored (the parent decides), the worker bound to end with
    its parent (``guard``); keep the task and the pipe its outcomes go back by; confine the
    worker to its cores (its index taken from the shared counter ``slots``; no cores: a
    platform without CPU affinity), then the task's warm-up (on those cores)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _unblock_sigint()  # blocked since the worker was started (:func:`_sigint_blocked`)
    _end_with_parent(guard.parent)
    _INSTALLED[:] = [task, sink]
    if cores:
        with slots.get_lock():
            index = slots.value
            slots.value += 1
        confine_worker(worker_cores(index, workers, cores))
    _warm_up(task)


def _run_installed(ids: list[str]) -> None:
    """One group in a worker: each outcome goes back to the parent as soon as it is known."""
    task, sink = _INSTALLED
    for i in ids:
        sink.send(_run_one(task, i))


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while a pool may start a worker: the worker inherits the
    mask, so a Ctrl-C during its start-up (seconds of imports) does not raise in it; it ignores
    SIGINT from its initializer on. A SIGINT meanwhile waits and reaches this process after."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - Windows
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _unblock_sigint() -> None:
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


class _ParentGuard:
    """The first of a pool's initializer arguments: a spawned worker unpickles it before the
    task (whose imports take seconds), and unpickling it binds the worker to end with
    ``parent`` (:func:`_end_with_parent`), so a parent killed meanwhile ends it too."""

    def __init__(self, parent: int):
        self.parent = parent

    def __reduce__(self):
        return _guarded, (self.parent,)


def _guarded(parent: int) -> _ParentGuard:
    _end_with_parent(parent)
    return _ParentGuard(parent)


_BOUND: list[int] = []  # the parents this process is bound to


def _end_with_parent(parent: int) -> None:
    """End this worker when process ``parent`` ends, however it ends (SIGKILL included).

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGTERM)``; elsewhere a daemon thread that checks every
    second that the parent is still this process's parent. Either way a parent that already
    ended before this call ends the worker now. A second call changes nothing.
    """
    if parent in _BOUND:  # a worker forked by a worker is bound to its own parent
        return
    _BOUND.append(parent)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(1, signal.SIGTERM, 0, 0, 0) == 0:  # PR_SET_PDEATHSIG = 1
                if os.getppid() != parent:
                    os._exit(1)
                return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="hoprep-parent-watch", daemon=True).start()


class _OutcomePipe:
    """The outcomes of one pool's workers, sent back one by one as each id finishes.

    One pipe for all workers; a writer holds ``lock`` for a whole frame (8-byte length, then
    the pickled :class:`Outcome`). The parent reads without blocking and keeps only complete
    frames, so a worker killed halfway through a frame (out of memory, a stopped run) cannot
    stall it: the incomplete frame is the last in the pipe (the lock) and is dropped.
    """

    def __init__(self, context):
        self._reader, self._writer = context.Pipe(duplex=False)
        self._lock = context.Lock()
        self._buffer = bytearray()
        os.set_blocking(self._reader.fileno(), False)

    def __getstate__(self):  # what a worker gets: the writing end
        return {"_writer": self._writer, "_lock": self._lock}

    def send(self, out: Outcome) -> None:
        """In a worker: send ``out`` (an outcome that cannot be pickled is sent as a failure)."""
        try:
            data = pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - e.g. a lambda in info: that id failed
            data = pickle.dumps(Outcome(out.id, status="failed", timings=out.timings,
                                        error=f"its outcome cannot be sent back: {type(exc).__name__}: {exc}"))
        frame = memoryview(struct.pack("!Q", len(data)) + data)
        fd = self._writer.fileno()
        with self._lock:
            while frame:
                frame = frame[os.write(fd, frame):]

    def receive(self, timeout: float) -> list[Outcome]:
        """In the parent: the outcomes whose frames are complete, waiting up to ``timeout``
        seconds for the first bytes."""
        fd = self._reader.fileno()
        if timeout > 0:
            select.select([fd], [], [], timeout)
        with contextlib.suppress(BlockingIOError):
            while chunk := os.read(fd, 1 << 20):
                self._buffer += chunk
        outs = []
        while len(self._buffer) >= 8:
            n = struct.unpack("!Q", self._buffer[:8])[0]
            if len(self._buffer) < 8 + n:
                break
            outs.append(pickle.loads(self._buffer[8:8 + n]))  # our own workers' frames
            del self._buffer[:8 + n]
        return outs

    def close(self) -> None:
        self._reader.close()
        self._writer.close()


#: Seconds the pool's loop waits for an outcome before it checks its futures and signals.
_POLL_S = 0.1


def _pool_pass(task: Task, it: "_Groups", workers: int, mp_context: str,
               collect: Callable[[Outcome], None], window: int | None = None) -> list[str] | None:
    """Drain ``it`` (groups of ids) through one pool, at most ``window`` groups pending (default
    4 per worker); None when done, or, when the pool broke (a worker died), the ids in flight
    that reported no outcome (not collected; ids may be left in ``it``, and a group the
    broken pool refused is put back there).

    A stop (:class:`Interrupted`, or any error) cancels what has not started, collects what
    finished and ends the workers before it propagates.
    """
    # A bounded window of pending futures keeps memory flat for runs over 100k ids. The
    # task goes to each worker once, at its start: a task holding a whole dataset's index
    # (hoeval's GT annotations) would otherwise be pickled again for every id.
    window = window or 4 * workers
    pending: dict[Any, set[str]] = {}  # future -> its ids not reported yet
    owner: dict[str, Any] = {}          # id -> its future
    context = get_context(mp_context)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    sink = _OutcomePipe(context)

    def take(outs: list[Outcome]) -> None:
        for out in outs:
            fut = owner.pop(out.id, None)
            if fut is not None:
                pending[fut].discard(out.id)
                collect(out)

    refused = False   # the pool refused a group: it broke while groups were submitted
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_install_task,
                               initargs=(_ParentGuard(os.getpid()), task, context.Value("i", 0), workers,
                                         cores, sink))
    try:
        while True:
            while not refused and len(pending) < window and (nxt := next(it, None)) is not None:
                try:
                    with _sigint_blocked():  # a submit may start a worker
                        fut = pool.submit(_run_installed, nxt)
                except BrokenProcessPool:   # a worker died since the last check
                    it.put_back(nxt)
                    refused = True
                    break
                pending[fut] = set(nxt)
                owner.update(dict.fromkeys(nxt, fut))
            if not pending:
                if refused:   # nothing in flight was lost; a new pool takes the rest
                    return []
                break
            take(sink.receive(_POLL_S))
            _check_stop()
            done = [f for f in pending if f.done()]
            if not done:
                continue
            take(sink.receive(0))  # a finished group's outcomes were sent before it returned
            broken = any(_group_error(f).startswith("worker process died") for f in done)
            if broken:  # the pool ends its other workers: what they finished still counts
                _end_workers(pool)
                take(sink.receive(0))
                lost = sorted(i for fut in pending for i in pending[fut])
                pending.clear()
                return lost
            for fut in done:
                error = _group_error(fut)
                for i in sorted(pending.pop(fut)):
                    owner.pop(i, None)
                    collect(Outcome(i, status="failed", error=error))
    except BaseException as exc:
        _end_workers(pool)
        if isinstance(exc, KeyboardInterrupt):  # a stop: keep what finished
            take(sink.receive(0))
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        sink.close()
    return None


def _group_error(fut) -> str:
    """Why the ids of a finished group that reported no outcome failed."""
    if fut.cancelled() or not fut.done():
        return "worker process died (pool broken)"
    exc = fut.exception()
    if isinstance(exc, BrokenProcessPool):  # the worker died (killed, out of memory, crash)
        return f"worker process died: {exc}"
    return f"{type(exc).__name__}: {exc}" if exc is not None else "the worker reported no outcome"


def _end_workers(pool: ProcessPoolExecutor, grace_s: float = 2.0) -> None:
    """Cancel the pool's work not started and end its worker processes (SIGTERM, then SIGKILL
    after ``grace_s``), waiting until they are gone."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # gone after a shutdown
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join()


def _run_group(task: Task, ids: list[str]) -> list[Outcome]:
    """One group of ids, in order, in one worker (of a local pool, or of Dask after the warm-up)."""
    return [_run_one(task, i) for i in ids]


def _run_warm_group(task: Task, ids: list[str]) -> list[Outcome]:
    """One group in a Dask worker, after the task's warm-up (a repeat is the task's to make
    cheap: a Dask worker runs many groups)."""
    _warm_up(task)
    return _run_group(task, ids)


#: Seconds between two looks of a Dask run at its futures and its cluster.
_DASK_POLL_S = 0.5
#: Seconds a Dask cluster may stay without a worker before the run stops (a cluster that
#: replaces a lost worker within it goes on).
DASK_NO_WORKER_S = 10.0


def _run_dask(task: Task, groups: list[list[str]], scheduler: str,
              collect: Callable[[Outcome], None]) -> str | None:
    """Run ``groups`` on the Dask cluster at ``scheduler``, one task per group.

    A lost scheduler, or a cluster left without workers for :data:`DASK_NO_WORKER_S`, stops
    the run: what finished is collected, every id not run fails with the returned reason (one
    line naming the scheduler, or the lost worker) and a rerun resumes, on the cluster or
    locally. A group whose Dask task failed (its worker died, a lost input) fails its ids.
    """
    try:
        from dask.distributed import Client
        from dask.distributed import wait as dask_wait
    except ImportError as exc:  # pragma: no cover - dask is an optional extra
        raise HoprepError("--scheduler needs dask[distributed] (pip install 'hoprep[distributed]')") from exc
    try:
        client = Client(scheduler)
    except (OSError, TimeoutError) as exc:
        raise HoprepError(f"cannot connect to the Dask scheduler {scheduler}: {exc}") from None
    left: dict[Any, list[str]] = dict(enumerate(groups))  # not collected yet: by future once sent
    stopped = None
    watch = _ClusterWatch(client, scheduler)
    try:
        if not groups:
            return None
        # Ship the task once to every worker instead of once per id; a group runs in one worker.
        try:
            task_f = client.scatter(task, broadcast=True, hash=False)
        except TimeoutError as exc:
            raise _NoWorker(f"the Dask cluster {scheduler} has no worker ({exc})") from None
        futures = client.map(_run_warm_group, [task_f] * len(groups), groups, pure=False)
        left = dict(zip(futures, groups))
        while left and stopped is None:
            with contextlib.suppress(TimeoutError, CancelledError):
                dask_wait(list(left), timeout=_DASK_POLL_S, return_when="FIRST_COMPLETED")
            stopped = watch.problem()  # before the results: a lost scheduler cancels every future
            if stopped is not None:
                break
            for fut in [f for f in left if f.done()]:
                try:
                    outcomes = fut.result()
                except CancelledError as exc:  # its worker and the task's data were lost
                    stopped = watch.problem() or watch.cancelled(exc)
                    break
                except Exception as exc:  # noqa: BLE001 - the group's ids fail, the run goes on
                    error = f"Dask task failed: {type(exc).__name__}: {exc}"
                    outcomes = [Outcome(i, status="failed", error=error) for i in left[fut]]
                del left[fut]
                for out in outcomes:
                    collect(out)
                fut.release()
    except _NoWorker as exc:
        stopped = str(exc)
    except (OSError, TimeoutError, CancelledError) as exc:  # the connection to the scheduler broke
        stopped = watch.problem() or f"lost the Dask scheduler {scheduler} ({type(exc).__name__}: {exc})"
    finally:
        with contextlib.suppress(Exception), _quiet("distributed"):  # no traceback of its reconnect
            client.close(timeout=2)
    if stopped is not None:
        log.info("%s: stopping; %d ids not run (a rerun resumes)", stopped, sum(map(len, left.values())))
        for ids in left.values():
            for i in ids:
                collect(Outcome(i, status="failed", error=stopped))
    return stopped


class _NoWorker(Exception):
    """A Dask cluster without a worker to take the task (its message says which)."""


class _ClusterWatch:
    """What stops a Dask run: its client no longer connected to the scheduler, or a cluster
    without workers for :data:`DASK_NO_WORKER_S` (naming the workers it lost)."""

    def __init__(self, client, scheduler: str):
        self.client, self.scheduler = client, scheduler
        self.seen: set[str] = set()
        self.empty_since: float | None = None

    def problem(self) -> str | None:
        if self.client.status not in ("running", "newly-created"):
            return f"lost the Dask scheduler {self.scheduler}"
        workers = set(self.client.scheduler_info().get("workers", {}))
        self.seen |= workers
        if workers:
            self.empty_since = None
            return None
        now = time.monotonic()
        self.empty_since = self.empty_since or now
        if now - self.empty_since < DASK_NO_WORKER_S:
            return None
        return (f"the Dask cluster {self.scheduler} has had no worker for {DASK_NO_WORKER_S:g} s "
                f"(lost: {self._lost()})")

    def cancelled(self, exc: BaseException) -> str:
        """The reason of a stop on a task the cluster cancelled (``exc``)."""
        workers = set(self.client.scheduler_info().get("workers", {}))
        self.seen |= workers
        return (f"the Dask cluster {self.scheduler} lost worker {self._lost(workers)} and with it "
                f"the run's tasks ({type(exc).__name__})")

    def _lost(self, workers: set[str] | None = None) -> str:
        workers = set(self.client.scheduler_info().get("workers", {})) if workers is None else workers
        return ", ".join(sorted(self.seen - workers)) or "unknown"


@contextlib.contextmanager
def _quiet(name: str) -> Iterator[None]:
    """Silence logger ``name`` and every logger under it for the ``with`` body (a child with a
    level of its own would otherwise still print)."""
    loggers = [logging.getLogger(n) for n in [name, *logging.root.manager.loggerDict]
               if n == name or n.startswith(name + ".")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


@dataclasses.dataclass
class RunSummary:
    """Counts, rejections, failures and timings of one run (``to_json`` gives the summary file).

    ``stopped``: why a Dask run stopped before its end (its scheduler or its workers lost);
    the ids it did not run failed with that reason, and the summary file has it as
    ``"stopped"`` (no such key after a complete run).
    """

    outcomes: list[Outcome]
    counts: dict[str, int]
    rejections: dict[str, int]
    timings: dict[str, dict[str, float]]
    wall_s: float
    workers: int
    shard: tuple[int, int] | None
    scheduler: str | None
    stopped: str | None = None

    @classmethod
    def from_outcomes(cls, outcomes: list[Outcome], **kw: Any) -> "RunSummary":
        counts = {s: sum(o.status == s for o in outcomes) for s in STATUSES}
        counts["total"] = len(outcomes)
        counts["skipped"] = sum(o.skipped for o in outcomes)
        counts["with_warnings"] = sum(bool(o.warnings) for o in outcomes)
        rejections = dict(sorted(Counter(o.reason or "unspecified" for o in outcomes
                                         if o.status == "rejected").items()))
        return cls(outcomes=outcomes, counts=counts, rejections=rejections,
                   timings=_timing_stats([o for o in outcomes if not o.skipped]), **kw)

    def by_status(self, status: str) -> list[Outcome]:
        return [o for o in self.outcomes if o.status == status]

    def to_json(self) -> dict[str, Any]:
        stopped = {} if self.stopped is None else {"stopped": self.stopped}
        return {
            **stopped,
            "counts": self.counts,
            "rejections": self.rejections,
            "rejected": {o.id: o.reason for o in self.by_status("rejected")},
            "failures": {o.id: o.error for o in self.by_status("failed")},
            "tracebacks": {o.id: o.info.get("traceback") for o in self.by_status("failed")},
            "warnings": {o.id: o.warnings for o in self.outcomes if o.warnings},
            "timings_s": self.timings,
            "wall_s": self.wall_s,
            "workers": self.workers,
            "shard": None if self.shard is None else f"{self.shard[0]}/{self.shard[1]}",
            "scheduler": self.scheduler,
        }

    def write(self, path: str | Path) -> None:
        """Write :meth:`to_json` to ``path`` atomically."""
        write_json_atomic(path, self.to_json(), indent=1)


def _timing_stats(outcomes: list[Outcome]) -> dict[str, dict[str, float]]:
    """Per stage: sum, mean and max seconds over the ids computed in this run."""
    per: dict[str, list[float]] = {}
    for o in outcomes:
        for name, t in o.timings.items():
            per.setdefault(name, []).append(t)
    return {name: {"sum": sum(ts), "mean": sum(ts) / len(ts), "max": max(ts), "count": len(ts)}
            for name, ts in per.items()}
