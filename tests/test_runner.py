"""hoprep.runner: pool/Dask orchestration, resume, shards, failures and the summary."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from hoprep.errors import HoprepError
from hoprep.io import write_npz_atomic
from hoprep.runner import Outcome, parse_shard, run_tasks, select_shard, stage, worker_cores

IDS = [f"{i:03d}" for i in range(12)]


class FileTask:
    """Writes two npz files per id (values seeded by the id); rejects ids ending in 3,
    raises for ids ending in 7, and can simulate a kill (KeyboardInterrupt) at one id."""

    def __init__(self, out: Path, kill_at: str | None = None):
        self.out = Path(out)
        self.kill_at = kill_at

    def outputs(self, id):
        return [self.out / "a" / f"{id}.npz", self.out / "b" / f"{id}.npz"]

    def __call__(self, id):
        timings = {}
        if id.endswith("3"):
            return Outcome(id, status="rejected", reason="too_odd", warnings=["w"])
        if id.endswith("7"):
            raise ValueError(f"bad id {id}")
        a, b = self.outputs(id)
        with stage(timings, "compute"):
            x = np.random.default_rng(int(id)).normal(size=(50, 4)).astype(np.float32)
        with stage(timings, "write"):
            write_npz_atomic(a, x=x)
            if id == self.kill_at:
                raise KeyboardInterrupt  # killed after the first of two outputs
            write_npz_atomic(b, y=x * 2)
        return Outcome(id, timings=timings, info={"sum": float(x.sum())})


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.npz"))}


def test_statuses_summary_and_order(tmp_path):
    summ = run_tasks(FileTask(tmp_path), IDS[::-1], workers=1, progress=False)
    assert [o.id for o in summ.outcomes] == IDS  # sorted, regardless of input order
    assert summ.counts == {"ok": 10, "rejected": 1, "failed": 1, "total": 12,
                           "skipped": 0, "with_warnings": 1}
    js = summ.to_json()
    assert js["rejections"] == {"too_odd": 1}
    assert js["rejected"] == {"003": "too_odd"}
    assert set(js["failures"]) == {"007"} and js["failures"]["007"] == "ValueError: bad id 007"
    assert "bad id" in js["tracebacks"]["007"]
    assert js["timings_s"]["compute"]["count"] == 10
    assert js["timings_s"]["total"]["count"] == 12
    summ.write(tmp_path / "summary.json")
    assert json.loads((tmp_path / "summary.json").read_text())["counts"]["ok"] == 10


def test_pool_matches_in_process(tmp_path):
    s1 = run_tasks(FileTask(tmp_path / "w1"), IDS, workers=1, progress=False)
    s2 = run_tasks(FileTask(tmp_path / "w2"), IDS, workers=2, progress=False)
    assert _tree_bytes(tmp_path / "w1") == _tree_bytes(tmp_path / "w2")
    assert [(o.id, o.status, o.info.get("sum")) for o in s1.outcomes] == \
           [(o.id, o.status, o.info.get("sum")) for o in s2.outcomes]


def test_resume_after_kill_is_byte_identical(tmp_path):
    ref = tmp_path / "ref"
    run_tasks(FileTask(ref), IDS, progress=False, state_dir=ref / "state", fingerprint="f")
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_tasks(FileTask(out, kill_at="005"), IDS, progress=False, state_dir=out / "state",
                  fingerprint="f")
    assert (out / "a" / "005.npz").exists() and not (out / "b" / "005.npz").exists()
    assert not (out / "state" / "005.json").exists()
    calls = []

    class Counting(FileTask):
        def __call__(self, id):
            calls.append(id)
            return super().__call__(id)

    summ = run_tasks(Counting(out), IDS, progress=False, state_dir=out / "state", fingerprint="f")
    # finished ids (ok and rejected) before the kill are skipped; failures are retried
    assert calls == ["005", "006", "007", "008", "009", "010", "011"]
    assert summ.counts["skipped"] == 5 and summ.counts["ok"] == 10
    assert _tree_bytes(out) == _tree_bytes(ref)
    # a third run skips everything that succeeded or was rejected
    calls.clear()
    run_tasks(Counting(out), IDS, progress=False, state_dir=out / "state", fingerprint="f")
    assert calls == ["007"]


def test_resume_reruns_on_changed_output_or_fingerprint(tmp_path):
    st = tmp_path / "state"
    run_tasks(FileTask(tmp_path), IDS[:3], progress=False, state_dir=st, fingerprint="f")
    (tmp_path / "b" / "001.npz").write_bytes(b"truncated")
    s = run_tasks(FileTask(tmp_path), IDS[:3], progress=False, state_dir=st, fingerprint="f")
    assert [o.skipped for o in s.outcomes] == [True, False, True]
    s = run_tasks(FileTask(tmp_path), IDS[:3], progress=False, state_dir=st, fingerprint="g")
    assert not any(o.skipped for o in s.outcomes)


def test_shards_partition_sorted_ids():
    ids = [f"x{i}" for i in range(10)][::-1]
    parts = [select_shard(ids, (k, 3)) for k in range(3)]
    assert sorted(sum(parts, [])) == sorted(ids)
    assert [len(p) for p in parts] == [4, 3, 3]
    assert parts[1] == ["x1", "x4", "x7"]
    assert parse_shard("2/3") == (2, 3)
    for bad in ("3/3", "1", "a/b", "0/0"):
        with pytest.raises(HoprepError):
            parse_shard(bad)


def test_bad_ids_and_workers(tmp_path):
    summ = run_tasks(FileTask(tmp_path), ["a/b", *IDS], progress=False)  # refused per id
    assert "path separator" in summ.to_json()["failures"]["a/b"]
    assert summ.counts["failed"] == 2 and summ.counts["total"] == len(IDS) + 1  # + the "7" id
    with pytest.raises(HoprepError, match="workers"):
        run_tasks(FileTask(tmp_path), IDS, workers=0, progress=False)


def test_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    ref = run_tasks(FileTask(tmp_path / "ref"), IDS, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        summ = run_tasks(FileTask(tmp_path / "dask"), IDS, scheduler=cluster.scheduler_address,
                         progress=False)
    assert summ.counts == ref.counts
    assert summ.scheduler.startswith("inproc://")
    assert _tree_bytes(tmp_path / "dask") == _tree_bytes(tmp_path / "ref")


def test_keep_info_false_leaves_info_in_markers(tmp_path):
    from hoprep.runner import read_marker

    st = tmp_path / "state"
    summ = run_tasks(FileTask(tmp_path), IDS[:4], progress=False, state_dir=st, keep_info=False)
    assert all(o.info == {} for o in summ.outcomes)
    x = np.random.default_rng(2).normal(size=(50, 4)).astype(np.float32)
    assert read_marker(st, "002").info == {"sum": float(x.sum())}
    assert read_marker(st, "003").status == "rejected"
    with pytest.raises(HoprepError, match="marker"):
        read_marker(st, "zzz")


class DyingTask(FileTask):
    """Kills its worker process at one id, like the out-of-memory killer would."""

    def __call__(self, id):
        if id == "004":
            import os
            os._exit(9)
        return super().__call__(id)


def test_dead_worker_fails_its_ids_and_the_run_goes_on(tmp_path):
    ids = [f"{i:03d}" for i in range(40)]
    summ = run_tasks(DyingTask(tmp_path), ids, workers=2, progress=False)
    failed = {o.id for o in summ.by_status("failed")}
    assert "004" in failed and "007" in failed
    assert all("worker process died" in o.error for o in summ.by_status("failed") if o.id[-1] != "7")
    # at most a window (4 x workers) of ids was in flight at the crash; later ones ran in a new pool
    late = [o for o in summ.outcomes if o.id >= "030"]
    assert all(o.status != "failed" or o.id.endswith("7") for o in late)
    assert summ.counts["total"] == 40


class CountedUnpickling(FileTask):
    """A FileTask that records (in a file per process) every time it is unpickled."""

    def __setstate__(self, state):
        self.__dict__.update(state)
        import os
        log = self.out / "unpickled"
        log.mkdir(parents=True, exist_ok=True)
        with open(log / str(os.getpid()), "a") as fh:
            fh.write("x")


def test_pool_ships_the_task_once_per_worker(tmp_path):
    # A task that holds a whole dataset's index must not be pickled again for every id.
    summ = run_tasks(CountedUnpickling(tmp_path), IDS, workers=2, progress=False)
    assert summ.counts["ok"] == 10 and summ.counts["failed"] == 1
    counts = [len(p.read_text()) for p in (tmp_path / "unpickled").iterdir()]
    assert 1 <= len(counts) <= 2 and all(c == 1 for c in counts)


class AffinityTask(FileTask):
    """Reports the cores and libigl thread count its worker process runs with."""

    def __call__(self, id):
        import os
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        return Outcome(id, info={"pid": os.getpid(), "cores": cores,
                                 "igl": os.environ.get("IGL_NUM_THREADS")})


def test_worker_cores_share_the_cores_without_overlap():
    assert [worker_cores(i, 2, [0, 1]) for i in range(2)] == [{0}, {1}]
    assert [worker_cores(i, 2, [4, 5, 6, 7]) for i in range(2)] == [{4, 5}, {6, 7}]
    # more workers than cores: round robin, one core each
    assert [worker_cores(i, 3, [0, 1]) for i in range(3)] == [{0}, {1}, {0}]
    # an odd core left over stays unused rather than shared
    assert [worker_cores(i, 2, [0, 1, 2]) for i in range(2)] == [{0}, {1}]


@pytest.mark.skipif(not hasattr(__import__("os"), "sched_getaffinity"), reason="no CPU affinity here")
def test_pool_workers_are_confined_to_their_share_of_the_cores(tmp_path):
    import os
    allowed = sorted(os.sched_getaffinity(0))
    summ = run_tasks(AffinityTask(tmp_path), IDS[:8], workers=2, progress=False)
    by_pid = {}
    for o in summ.outcomes:
        by_pid.setdefault(o.info["pid"], (tuple(o.info["cores"]), o.info["igl"]))
    shares = [set(worker_cores(i, 2, allowed)) for i in range(2)]
    for cores, igl in by_pid.values():
        assert set(cores) in shares and igl == str(len(cores))
    if len(by_pid) == 2 and len(allowed) >= 2:   # two workers started: disjoint cores
        (a, _), (b, _) = by_pid.values()
        assert not set(a) & set(b)
    # the process running the pool keeps all its cores
    assert sorted(os.sched_getaffinity(0)) == allowed


class OrderedTask(FileTask):
    """Runs its ids in reverse and records the order it saw them in (one worker)."""

    def __init__(self, out, bad=False):
        super().__init__(out)
        self.seen, self.bad = [], bad

    def order(self, ids, progress):
        return [ids[::-1][:-1]] if self.bad else [ids[::-1][:5], ids[::-1][5:]]

    def __call__(self, id):
        self.seen.append(id)
        return super().__call__(id)


def test_task_order_sets_the_run_order_not_the_results(tmp_path):
    task = OrderedTask(tmp_path / "a")
    summ = run_tasks(task, IDS, workers=1, progress=False)
    assert task.seen == IDS[::-1]
    assert [o.id for o in summ.outcomes] == IDS   # reported in sorted-id order
    assert _tree_bytes(tmp_path / "a") == _tree_bytes(run_tasks(FileTask(tmp_path / "b"), IDS, workers=1,
                                                                progress=False) and tmp_path / "b")
    # an order that loses an id is not followed: every id still runs
    bad = OrderedTask(tmp_path / "c", bad=True)
    assert run_tasks(bad, IDS, workers=1, progress=False).counts["total"] == len(IDS)
    assert bad.seen == IDS


class GroupedTask(FileTask):
    """Groups its ids by their last digit's parity, and records each id's worker process."""

    def order(self, ids, progress):
        return [[i for i in ids if int(i) % 2 == 0], [i for i in ids if int(i) % 2]]

    def __call__(self, id):
        import os
        out = super().__call__(id)
        out.info["pid"] = os.getpid()
        return out


def test_a_group_runs_in_one_worker_and_long_groups_are_split(tmp_path, monkeypatch):
    from hoprep import runner

    ids = [f"{i:03d}" for i in range(0, 40, 2)] + ["001", "005", "009", "011"]   # no 3s, 7s
    summ = run_tasks(GroupedTask(tmp_path), ids, workers=2, progress=False)
    assert summ.counts["ok"] == len(ids)
    pids = {o.id: o.info["pid"] for o in summ.outcomes}
    for group in GroupedTask(tmp_path).order(sorted(ids), False):
        assert len({pids[i] for i in group}) == 1
    monkeypatch.setattr(runner, "MAX_GROUP", 3)
    groups = runner._grouped(GroupedTask(tmp_path), sorted(ids), False)
    assert max(map(len, groups)) == 3 and sorted(i for g in groups for i in g) == sorted(ids)


def test_dask_runs_a_group_as_one_task(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    import threading

    class ThreadGrouped(GroupedTask):
        def __call__(self, id):
            out = FileTask.__call__(self, id)
            out.info["thread"] = threading.get_ident()
            return out

    ids = [f"{i:03d}" for i in range(0, 40, 2)] + ["001", "005", "009", "011"]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        summ = run_tasks(ThreadGrouped(tmp_path), ids, scheduler=cluster.scheduler_address,
                         progress=False)
    assert summ.counts["ok"] == len(ids)
    threads = {o.id: o.info["thread"] for o in summ.outcomes}
    for group in ThreadGrouped(tmp_path).order(sorted(ids), False):
        assert len({threads[i] for i in group}) == 1   # one task: one worker thread


_WARMED: list = []   # (pid) of each warm-up in this process


class WarmTask(FileTask):
    """Records its warm-ups; each id reports how many warm-ups its process had before it."""

    def __init__(self, out, fail: bool = False):
        super().__init__(out)
        self.fail = fail

    def warm_up(self):
        import os
        _WARMED.append(os.getpid())
        if self.fail:
            raise RuntimeError("no model here")

    def __call__(self, id):
        import os
        out = FileTask.__call__(self, id)
        out.info.update(pid=os.getpid(), warmed=_WARMED.count(os.getpid()))
        return out


def test_each_worker_warms_up_once_before_its_first_id(tmp_path):
    _WARMED.clear()
    ids = [i for i in IDS if not i.endswith(("3", "7"))]
    serial = run_tasks(WarmTask(tmp_path / "one"), ids, progress=False)
    assert _WARMED == [__import__("os").getpid()]   # once, before the first id, here
    assert {o.info["warmed"] for o in serial.outcomes} == {1}
    pool = run_tasks(WarmTask(tmp_path / "two"), ids, workers=2, progress=False)
    assert {o.info["warmed"] for o in pool.outcomes} == {1}   # in each worker, before its ids
    assert len({o.info["pid"] for o in pool.outcomes} - {__import__("os").getpid()}) >= 1
    assert len(_WARMED) == 1                                  # not again in this process


def test_a_failing_warm_up_is_left_to_the_ids(tmp_path):
    summ = run_tasks(WarmTask(tmp_path, fail=True), IDS, workers=2, progress=False)
    ref = run_tasks(FileTask(tmp_path / "ref"), IDS, progress=False)
    assert summ.counts == ref.counts   # the ids ran: the warm-up's error stopped nothing


# -- signals -------------------------------------------------------------------------------
class SlowGroupedTask(FileTask):
    """FileTask at 0.2 s an id, its ids in two groups (one per worker of a 2-worker pool)."""

    def order(self, ids, progress):
        return [ids[:len(ids) // 2], ids[len(ids) // 2:]]

    def __call__(self, id):
        import time
        time.sleep(0.2)
        return super().__call__(id)


_SLOW_RUN = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_runner import SlowGroupedTask
from hoprep.runner import run_tasks

if __name__ == "__main__":
    out = Path({out!r})
    try:
        run_tasks(SlowGroupedTask(out), [f"{{i:03d}}" for i in range(60)], workers=2,
                  state_dir=out / "state", progress=False)
    except KeyboardInterrupt as exc:
        sys.exit(128 + getattr(exc, "signum", 2))
"""


