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
    gSDF's LMDB stores (:mod:`hoprep.lmdb_store`), built from the finished pairs at the end;
``hoprep/DATASET_STAGE/``
    our extras: ``sdf_SPLIT.h5`` (the HDF5 store, :mod:`hoprep.store`), ``ids.json`` (the
    sorted ids with samples), ``run_summary.json`` (counts, rejections with their numbers,
    failures, per-stage timings), ``state/ID.json`` (completion markers, resume) and, for
    DexYCB, the crops ``rgb/ID.jpg``.

With ``shard=(k, n)`` the store, annotations, id list and summary get a ``.shardKofN``
suffix and no split file or LMDB is written; one more run without a shard (it skips every
finished pair) writes the files of the whole split.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from hoprep import crop, lmdb_store
from hoprep.datasets import open_dataset
from hoprep.errors import HoprepError, OutputError
from hoprep.geometry.repair import RepairOptions
from hoprep.io import atomic_path, json_text, remove_stale_temps, write_json_atomic
from hoprep.layout import link_dataset, split_ids, write_split_file
from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions, output_paths
from hoprep.pipeline.object_cache import disk_usage
from hoprep.pipeline.task import PairTask
from hoprep.runner import RunSummary, finish_run, read_marker, run_tasks
from hoprep.store import SampleStore, build_store, pair_paths, stored_metadata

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
                      images: bool = True, lmdb: bool = True, sampling: SamplingOptions | None = None,
                      checks: CheckOptions | None = None, dataset_options: dict[str, Any] | None = None,
                      progress: bool = True, object_repair: RepairOptions | str | None = None
                      ) -> dict[str, Any]:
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
        Write gSDF's LMDB stores at the end (ObMan: every split; DexYCB: train only).
    object_repair : RepairOptions, "none", "orient", "solid" or None
        What to do with an object model the double-sided test rejects (docs/build-sdf-samples.md,
        *Object repair*); None or ``"none"`` rejects its pairs, as the reference does.

    Returns
    -------
    dict
        The run summary (also written to ``hoprep/DATASET_STAGE/run_summary.json``).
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
    _remove_stale(opts, paths)
    summary = run_tasks(PairTask(opts), ids, workers=workers, shard=shard, scheduler=scheduler,
                        state_dir=paths["state"], fingerprint=opts.fingerprint(), progress=progress,
                        desc=f"sdf {dataset} {split}", keep_info=False)
    if shard is not None:
        suffix = f".shard{shard[0]}of{shard[1]}"
        paths = {k: (p.with_name(p.stem + suffix + p.suffix) if k in ("store", "annotations", "ids", "summary")
                     else p) for k, p in paths.items()}
    return _write_run_files(opts, summary, paths, dict(ds.failures), whole=shard is None)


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
                     listing_failures: dict[str, str], whole: bool = True) -> dict[str, Any]:
    """Annotations, store, id list, split file, LMDB and summary, from the outcomes (sorted ids).

    On a resume with nothing to do, run-level files that already hold exactly what this run
    would write are kept (:func:`_kept_outputs`): the npz files are not read again.
    """
    ok_ids = [o.id for o in summary.by_status("ok")]
    sign_methods: dict[str, dict[str, int]] = {}
    metadata = {**opts.metadata(), "distance_method": DISTANCE_METHOD, "num_pairs": len(ok_ids)}
    if opts.object_repair.repairs:
        metadata["object_repair"] = {**metadata["object_repair"],
                                     **_repair_counts(summary, paths["state"], ok_ids)}
    outputs = {k: str(p) for k, p in paths.items() if k not in ("state", "splits")}
    error, kept = None, None
    try:
        kept = _kept_outputs(opts, summary, paths, ok_ids, metadata, whole)
        if kept is not None:
            sign_methods, extra = kept
            outputs.update(extra)
        else:
            sign_methods, ann_ids = _write_annotations(paths["annotations"], paths["state"], ok_ids)
            metadata["sign_methods"] = sign_methods
            if ok_ids:
                build_store(paths["sdf_root"], ok_ids, paths["store"], metadata)
            else:  # a store of an earlier run must not stand next to this run's empty id list
                paths["store"].unlink(missing_ok=True)
            write_json_atomic(paths["ids"], ok_ids)
            if whole:
                outputs.update(_write_gsdf_files(opts, paths, ok_ids, ann_ids))
    except OutputError as exc:  # e.g. the disk filled: say so in the summary, then fail
        error = exc
    metadata["sign_methods"] = sign_methods
    result = {"tool": "hoprep build-sdf-samples", **summary.to_json(),
              "rejected_details": _rejection_details(opts, summary, paths["state"]),
              "listing_failures": dict(sorted(listing_failures.items())),
              "metadata": metadata,
              "options": dataclasses.asdict(opts),
              "fingerprint": opts.fingerprint(),
              "outputs": outputs,
              "store_written": bool(ok_ids) and error is None,
              "run_files_kept": kept is not None and error is None,
              "object_cache": disk_usage(opts.out)}
    finish_run(paths["summary"], result, error)
    return result


