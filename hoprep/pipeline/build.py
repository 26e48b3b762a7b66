"""``build_sdf_samples``: run the per-pair task over a split, then write the run-level files.

The files go into gSDF's own dataset tree (:mod:`hoprep.layout`, docs/build-sdf-samples.md);
for ObMan's train split (DexYCB: ``train`` with setup s0, stage ``train_s0``):

``data/STAGE/{sdf_hand,sdf_obj,norm}/ID.npz`` (DexYCB: ``data/sdf_data/...``)
    per pair (docs/sample-format.md#sample-files), in the pair's normalised frame;
``DATASET_STAGE.json``
    COCO-style annotations (the readers' ``build_annotation`` plus ``sdf_scale``,
    ``sdf_offset`` and, for DexYCB, the crop cameras);
``splits/STAGE_TAG.json``
    gSDF's split file: the annotation ids of the pairs with samples (8-digit strings);
``data/STAGE/*.lmdb`` (DexYCB: ``data/*_SETUP.lmdb``)
    with ``lmdb=True`` only: gSDF's LMDB stores (:mod:`hoprep.lmdb_store`), built from the
    finished pairs at the end;
``hoprep/DATASET_STAGE/``
    our extras: ``sdf_SPLIT.h5`` (the HDF5 store, :mod:`hoprep.store`), ``ids.json`` (the
    sorted ids with samples), ``run_summary.json`` (counts, rejections with their numbers,
    failures, per-stage timings), ``state/ID.json`` (completion markers, resume),
    ``run.lock`` (while a run lives: :func:`lock_path`) and, for DexYCB, the crops ``rgb/ID.jpg``.

With ``shard=(k, n)`` the store, annotations, id list and summary get a ``.shardKofN``
suffix and no split file or LMDB is written; one more run without a shard (it skips every
finished pair) writes the files of the whole split.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import sys
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from hoprep import crop, lmdb_store
from hoprep.datasets import open_dataset
from hoprep.errors import HoprepError, InputError, OutputError
from hoprep.geometry import RepairOptions, announce_compilation
from hoprep.io import atomic_path, json_text, remove_stale_temps, shared_lock, write_json_atomic
from hoprep.layout import Layout, link_dataset, split_ids, write_split_file
from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions, output_paths
from hoprep.pipeline.object_cache import disk_usage
from hoprep.pipeline.task import PairTask
from hoprep.runner import RunSummary, finish_run, read_marker, rerun_ids, run_tasks, select_shard
from hoprep.store import (SampleStore, build_store, pair_paths, read_norm_file, read_sample_file,
                          stored_metadata)

log = logging.getLogger("hoprep.pipeline")

# The per-pair sign methods (``SignedDistance.method``) are counted in ``sign_methods``.
DISTANCE_METHOD = ("exact point-to-triangle distance (hoprep.geometry.sdf: the triangle picked "
                   "by fcpw's BVH in float32 for the hand, by hoprep's exact float64 tree for "
                   "object models reused across pairs; float64 on it); sign: angle-weighted "
                   "pseudo-normal for closed "
                   "oriented meshes (winding number near self-intersections), generalised "
                   "winding number otherwise; every point kept")


def build_sdf_samples(dataset: str, root: str | Path, split: str, out: str | Path, *,
                      workers: int = 1, shard: tuple[int, int] | None = None,
                      scheduler: str | None = None, seed: int = 0, strict: bool = False,
                      num_samples: int = SamplingOptions.num_samples, mano_root: str | Path | None = None,
                      images: bool = True, lmdb: bool = False, sampling: SamplingOptions | None = None,
                      checks: CheckOptions | None = None, dataset_options: dict[str, Any] | None = None,
                      progress: bool = True, space_check: bool = True,
                      object_repair: RepairOptions | str | None = None) -> dict[str, Any]:
    """Build the SDF training samples of one split of a dataset.

    Parameters
    ----------
    dataset, root, split : str, path, str
        Passed to :func:`hoprep.datasets.open_dataset` (``"obman"`` or ``"dexycb"``).
    out : path
        Output directory (module docstring).
    workers, shard, scheduler :
        See :func:`hoprep.runner.run_tasks`.
    seed : int
        Sampling seed; pair ``ID`` draws from ``rng_for(seed, "sdf/DATASET/ID/hand")`` (and
        ``/obj``), so results do not depend on workers, shards or order.
    strict : bool
        Mesh warnings (e.g. cleaned degenerate faces) fail the pair instead.
    num_samples : int
        Points per mesh (:class:`SamplingOptions`' default, 20,000); ignored when ``sampling``
        is given.
    mano_root : path or None
        MANO directory; None uses the stand-in.
    images : bool
        Write the DexYCB crops ``rgb/ID.jpg``.
    lmdb : bool
        Write gSDF's LMDB stores at the end (ObMan: every split; DexYCB: train only), for
        gSDF's ``use_lmdb: True`` configs; off by default (docs/build-sdf-samples.md, *LMDB stores*).
    space_check : bool
        Refuse a run whose free space is below 1.1 x the estimated space it needs
        (:func:`estimate_bytes`); False only prints the numbers.
    object_repair : RepairOptions, "none", "orient", "solid" or None
        What to do with an object model the double-sided test rejects (docs/build-sdf-samples.md,
        *Object repair*); None or ``"none"`` rejects its pairs, as the reference does.

    Returns
    -------
    dict
        The run summary (also written to ``hoprep/DATASET_STAGE/run_summary.json``).

    Raises
    ------
    InputError
        The split lists no usable id (naming the meta directory or split file); nothing is touched.
    LockRefused
        Another live run with other options writes this (dataset, split, setup) under ``out``.
    OutputError
        Not enough free space (both numbers), or an output could not be written.

    A run in which no pair succeeded writes only its summary, whose ``nothing_built`` says
    so; the earlier run files are left as they were.

    A run never removes or rewrites a file it did not produce under its own fingerprint, two
    runs into one ``out`` cannot interleave (the lock; shards of one run share it), and every
    listed input that is not used is named (docs/build-sdf-samples.md, *Runs sharing an OUT*).
    """
    sampling = sampling or SamplingOptions(num_samples=int(num_samples))
    opts = BuildOptions(dataset=dataset, root=str(root), split=split, out=str(out), seed=int(seed),
                        strict=bool(strict), mano_root=None if mano_root is None else str(mano_root),
                        images=images, lmdb=bool(lmdb), sampling=sampling, checks=checks or CheckOptions(),
                        dataset_options=tuple(sorted((dataset_options or {}).items())),
                        object_repair=object_repair if isinstance(object_repair, RepairOptions)
                        else RepairOptions(object_repair or "none"))
    paths = output_paths(out, split, dataset, dict(opts.dataset_options))
    ds = open_dataset(dataset, root, split, **opts.adapter_options())
    ids = ds.ids()
    _check_listing(ds, ids)
    disk = _space_check(opts, paths, select_shard(ids, shard), shard is None, space_check, progress)
    with shared_lock(lock_path(opts.layout()), opts.fingerprint(), "build-sdf-samples run"):
        _remove_stale(opts, paths)
        announce_compilation()  # a new installation's first pair compiles the kernels
        summary = run_tasks(PairTask(opts), ids, workers=workers, shard=shard, scheduler=scheduler,
                            state_dir=paths["state"], fingerprint=opts.fingerprint(), progress=progress,
                            desc=f"sdf {dataset} {split}", keep_info=False)
        if shard is not None:
            suffix = f".shard{shard[0]}of{shard[1]}"
            paths = {k: (p.with_name(p.stem + suffix + p.suffix) if k in ("store", "annotations", "ids", "summary")
                         else p) for k, p in paths.items()}
        return _write_run_files(opts, summary, paths, dict(ds.failures), whole=shard is None, disk=disk)


def lock_path(layout: Layout) -> Path:
    """The lock file of a (dataset, split, setup) under ``OUT``: ``hoprep/DATASET_STAGE/run.lock``.

    Held for the whole run (:func:`hoprep.io.shared_lock`, keyed on the options' fingerprint):
    the shards of one run share it; a run with other options is refused while one lives.
    """
    return layout.extras / "run.lock"


def _check_listing(ds, ids: list[str]) -> None:
    """Stop before anything is touched when the split lists no usable id.

    An empty ``meta/`` (or split file), or one whose every entry is refused, is an error
    naming the listing: a run over it would otherwise replace a finished run's files with
    empty ones.
    """
    if ids:
        return
    source = ds._listing_source()
    if ds.failures:
        first, why = next(iter(sorted(ds.failures.items())))
        raise InputError(source, f"none of the {len(ds.failures)} listed ids can be used "
                                 f"(e.g. {first}: {why})")
    left_out = f" ({sum(ds.skipped.values())} left out by the selection rules: {ds.skipped})" if ds.skipped else ""
    raise InputError(source, f"lists no {ds.name} {ds.split} pair{left_out}; nothing to build")


#: Bytes per sample point in one mesh's npz file, a bound from measurement: the float32
#: members (``pos``/``neg`` 4, ``*_other`` 1) are stored, 20 B exactly; the two int32 label
#: arrays (4 + 4, 32 B raw) are deflated (:data:`hoprep.store.SAMPLE_LEVELS`) to at most
#: 1.44 B per point with the npy headers (bench/bench_npz.py on the synthetic benchmark,
#: docs/benchmarks.md), bounded here by 2 B.
NPZ_BYTES_PER_POINT = 22
#: Bytes per sample point and mesh in the HDF5 store (shuffle + gzip), a bound from
#: measurement: the datasets of an 11-pair store of the synthetic benchmark hold 17.7 B.
HDF5_BYTES_PER_POINT = 20
#: Per pair in the HDF5 store: the space of the chunks rewritten as the pairs are appended
#: (13.5 kB per pair measured at 20,000 points, 17 kB at 1,000, the store's fixed part included).
HDF5_PAIR_OVERHEAD = 16 << 10
#: Bytes per sample point in one of gSDF's SDF LMDB stores: 6 float32 (``lmdb_store.SDF_DIM``).
LMDB_BYTES_PER_POINT = lmdb_store.SDF_DIM * 4
#: One 256 x 256 BGR image, as the rgb / segm LMDB stores hold it (and a bound on a JPEG crop).
IMAGE_BYTES = 256 * 256 * 3
#: Per pair: the norm file (one 4 KiB block), the completion marker (7.4 kB, two blocks),
#: the annotation (5.3 kB) and the last partial block of each sample file (up to 2 x 4 KiB):
#: 21 kB on disk measured (:func:`output_bytes`, bench/bench_npz.py), bounded by 32 KiB.
PAIR_OVERHEAD_BYTES = 32 << 10
#: LMDB: per value, its overflow pages' header and rounding (one 4 KiB page) and its leaf
#: entry and ``meta_info.json`` line (128 B); per store, the meta pages and ``lock.mdb``.
#: HDF5: per store, its index, attributes and chunk tables.
LMDB_VALUE_OVERHEAD, LMDB_STORE_OVERHEAD, HDF5_STORE_OVERHEAD = (4 << 10) + 128, 16 << 10, 64 << 10
#: A run is refused when the free space is below the estimate times this factor.
SPACE_MARGIN = 1.1


def estimate_bytes(opts: BuildOptions, pairs: int, whole: bool = True) -> dict[str, int]:
    """The disk space ``pairs`` pairs take under the run's options, an upper bound.

    A formula whose per-point sizes are bounds taken from measurement (the constants above;
    docs/build-sdf-samples.md#disk-space). With ``S = num_samples``: per pair, ``npz`` = 2
    meshes x S x 22 B + 32 KiB (norm file, headers, marker, annotation), plus for DexYCB with
    images one 256 x 256 x 3 B bound of the crop; ``hdf5`` = (2 x S x 20 B + 16 KiB) per
    pair + 64 KiB; ``lmdb`` (only for a run of the whole split with ``lmdb=True``) = per pair
    2 x (S x 24 B + V) plus (256 x 256 x 3 B + V) per image store (ObMan: rgb and segm;
    DexYCB: rgb), V = 4 KiB + 128 B, + 16 KiB per store. Returns the three totals and their
    sum (``total``), in bytes.
    """
    s = opts.sampling.num_samples
    layout = opts.layout()
    npz = 2 * s * NPZ_BYTES_PER_POINT + PAIR_OVERHEAD_BYTES
    if opts.images and opts.dataset == "dexycb":
        npz += IMAGE_BYTES
    hdf5 = 2 * s * HDF5_BYTES_PER_POINT + HDF5_PAIR_OVERHEAD
    sizes = {"npz": npz * pairs, "hdf5": hdf5 * pairs + HDF5_STORE_OVERHEAD, "lmdb": 0}
    if whole and opts.lmdb and layout.writes_lmdb:
        images = 1 if layout.shared else 2
        per_pair = (2 * (s * LMDB_BYTES_PER_POINT + LMDB_VALUE_OVERHEAD)
                    + images * (IMAGE_BYTES + LMDB_VALUE_OVERHEAD))
        sizes["lmdb"] = per_pair * pairs + (2 + images) * LMDB_STORE_OVERHEAD
    sizes["total"] = sum(sizes.values())
    return sizes


#: The outputs :func:`output_bytes` measures, in the order it lists them.
OUTPUT_PARTS = ("npz", "norm", "hdf5", "lmdb", "annotations", "markers", "crops", "other")


def output_bytes(out: str | Path, split: str, dataset: str = "obman",
                 dataset_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """What each output of a finished build of ``split`` under ``out`` takes on disk.

    The pairs are those of the run's ``ids.json``. Parts (:data:`OUTPUT_PARTS`): ``npz`` the
    two sample files of each pair, ``norm`` its norm file, ``hdf5`` the HDF5 store, ``lmdb``
    the stage's LMDB stores (every file in their folders; none when not written),
    ``annotations`` the COCO file and the split file, ``markers`` the completion markers,
    ``crops`` DexYCB's ``rgb/ID.jpg``, ``other`` the run's other files in
    ``hoprep/DATASET_STAGE/`` (``ids.json``, ``run_summary.json``, ...). Links into the
    dataset and the object cache (shared by the runs of ``out``,
    :func:`hoprep.pipeline.object_cache.disk_usage`) are not counted.

    Returns
    -------
    dict
        ``pairs`` and, per part and for their ``total``: ``bytes`` (the files' sizes),
        ``disk_bytes`` (the blocks allocated to them), and both per pair, ``per_pair`` and
        ``disk_per_pair``.

    Raises
    ------
    InputError
        ``ids.json`` is missing or unreadable (no finished build of ``split`` under ``out``).
    """
    paths = output_paths(out, split, dataset, dataset_options)
    layout = Layout.of(out, dataset, split, dataset_options)
    try:
        ids = json.loads(paths["ids"].read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(paths["ids"], f"no finished build to measure: {exc}") from exc
    files: dict[str, list[Path]] = {part: [] for part in OUTPUT_PARTS}
    for sid in ids:
        pair = pair_paths(paths["sdf_root"], sid)
        files["npz"] += [pair["hand"], pair["obj"]]
        files["norm"].append(pair["norm"])
        files["markers"].append(paths["state"] / f"{sid}.json")
        files["crops"].append(paths["rgb"] / f"{sid}.jpg")
    files["hdf5"].append(paths["store"])
    stores = {layout.lmdb(name) for name in ("rgb", "segm", "sdf_hand", "sdf_obj")}
    files["lmdb"] = [f for store in sorted(stores) if store.is_dir() for f in sorted(store.iterdir())]
    files["annotations"] = [paths["annotations"], *paths["splits"].glob(f"{layout.stage}_*.json")]
    files["other"] = [f for f in sorted(layout.extras.iterdir()) if f != paths["store"]]
    result: dict[str, Any] = {"pairs": len(ids)}
    for part, found in files.items():
        stats = [p.stat() for p in found if p.is_file() and not p.is_symlink()]
        result[part] = _sizes(sum(st.st_size for st in stats), sum(st.st_blocks * 512 for st in stats), len(ids))
    result["total"] = _sizes(sum(result[p]["bytes"] for p in OUTPUT_PARTS),
                             sum(result[p]["disk_bytes"] for p in OUTPUT_PARTS), len(ids))
    return result


def _sizes(size: int, disk: int, pairs: int) -> dict[str, float]:
    return {"bytes": size, "disk_bytes": disk, "per_pair": size / max(pairs, 1),
            "disk_per_pair": disk / max(pairs, 1)}


def _space_check(opts: BuildOptions, paths: dict[str, Path], ids: list[str], whole: bool,
                 check: bool, progress: bool) -> dict[str, Any]:
    """Before the first pair: estimate the output (:func:`estimate_bytes`), print it with the
    free space, and refuse the run when the space it still needs does not fit.

    Needed: the per-pair files of the ids without a completion marker and, when there is
    any, the run's stores in full (they are written next to the old ones, then renamed). A
    run with every marker present needs nothing (it may keep its run files). ``check=False``
    prints and records the numbers but refuses nothing.
    """
    state = paths["state"]
    todo = sum(not (state / f"{i}.json").is_file() for i in ids)
    full = estimate_bytes(opts, len(ids), whole)
    needed = 0
    if todo:
        needed = estimate_bytes(opts, todo, whole)["npz"] + full["hdf5"] + full["lmdb"]
    where = Path(opts.out)
    while not where.exists() and where.parent != where:
        where = where.parent
    free = shutil.disk_usage(where).free
    disk = {"estimated_bytes": full, "needed_bytes": needed, "free_bytes": free,
            "pairs": len(ids), "pairs_to_compute": todo}
    if progress:
        print(f"{opts.dataset} {opts.split}: {len(ids)} pairs, estimated output {_human(full['total'])} "
              f"(npz {_human(full['npz'])}, HDF5 {_human(full['hdf5'])}, LMDB {_human(full['lmdb'])}); "
              f"{todo} to compute, needing {_human(needed)}; {_human(free)} free on {where}",
              file=sys.stderr)
    if check and free < SPACE_MARGIN * needed:
        raise OutputError(where, f"not enough free space: the run needs about {_human(needed)} "
                                 f"({needed} bytes, docs/build-sdf-samples.md#disk-space; refused "
                                 f"below {SPACE_MARGIN:g} x that) and {_human(free)} ({free} bytes) "
                                 "are free; free some space, write elsewhere, or pass --no-space-check")
    return disk


def _human(n: int) -> str:
    """``n`` bytes in kB, MB, GB or TB (powers of 1000), three significant digits."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n} B"


def _remove_stale(opts: BuildOptions, paths: dict[str, Path]) -> None:
    """At the start: drop the temporaries killed runs left next to the run-level files.

    Those of the annotations (``OUT``), the split files, the extras (store, id list, summary)
    and the LMDB stores; the runner does the markers' and the pairs' folders
    (:func:`hoprep.runner.prepare_outputs`). A running process's temporaries are kept.
    """
    for d in dict.fromkeys((paths["annotations"].parent, paths["splits"], paths["store"].parent)):
        remove_stale_temps(d)
    lmdb_store.remove_stale(opts.layout().lmdb("rgb").parent)


def _write_run_files(opts: BuildOptions, summary: RunSummary, paths: dict[str, Path],
                     listing_failures: dict[str, str], whole: bool = True,
                     disk: dict[str, Any] | None = None) -> dict[str, Any]:
    """Annotations, store, id list, split file, LMDB and summary, from the outcomes (sorted ids).

    On a resume with nothing to do, run-level files that already hold exactly what this run
    would write are kept (:func:`_kept_outputs`): the npz files are not read again. Else the
    sample files of the skipped pairs are read back first, and a pair whose files do not
    read back is computed again (:func:`_redo_unreadable`). A run in which no pair
    succeeded leaves the run-level files as they were (:func:`_nothing_built`).
    """
    error, kept, ok_ids = None, None, [o.id for o in summary.by_status("ok")]
    if not ok_ids:
        return _nothing_built(opts, summary, paths, listing_failures, disk)
    metadata = {**opts.metadata(), "distance_method": DISTANCE_METHOD}
    if opts.object_repair.repairs:
        metadata["object_repair"] = {**metadata["object_repair"],
                                     **_repair_counts(summary, paths["state"], ok_ids)}
    outputs = {k: str(p) for k, p in paths.items() if k not in ("state", "splits")}
    sign_methods: dict[str, dict[str, int]] = {}
    try:
        kept = _kept_outputs(opts, summary, paths, ok_ids, {**metadata, "num_pairs": len(ok_ids)}, whole)
        if kept is None:
            summary = _redo_unreadable(opts, summary, paths)
        ok_ids = [o.id for o in summary.by_status("ok")]
        metadata["num_pairs"] = len(ok_ids)
        if kept is not None:
            sign_methods, extra = kept
            outputs.update(extra)
        elif ok_ids:
            sign_methods, ann_ids = _write_annotations(paths["annotations"], paths["state"], ok_ids,
                                                       opts.fingerprint())
            metadata["sign_methods"] = sign_methods
            build_store(paths["sdf_root"], ok_ids, paths["store"], metadata)
            write_json_atomic(paths["ids"], ok_ids)
            if whole:
                outputs.update(_write_gsdf_files(opts, paths, ok_ids, ann_ids))
    except OutputError as exc:  # e.g. the disk filled: say so in the summary, then fail
        error = exc
    if not ok_ids:  # every pair that was done turned out unreadable and failed again
        return _nothing_built(opts, summary, paths, listing_failures, disk)
    metadata["sign_methods"] = sign_methods
    result = {**_summary_head(opts, summary, paths, listing_failures, disk),
              "metadata": metadata,
              "options": dataclasses.asdict(opts),
              "fingerprint": opts.fingerprint(),
              "outputs": outputs,
              "store_written": error is None,
              "run_files_kept": kept is not None and error is None,
              "object_cache": disk_usage(opts.out)}
    finish_run(paths["summary"], result, error)
    return result


def _summary_head(opts: BuildOptions, summary: RunSummary, paths: dict[str, Path],
                  listing_failures: dict[str, str], disk: dict[str, Any] | None) -> dict[str, Any]:
    """The summary's counts, per-id outcomes, listing failures and disk estimate."""
    return {"tool": "hoprep build-sdf-samples", **summary.to_json(),
            "rejected_details": _rejection_details(opts, summary, paths["state"]),
            "listing_failures": dict(sorted(listing_failures.items())),
            **({"disk": disk} if disk is not None else {})}


def _nothing_built(opts: BuildOptions, summary: RunSummary, paths: dict[str, Path],
                   listing_failures: dict[str, str], disk: dict[str, Any] | None) -> dict[str, Any]:
    """A run in which no pair succeeded: write its summary and leave every other run file as
    it was (an earlier run's store, annotations, split file and LMDB stores are that run's
    files: an empty result must not replace them). The summary's ``nothing_built`` says so
    (the command prints it and exits 1); a shard with no id at all has none."""
    result = {**_summary_head(opts, summary, paths, listing_failures, disk),
              "metadata": {**opts.metadata(), "distance_method": DISTANCE_METHOD, "num_pairs": 0},
              "options": dataclasses.asdict(opts), "fingerprint": opts.fingerprint(),
              "outputs": {"summary": str(paths["summary"])}, "store_written": False,
              "run_files_kept": True, "object_cache": disk_usage(opts.out)}
    c = summary.counts
    if c["total"]:
        first = next(iter(summary.by_status("failed") or summary.by_status("rejected")))
        why = first.error if first.status == "failed" else f"rejected: {first.reason}"
        result["nothing_built"] = (f"no pair succeeded ({c['failed']} failed, {c['rejected']} "
                                   f"rejected; e.g. {first.id}: {why}); the store, annotations, "
                                   "id list, split file and LMDB stores of an earlier run are left "
                                   "as they were")
    try:
        write_json_atomic(paths["summary"], result, indent=1)
    except OutputError as exc:
        if "nothing_built" not in result:
            raise
        raise HoprepError(f"{result['nothing_built']}; the run summary could not be written "
                          f"either ({exc.problem})") from exc
    return result


def _redo_unreadable(opts: BuildOptions, summary: RunSummary, paths: dict[str, Path]) -> RunSummary:
    """Read back the sample files of the pairs this run skipped; compute again those that fail.

    A skipped pair's files were checked only by their sizes; a flipped bit would stop the
    store build. Each unreadable file is named in a warning and its pair is not done: it is
    computed again here, in this process, and its marker replaced. Returns the summary with
    the new outcomes.
    """
    bad = {}
    for o in summary.by_status("ok"):
        if o.skipped:
            problem = _unreadable(paths["sdf_root"], o.id)
            if problem is not None:
                bad[o.id] = problem
    if not bad:
        return summary
    for sid, problem in bad.items():
        log.warning("%s; pair %s is computed again", problem, sid)
    redone = {o.id: o for o in rerun_ids(PairTask(opts), sorted(bad), paths["state"], opts.fingerprint())}
    for o in redone.values():
        o.info = {k: v for k, v in o.info.items() if k == "traceback"}
    outcomes = [redone.get(o.id, o) for o in summary.outcomes]
    return RunSummary.from_outcomes(outcomes, wall_s=summary.wall_s, workers=summary.workers,
                                    shard=summary.shard, scheduler=summary.scheduler)


def _unreadable(sdf_root: Path, sid: str) -> str | None:
    """Why one of the pair's three files does not read back (the error, naming the file), or None."""
    files = pair_paths(sdf_root, sid)
    try:
        read_sample_file(files["hand"])
        read_sample_file(files["obj"])
        read_norm_file(files["norm"])
    except InputError as exc:
        return str(exc)
    return None


def _write_gsdf_files(opts: BuildOptions, paths: dict[str, Path], ok_ids: list[str],
                      ann_ids: list[int]) -> dict[str, str]:
    """gSDF's split file, the links to the dataset's images and the LMDB stores."""
    layout = opts.layout()
    split_file = write_split_file(layout, ann_ids)
    written = {"split_file": str(split_file)}
    links = link_dataset(layout, opts.root)
    if links:
        written["links"] = ", ".join(links)
    if opts.lmdb and layout.writes_lmdb:
        staged: list[tuple[Path, Path]] = []
        try:
            stores = _write_lmdb(opts, paths, ok_ids, staged)
            lmdb_store.swap_in_all(staged)  # all of them or none: never a mix of two runs
            written.update(stores)
        except HoprepError as exc:  # the other run files stand; the summary says why
            written["lmdb_error"] = str(exc)
        finally:
            lmdb_store.discard(staged)
    return written


def _write_lmdb(opts: BuildOptions, paths: dict[str, Path], ok_ids: list[str],
                staged: list[tuple[Path, Path]]) -> dict[str, str]:
    """Build the stage's LMDB stores into their temporary folders (``staged``, not in place)."""
    layout = opts.layout()
    pairs = {sid: pair_paths(paths["sdf_root"], sid) for sid in ok_ids}
    rows = opts.sampling.num_samples
    written = {}
    for name, is_hand, mesh in (("sdf_hand", True, "hand"), ("sdf_obj", False, "obj")):
        written[f"lmdb_{name}"] = str(lmdb_store.write_sdf_lmdb(
            layout.lmdb(name), layout.lmdb_name(name), {s: p[mesh] for s, p in pairs.items()},
            is_hand, rows, staged))
    if layout.shared:  # gSDF crops the original image by the annotation's box
        written["lmdb_rgb"] = str(lmdb_store.write_array_lmdb(
            layout.lmdb("rgb"), layout.lmdb_name("rgb"), ok_ids,
            lambda sid: _original_crop(paths["state"], sid), staged))
        return written
    split_dir = Path(opts.root) / opts.split  # ObMan: the dataset's own 256 x 256 images
    for name, ext in (("rgb", ".jpg"), ("segm", ".png")):
        files = {s: split_dir / name / f"{s}{ext}" for s in ok_ids}
        if all(p.is_file() for p in files.values()):
            written[f"lmdb_{name}"] = str(lmdb_store.write_image_lmdb(
                layout.lmdb(name), layout.lmdb_name(name), files, staged))
    return written


def _original_crop(state_dir: Path, id: str):
    """The 256 x 256 crop of a pair's original image (BGR uint8), from its marker's box."""
    info = read_marker(state_dir, id).info
    if not info.get("image_path"):
        raise HoprepError(f"{id}: no image recorded for the rgb LMDB store")
    return crop.crop_image(lmdb_store.read_image(Path(info["image_path"])),
                           np.asarray(info["annotation"]["bbox"], float))


def _rejection_details(opts: BuildOptions, summary: RunSummary, state_dir: Path) -> dict[str, Any]:
    """Per rejected pair: the reason, its message and the check's numbers and thresholds."""
    thresholds = {"max_wrong_observation_ratio": opts.checks.max_wrong_observation_ratio,
                  "max_bad_triangle_ratio": opts.checks.max_bad_triangle_ratio}
    details = {}
    for o in summary.by_status("rejected"):
        info = o.info or _marker_info(state_dir, o.id)
        entry: dict[str, Any] = {"reason": o.reason, "message": info.get("message")}
        checks = info.get("checks") or {}
        numbers = {mesh: {k: checks[f"double_sided_{mesh}"].get(k)
                          for k in ("back_pixel_ratio", "back_face_ratio", "passed")}
                   for mesh in ("hand", "obj") if isinstance(checks.get(f"double_sided_{mesh}"), dict)}
        if numbers:
            entry["double_sided"] = numbers
            entry["thresholds"] = thresholds
        details[o.id] = entry
    return details


def _repair_counts(summary: RunSummary, state_dir: Path, ok_ids: list[str]) -> dict[str, Any]:
    """Pairs per repair method, the repairs that failed, and each repaired pair's record."""
    from hoprep.pipeline.checking import REPAIR_FAILED

    records = {}
    for sid in ok_ids:
        record = _marker_info(state_dir, sid).get("object_repair")
        if record is not None:
            records[sid] = record
    pairs: dict[str, int] = {}
    for record in records.values():
        pairs[record["method"]] = pairs.get(record["method"], 0) + 1
    return {"pairs": dict(sorted(pairs.items())),
            "failed": int(summary.rejections.get(REPAIR_FAILED, 0)), "records": records}


def _marker_info(state_dir: Path, id: str) -> dict[str, Any]:
    try:
        return read_marker(state_dir, id).info
    except HoprepError:
        return {}


def _write_annotations(path: Path, state_dir: Path, ids: list[str],
                       fingerprint: str | None = None) -> tuple[dict[str, dict[str, int]], list[int]]:
    """Stream the COCO file from the completion markers, one pair at a time.

    Holding every annotation of a 100k-pair split as Python lists would take gigabytes, so
    each is read from its marker, written, and dropped. Returns how many pairs used each
    sign method, per mesh, and the annotation ids.
    """
    counts: dict[str, dict[str, int]] = {"hand": {}, "obj": {}}
    images, ann_ids = [], []
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write('{"annotations": [')
        for k, info in enumerate(_marker_infos(state_dir, ids, counts, ann_ids, fingerprint)):
            f.write(("" if k == 0 else ", ") + json.dumps(info["annotation"]))
            images.append(info["image"])
        f.write('], "images": ' + json.dumps(images) + "}")
    return counts, ann_ids


def _marker_annotations(state_dir: Path, ids: list[str]) -> tuple[dict[str, dict[str, int]], list[int]]:
    """What :func:`_write_annotations` returns, without writing the file."""
    counts: dict[str, dict[str, int]] = {"hand": {}, "obj": {}}
    ann_ids: list[int] = []
    for _ in _marker_infos(state_dir, ids, counts, ann_ids):
        pass
    return counts, ann_ids


def _marker_infos(state_dir: Path, ids: list[str], counts: dict[str, dict[str, int]],
                  ann_ids: list[int], fingerprint: str | None = None) -> Iterator[dict[str, Any]]:
    """The marker info of each id in turn; counts its sign methods and collects its annotation id.

    With ``fingerprint``, a marker of another one stops the run (:func:`read_marker`).
    """
    for sid in ids:
        info = read_marker(state_dir, sid, fingerprint).info
        ann_ids.append(int(info["annotation"]["id"]))
        for mesh, method in info["sign_methods"].items():
            counts[mesh][method] = counts[mesh].get(method, 0) + 1
        yield info


def _kept_outputs(opts: BuildOptions, summary: RunSummary, paths: dict[str, Path], ok_ids: list[str],
                  metadata: dict[str, Any], whole: bool) -> tuple[dict, dict[str, str]] | None:
    """The sign-method counts and gSDF outputs of the previous run when its files can stay, else None.

    Only when every pair was skipped (a resume with nothing to do): the run-level files then
    depend only on the completion markers, which the previous run read too. They stay when its
    summary records the same options, fingerprint and metadata and no output error, and the
    files on disk hold exactly this run's ids: ``ids.json``, the HDF5 store's ids and metadata,
    the annotation ids and, for a whole split, the split file and the LMDB stores' keys.
    """
    if not ok_ids or not all(o.skipped for o in summary.outcomes):
        return None
    try:
        prev = json.loads(paths["summary"].read_text(encoding="utf-8"))
        sign_methods, ann_ids = _marker_annotations(paths["state"], ok_ids)
        want = _as_json({**metadata, "sign_methods": sign_methods})
        if (prev.get("fingerprint") != opts.fingerprint() or "output_error" in prev
                or prev.get("options") != _as_json(dataclasses.asdict(opts))
                or prev.get("metadata") != want or not prev.get("store_written")
                or _read_json(paths["ids"]) != ok_ids
                or [a["id"] for a in _read_json(paths["annotations"])["annotations"]] != ann_ids):
            return None
        with SampleStore(paths["store"]) as store:
            if store.ids != ok_ids or _as_json(store.metadata) != _as_json(stored_metadata(want)):
                return None
        extra = {k: v for k, v in prev["outputs"].items() if k not in paths}
        if whole and not _gsdf_files_hold(opts, extra, ok_ids, ann_ids):
            return None
    except (OSError, ValueError, TypeError, KeyError, HoprepError):
        return None  # anything missing or unreadable: write the files again
    if whole:
        link_dataset(opts.layout(), opts.root)
    return sign_methods, extra


def _gsdf_files_hold(opts: BuildOptions, recorded: dict[str, str], ok_ids: list[str],
                     ann_ids: list[int]) -> bool:
    """Whether the split file and the LMDB stores ``recorded`` by the previous run are this run's."""
    layout = opts.layout()
    split_file = layout.split_file(len(ann_ids))
    if recorded.get("split_file") != str(split_file) or _read_json(split_file) != split_ids(ann_ids):
        return False
    stores = {k: Path(v) for k, v in recorded.items() if k.startswith("lmdb_") and k != "lmdb_error"}
    if opts.lmdb and layout.writes_lmdb:
        if "lmdb_error" in recorded or {"lmdb_sdf_hand", "lmdb_sdf_obj"} - set(stores):
            return False
    elif stores:
        return False
    for path in stores.values():
        meta = _read_json(path / "meta_info.json")
        if not (path / "data.mdb").is_file() or ("keys" in meta and meta["keys"] != sorted(ok_ids)):
            return False
    return True


def _as_json(obj: Any) -> Any:
    """``obj`` as it reads back from a JSON file (tuples become lists, numpy values plain)."""
    return json.loads(json_text(obj))


def _read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text(encoding="utf-8"))