def test_ctrl_c_stops_the_pool_at_once_and_keeps_the_markers_of_finished_ids(tmp_path):
    """A Ctrl-C (SIGINT to the whole process group, as a terminal sends it) stops a pool run
    within a second or two, not after the groups in flight (6 s each here), and every id whose
    outputs were written has its completion marker: a resume does not redo it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    script = tmp_path / "run.py"
    script.write_text(_SLOW_RUN.format(tests=str(Path(__file__).parent), out=str(out)))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    # SIGINT at its default, as a terminal's job has it (a test run started in the background
    # of a script inherits it ignored, and the runner keeps an ignored SIGINT ignored)
    proc = subprocess.Popen([sys.executable, str(script)], env=env, start_new_session=True,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while len(list((out / "b").glob("*.npz"))) < 4 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert elapsed < 3.0, elapsed
    written = {p.stem for p in (out / "b").glob("*.npz")}
    marked = {p.stem for p in (out / "state").glob("*.json")}
    assert 4 <= len(written) < 50                          # the rest was cancelled
    assert written <= marked, sorted(written - marked)     # what finished is recorded


# -- a Dask cluster that loses its scheduler or its worker ---------------------------------
class SlowTask(FileTask):
    """FileTask at 0.2 s an id."""

    def __call__(self, id):
        import time
        time.sleep(0.2)
        return super().__call__(id)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _cluster():
    """A real scheduler and one worker (no nanny: killing it kills the worker), each its own
    process on 127.0.0.1; yields (address, scheduler process, worker process)."""
    import subprocess
    import sys

    distributed = pytest.importorskip("dask.distributed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                              "127.0.0.1", "--port", address.rsplit(":", 1)[1], "--no-dashboard"], **quiet)
    env = {**__import__("os").environ, "PYTHONPATH": f"{Path(__file__).parents[1]}:{Path(__file__).parent}"}
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                               "--nthreads", "1", "--no-nanny", "--no-dashboard"], env=env, **quiet)
    try:
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(1, timeout=60)
        yield address, sched, worker
    finally:
        for p in (worker, sched):
            p.kill()
            p.wait()


@pytest.mark.slow
@pytest.mark.parametrize("lost", ["scheduler", "worker"])
def test_dask_run_that_loses_its_cluster_stops_records_and_resumes_locally(lost, tmp_path):
    """Killed scheduler, or killed only worker: the run stops within seconds (not a 30 s
    reconnect), returns a summary of what finished, every id not run failed with one reason
    naming the scheduler or the worker; a local rerun completes and skips what finished."""
    import threading
    import time

    ids = [f"{i:03d}" for i in range(60)]
    out = tmp_path / "out"
    with _cluster() as (address, sched, worker):
        def kill_when_started():
            while len(list((out / "state").glob("*.json"))) < 3:
                time.sleep(0.05)
            (sched if lost == "scheduler" else worker).kill()

        threading.Thread(target=kill_when_started, daemon=True).start()
        t0 = time.monotonic()
        summ = run_tasks(SlowTask(out), ids, scheduler=address, state_dir=out / "state", progress=False)
        elapsed = time.monotonic() - t0
    assert elapsed < 15, elapsed
    assert summ.stopped is not None and summ.to_json()["stopped"] == summ.stopped
    assert (address if lost == "scheduler" else "lost worker tcp://127.0.0.1:") in summ.stopped
    done = [o for o in summ.outcomes if o.status != "failed"]
    not_run = [o for o in summ.by_status("failed") if o.error == summ.stopped]
    assert len(done) >= 3 and len(not_run) >= 20
    assert all(o.error == summ.stopped or o.id.endswith("7") for o in summ.by_status("failed"))
    again = run_tasks(FileTask(out), ids, state_dir=out / "state", progress=False)  # locally
    assert again.counts["skipped"] == len(done) and again.stopped is None
    assert again.counts == run_tasks(FileTask(tmp_path / "ref"), ids, progress=False).counts | {"skipped": len(done)}


def test_more_workers_than_cores_warns_once(tmp_path, caplog):
    """``--workers 8`` on a 2-core machine is not taken silently."""
    from hoprep.runner import usable_cores

    cores = usable_cores()
    with caplog.at_level("WARNING", logger="hoprep.runner"):
        run_tasks(FileTask(tmp_path / "many"), IDS[:4], workers=cores + 1, progress=False)
    warned = [r.getMessage() for r in caplog.records if "CPU core" in r.getMessage()]
    assert len(warned) == 1 and f"{cores + 1} workers asked for" in warned[0]
    caplog.clear()
    with caplog.at_level("WARNING", logger="hoprep.runner"):
        run_tasks(FileTask(tmp_path / "few"), IDS[:4], workers=min(2, cores), progress=False)
    assert not [r for r in caplog.records if "CPU core" in r.getMessage()]
