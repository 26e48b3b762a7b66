"""``build_sdf_samples``: run the per-pair task over a split, then write the run-level files.

Layout under ``out`` (docs/build-sdf-samples.md):

``sdf_hand/ID.npz``, ``sdf_obj/ID.npz``, ``norm/ID.npz``
    per pair (sdf_sampling.md section 5), in the pair's normalised frame;
``rgb/ID.jpg``
    DexYCB only: the 256x256 crop gSDF trains on;
``sdf_SPLIT.h5``
    the consolidated HDF5 store (:mod:`hoprep.store`), built from the npz files at the end;
``DATASET_SPLIT.json``
    COCO-style annotations (the readers' ``build_annotation`` plus ``sdf_scale``,
    ``sdf_offset`` and, for DexYCB, the crop cameras);
``splits/SPLIT.json``
    the sorted ids that have samples;
``run_summary_SPLIT.json``
    counts, rejections by reason, failures with their errors, per-stage timings;
``.hoprep_state/SPLIT/ID.json``
    completion markers (resume).

With ``shard=(k, n)`` the run-level files get a ``.shardKofN`` suffix; one more run without
a shard (it skips every finished pair) writes the files of the whole split.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from hoprep.datasets import open_dataset
from hoprep.io import atomic_path, write_json_atomic
from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions, output_paths
from hoprep.pipeline.object_cache import disk_usage
from hoprep.pipeline.task import PairTask
from hoprep.runner import RunSummary, read_marker, run_tasks
from hoprep.store import build_store

# The per-pair sign methods (``SignedDistance.method``) are counted in ``sign_methods``.
DISTANCE_METHOD = ("exact point-to-triangle distance (hoprep.geometry.sdf: fcpw BVH picks the "
                   "triangle, float64 on it); sign: angle-weighted pseudo-normal for closed "
                   "oriented meshes (winding number near self-intersections), generalised "
                   "winding number otherwise; every point kept")


def build_sdf_samples(dataset: str, root: str | Path, split: str, out: str | Path, *,
                      workers: int = 1, shard: tuple[int, int] | None = None,
                      scheduler: str | None = None, seed: int = 0, strict: bool = False,
                      num_samples: int = 20000, mano_root: str | Path | None = None,
                      images: bool = True, sampling: SamplingOptions | None = None,
                      checks: CheckOptions | None = None, dataset_options: dict[str, Any] | None = None,
                      progress: bool = True) -> dict[str, Any]:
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
        Points per mesh (20,000); ignored when ``sampling`` is given.
    mano_root : path or None
        MANO directory; None uses the stand-in.
    images : bool
        Write the DexYCB crops ``rgb/ID.jpg``.

    Returns
    -------
    dict
        The run summary (also written to ``run_summary_SPLIT.json``).
    """
    sampling = sampling or SamplingOptions(num_samples=int(num_samples))
    opts = BuildOptions(dataset=dataset, root=str(root), split=split, out=str(out), seed=int(seed),
                        strict=bool(strict), mano_root=None if mano_root is None else str(mano_root),
                        images=images, sampling=sampling, checks=checks or CheckOptions(),
                        dataset_options=tuple(sorted((dataset_options or {}).items())))
    paths = output_paths(out, split, dataset)
    ds = open_dataset(dataset, root, split, **opts.adapter_options())
    ids = ds.ids()
    summary = run_tasks(PairTask(opts), ids, workers=workers, shard=shard, scheduler=scheduler,
                        state_dir=paths["state"], fingerprint=opts.fingerprint(), progress=progress,
                        desc=f"sdf {dataset} {split}", keep_info=False)
    if shard is not None:
        suffix = f".shard{shard[0]}of{shard[1]}"
        paths = {k: (p.with_name(p.stem + suffix + p.suffix) if k in ("store", "annotations", "ids", "summary")
                     else p) for k, p in paths.items()}
    return _write_run_files(opts, summary, paths, dict(ds.failures))


def _write_run_files(opts: BuildOptions, summary: RunSummary, paths: dict[str, Path],
                     listing_failures: dict[str, str]) -> dict[str, Any]:
    """Store, annotations, id list and summary, from the outcomes (deterministic: sorted ids)."""
    ok_ids = [o.id for o in summary.by_status("ok")]
    sign_methods = _write_annotations(paths["annotations"], paths["state"], ok_ids)
    metadata = {**opts.metadata(), "distance_method": DISTANCE_METHOD,
                "sign_methods": sign_methods, "num_pairs": len(ok_ids)}
    if ok_ids:
        build_store(opts.out, ok_ids, paths["store"], metadata)
    write_json_atomic(paths["ids"], ok_ids)
    result = {"tool": "hoprep build-sdf-samples", **summary.to_json(),
              "listing_failures": dict(sorted(listing_failures.items())),
              "metadata": metadata,
              "options": dataclasses.asdict(opts),
              "outputs": {k: str(p) for k, p in paths.items() if k != "state"},
              "store_written": bool(ok_ids), "object_cache": disk_usage(opts.out)}
    write_json_atomic(paths["summary"], result, indent=1)
    return result


def _write_annotations(path: Path, state_dir: Path, ids: list[str]) -> dict[str, dict[str, int]]:
    """Stream the COCO file from the completion markers, one pair at a time.

    Holding every annotation of a 100k-pair split as Python lists would take gigabytes, so
    each is read from its marker, written, and dropped. Returns how many pairs used each
    sign method, per mesh.
    """
    counts: dict[str, dict[str, int]] = {"hand": {}, "obj": {}}
    images = []
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write('{"annotations": [')
        for k, sid in enumerate(ids):
            info = read_marker(state_dir, sid).info
            f.write(("" if k == 0 else ", ") + json.dumps(info["annotation"]))
            images.append(info["image"])
            for mesh, method in info["sign_methods"].items():
                counts[mesh][method] = counts[mesh].get(method, 0) + 1
        f.write('], "images": ' + json.dumps(images) + "}")
    return counts