def _write_gsdf_files(opts: BuildOptions, paths: dict[str, Path], ok_ids: list[str],
                      ann_ids: list[int]) -> dict[str, str]:
    """gSDF's split file, the links to the dataset's images and the LMDB stores."""
    layout = opts.layout()
    split_file = write_split_file(layout, ann_ids)
    written = {"split_file": str(split_file)}
    links = link_dataset(layout, opts.root)
    if links:
        written["links"] = ", ".join(links)
    if opts.lmdb and layout.writes_lmdb and ok_ids:
        try:
            written.update(_write_lmdb(opts, paths, ok_ids))
        except HoprepError as exc:  # the other run files stand; the summary says why
            written["lmdb_error"] = str(exc)
    elif opts.lmdb and layout.writes_lmdb:  # as the store: an earlier run's must not stand here
        for name in ("rgb", "sdf_hand", "sdf_obj") + (() if layout.shared else ("segm",)):
            lmdb_store.remove_store(layout.lmdb(name))
    return written


def _write_lmdb(opts: BuildOptions, paths: dict[str, Path], ok_ids: list[str]) -> dict[str, str]:
    layout = opts.layout()
    pairs = {sid: pair_paths(paths["sdf_root"], sid) for sid in ok_ids}
    rows = opts.sampling.num_samples
    written = {}
    for name, is_hand, mesh in (("sdf_hand", True, "hand"), ("sdf_obj", False, "obj")):
        written[f"lmdb_{name}"] = str(lmdb_store.write_sdf_lmdb(
            layout.lmdb(name), layout.lmdb_name(name), {s: p[mesh] for s, p in pairs.items()},
            is_hand, rows))
    if layout.shared:  # gSDF crops the original image by the annotation's box
        written["lmdb_rgb"] = str(lmdb_store.write_array_lmdb(
            layout.lmdb("rgb"), layout.lmdb_name("rgb"), ok_ids,
            lambda sid: _original_crop(paths["state"], sid)))
        return written
    split_dir = Path(opts.root) / opts.split  # ObMan: the dataset's own 256 x 256 images
    for name, ext in (("rgb", ".jpg"), ("segm", ".png")):
        files = {s: split_dir / name / f"{s}{ext}" for s in ok_ids}
        if all(p.is_file() for p in files.values()):
            written[f"lmdb_{name}"] = str(lmdb_store.write_image_lmdb(
                layout.lmdb(name), layout.lmdb_name(name), files))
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


def _write_annotations(path: Path, state_dir: Path,
                       ids: list[str]) -> tuple[dict[str, dict[str, int]], list[int]]:
    """Stream the COCO file from the completion markers, one pair at a time.

    Holding every annotation of a 100k-pair split as Python lists would take gigabytes, so
    each is read from its marker, written, and dropped. Returns how many pairs used each
    sign method, per mesh, and the annotation ids.
    """
    counts: dict[str, dict[str, int]] = {"hand": {}, "obj": {}}
    images, ann_ids = [], []
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write('{"annotations": [')
        for k, info in enumerate(_marker_infos(state_dir, ids, counts, ann_ids)):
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
                  ann_ids: list[int]) -> Iterator[dict[str, Any]]:
    """The marker info of each id in turn; counts its sign methods and collects its annotation id."""
    for sid in ids:
        info = read_marker(state_dir, sid).info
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
