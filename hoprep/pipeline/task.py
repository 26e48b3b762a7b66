"""One pair, start to end: the picklable task that :func:`hoprep.runner.run_tasks` runs.

read the record -> check and clean the meshes -> normalise -> sample -> distances and labels
-> write ``sdf_hand/ID.npz``, ``sdf_obj/ID.npz``, ``norm/ID.npz`` under the layout's
``sdf_root`` (and the crop ``rgb/ID.jpg`` in the run's extras for DexYCB). Every file is
written atomically; the runner writes the completion marker after. DexYCB's per-pair folders
are shared across splits and setups (gSDF's layout): a file already holding the same samples
is left untouched, and one another run recorded with other samples is never overwritten
(:func:`hoprep.layout.claim_shared`).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm.auto import tqdm

from hoprep import crop
from hoprep.datasets import SampleSkipped, open_dataset
from hoprep.datasets.base import Dataset
from hoprep.datasets.export import build_annotation, build_image
from hoprep.datasets.record import Record
from hoprep.errors import HoprepError, InputError
from hoprep.geometry import staged_double_sided_test
from hoprep.io import write_bytes_atomic
from hoprep.layout import claim_shared
from hoprep.pipeline import checking, stages
from hoprep.pipeline.config import BuildOptions, output_paths
from hoprep.pipeline.object_cache import ObjectCache, cache_dir
from hoprep.runner import Outcome, input_stats, stage
from hoprep.seeding import rng_for
from hoprep.store import (SAMPLE_KEYS, check_samples, pair_paths, read_norm_file, read_sample_file, write_norm_file,
                          write_sample_file)

# The dataset adapter of each worker process, opened on first use (adapters cache metas,
# calibrations and object meshes, so one per process is both faster and bounded).
_DATASETS: dict[tuple, Any] = {}
# The per-object cache front of each worker process (hoprep.pipeline.object_cache).
_OBJECTS: dict[tuple, ObjectCache] = {}
# The options of the tasks this process has warmed up (PairTask.warm_up).
_WARM: set = set()


class PairTask:
    """Build the SDF samples of one pair; picklable (holds only the options).

    ``per_object=False`` runs the per-pair path, the reference of the per-object one (every
    pair cleans, tests and indexes its object, and ray-casts its hand at full resolution):
    the same points, signs, labels and decisions; its object distances are fcpw's float32
    pick, the per-object path's the exact float64 minimum, within 1e-7
    (tests/test_pipeline_object_cache.py compares both).
    """

    def __init__(self, opts: BuildOptions, per_object: bool = True):
        self.opts = opts
        self.per_object = per_object

    def warm_up(self) -> None:
        """What every worker loads before its first pair (:mod:`hoprep.runner` calls it once
        per worker): the geometry's compiled kernels, the mesh-check libraries, the dataset
        adapter and the right hand's part labels, so that a worker's first pair is timed as a
        pair (its start-up went into that pair's ``read`` and ``distance``). Cheap when
        repeated (a Dask worker calls it before each group)."""
        if self.opts in _WARM:
            return
        from hoprep.geometry import clean_mesh, load_kernels  # noqa: F401 - clean_mesh: pymeshlab and Embree, imported once

        load_kernels()
        self.dataset()
        stages.hand_part_labels(self.opts.mano_root, "right")
        _WARM.add(self.opts)

    def dataset(self):
        o = self.opts
        key = (o.dataset, o.root, o.split, o.mano_root, o.dataset_options)
        if key not in _DATASETS:
            _DATASETS.clear()
            _DATASETS[key] = open_dataset(o.dataset, o.root, o.split, **o.adapter_options())
        return _DATASETS[key]

    def paths(self) -> dict[str, Path]:
        o = self.opts
        return output_paths(o.out, o.split, o.dataset, dict(o.dataset_options))

    def objects(self) -> ObjectCache:
        """This process's front of the per-object cache under ``out``."""
        o = self.opts
        key = (o.out, o.checks, o.object_repair)
        if key not in _OBJECTS:
            _OBJECTS.clear()
            _OBJECTS[key] = ObjectCache(cache_dir(o.out), o.checks, repair=o.object_repair)
        return _OBJECTS[key]

    def outputs(self, id: str) -> list[Path]:
        dirs = self.paths()
        paths = list(pair_paths(dirs["sdf_root"], id).values())
        if self._writes_image():
            paths.append(dirs["rgb"] / f"{id}.jpg")
        return paths

    def order(self, ids: list[str], progress: bool = False) -> list[list[str]]:
        """The run order, in groups: the pairs of one object model, in id order, form a group
        (:func:`hoprep.runner.run_tasks` runs a group in one worker).

        A worker keeps the welding and winding-number hierarchy of its last
        :data:`~hoprep.pipeline.object_cache.WARM_ENTRIES` models in memory, and a model missing
        from the cache is built by the worker that meets it first; ObMan lists the grasps of a
        model under shuffled ids, so without groups those would rarely be reused, and with
        ungrouped sorted ids several workers would build one model at once. For ObMan this
        reads every meta once (in this process, before the first pair); metas that cannot be
        read (broken, hostile, no read permission) form the first group, and their pairs fail
        when they run, each with its error; the others are built. DexYCB's
        sorted ids already keep a sequence's frames (one grasped object) together: one group
        per sequence and camera.
        """
        dataset = self.dataset()
        if not self.per_object or not ids or type(dataset).object_key is Dataset.object_key:
            return [[i] for i in ids]   # the adapter does not tell objects apart
        keys = {}
        for i in tqdm(ids, desc="grouping pairs by object", unit="pair", dynamic_ncols=True,
                      disable=not (progress and dataset.object_key_reads)):
            try:
                keys[i] = dataset.object_key(i) or ""
            except (HoprepError, OSError):  # e.g. no read permission: the pair says so
                keys[i] = ""
        groups: dict[str, list[str]] = {}
        for i in sorted(ids, key=lambda i: (keys[i], i)):
            groups.setdefault(keys[i], []).append(i)
        return list(groups.values())

    def _writes_image(self) -> bool:
        return self.opts.images and self.opts.dataset == "dexycb"

    def __call__(self, id: str) -> Outcome:
        opts, timings = self.opts, {}
        try:
            record, checked, pair, obj, hand_md = self._prepare(id, timings)
        except (SampleSkipped, checking.PairRejected) as exc:
            report = getattr(exc, "report", {})
            return Outcome(id, status="rejected", reason=exc.reason, timings=timings,
                           info={"message": str(exc), "checks": report})
        with stage(timings, "sample"):
            hand_pts, hand_src = stages.sample_points(
                pair.hand_verts, pair.hand_faces, rng_for(opts.seed, f"sdf/{opts.dataset}/{id}/hand"),
                opts.sampling)
            obj_pts, _ = stages.sample_points(
                pair.obj_verts, pair.obj_faces, rng_for(opts.seed, f"sdf/{opts.dataset}/{id}/obj"),
                opts.sampling)
        with stage(timings, "distance"):
            labels = stages.hand_part_labels(opts.mano_root, record.hand_side)
            obj_distance = None if obj is None else obj.distance(
                pair.obj_verts, pair.obj_faces, pair.offset, pair.scale)
            samples = stages.pair_samples(pair, hand_pts, hand_src, obj_pts, labels, obj_distance,
                                          hand_md)
        repaired = None if obj is None else obj.repair_record()
        with stage(timings, "write"):
            self._write_pair(id, samples, pair)
            annotation = self._annotation(record, pair)
            if repaired is not None:
                annotation["object_repair"] = repaired
            if self._writes_image():
                self._write_crop(record, np.asarray(annotation["bbox"]))
        info = {"annotation": annotation, "image": build_image(record),
                "inputs": input_stats(record.input_files()),
                "image_path": None if record.image_path is None else str(record.image_path),
                "sign_methods": samples.sign_methods, "checks": checked.report,
                "counts": {m: [len(s["pos"]), len(s["neg"])] for m, s in
                           (("hand", samples.hand), ("obj", samples.obj))},
                **({"object_repair": repaired} if repaired is not None else {})}
        return Outcome(id, warnings=checked.warnings, timings=timings, info=info)

    def _write_pair(self, id: str, samples, pair: stages.NormalisedPair) -> None:
        """The three npz files; in a shared folder (DexYCB) through :func:`claim_shared`."""
        paths = pair_paths(self.paths()["sdf_root"], id)
        check_samples(samples.obj, paths["obj"])  # before any file: all or nothing per pair
        layout = self.opts.layout()
        writes = {
            "hand": (lambda: write_sample_file(paths["hand"], samples.hand),
                     lambda p: _same_samples(p, samples.hand)),
            "obj": (lambda: write_sample_file(paths["obj"], samples.obj),
                    lambda p: _same_samples(p, samples.obj)),
            "norm": (lambda: write_norm_file(paths["norm"], pair.offset, pair.scale),
                     lambda p: _same_norm(p, pair.offset, pair.scale)),
        }
        for key, (write, same) in writes.items():
            if layout.shared:
                claim_shared(layout, id, paths[key], same, write)
            else:
                write()

    def _prepare(self, id: str, timings: dict[str, float]):
        """Read, check, normalise and run the double-sided test (which may reject the pair).

        Returns ``(record, CheckedPair, NormalisedPair, ObjectHandle or None, hand
        MeshDistance or None)``; on the per-object path the hand's distance structure is
        built before its double-sided test, which an embedded hand answers from it
        (:attr:`~hoprep.geometry.MeshDistance.embedded`: no rays)."""
        opts = self.opts
        with stage(timings, "read"):
            record = self.dataset().read(id)
        with stage(timings, "check"):
            checked, obj, tests = self._check(record, timings)
        if checked.warnings and opts.strict:
            raise HoprepError(f"{id}: warnings are errors with --strict: {'; '.join(checked.warnings)}")
        with stage(timings, "normalise"):
            pair = stages.normalise_pair(checked.hand_verts, checked.hand_faces, checked.obj_verts,
                                         checked.obj_faces, opts.sampling.radius_buffer)
        with stage(timings, "double_sided"):
            hand_md = None
            if tests is not None:   # the staged test for a closed hand, none for an embedded one
                hand_md = stages.hand_distance(pair.hand_verts, pair.hand_faces)
                hand = checked.report["hand"]
                tests["hand"] = partial(staged_double_sided_test, embedded=hand_md.embedded,
                                        closed=hand["watertight"] and hand["winding_consistent"])
            checking.double_sided(pair.hand_verts, pair.hand_faces, pair.obj_verts, pair.obj_faces,
                                  opts.checks, checked.report, tests,
                                  repair=None if obj is None else obj.repair)
        if obj is not None and obj.repair_record() is not None:
            r = obj.repair_record()
            checked.warnings.append(
                f"object mesh repaired (--object-repair {r['method']}): the double-sided test "
                f"rejected the model; {r['flipped_faces']} faces flipped, proxy within "
                f"{r['hausdorff_m']:.3g} m of the original, eps {r['epsilon_m']:.3g} m")
        return record, checked, pair, obj, hand_md

    def _check(self, record: Record, timings: dict[str, float]):
        """``check_pair``; on the per-object path with the object's cleaning and double-sided
        result from the cache (the hand's test is set once the pair is normalised).

        Returns ``(CheckedPair, ObjectHandle or None, double-sided tests or None)``.
        """
        if not self.per_object:
            return checking.check_pair(record), None, None
        obj = self.objects().handle(record, timings)
        checked = checking.check_pair(record, clean=obj.clean)
        return checked, obj, {"obj": obj.double_sided}

    def _annotation(self, record: Record, pair: stages.NormalisedPair) -> dict[str, Any]:
        """The readers' annotation plus the SDF normalisation and, for DexYCB, the crop cameras."""
        ann = build_annotation(record)
        ann["sdf_scale"] = float(pair.scale[0])
        ann["sdf_offset"] = pair.offset.astype(float).tolist()
        if record.dataset == "dexycb":
            box = np.asarray(ann["bbox"])
            k_virtual, rot = crop.virtual_camera(record.cam_K, box)
            ann["crop_size"] = [crop.CROP_SIZE, crop.CROP_SIZE]
            ann["crop_intrinsics"] = crop.crop_intrinsics(record.cam_K, box).tolist()
            ann["virtual_intrinsics"] = k_virtual.tolist()
            ann["virtual_rotation"] = rot.tolist()
        return ann

    def _write_crop(self, record: Record, box: np.ndarray) -> None:
        if record.image_path is None:
            raise InputError(None, f"{record.id}: the record has no image to crop")
        image = cv2.imread(str(record.image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(record.image_path, "cannot decode the image")
        ok, buf = cv2.imencode(".jpg", crop.crop_image(image, box),
                               [cv2.IMWRITE_JPEG_QUALITY, int(self.opts.jpeg_quality)])
        if not ok:
            raise HoprepError(f"{record.id}: JPEG encoding of the crop failed")
        out = self.paths()["rgb"]
        write_bytes_atomic(out / f"{record.id}.jpg", buf.tobytes())


def _same_samples(path: Path, arrays: dict[str, np.ndarray]) -> bool:
    """Whether the sample file at ``path`` holds exactly ``arrays`` (as written)."""
    try:
        old = read_sample_file(path)
    except HoprepError:
        return False
    return all(k in old and np.array_equal(old[k], np.asarray(arrays[k], dtype=old[k].dtype))
               for k in SAMPLE_KEYS)


def _same_norm(path: Path, offset: np.ndarray, scale: np.ndarray) -> bool:
    """Whether the norm file at ``path`` holds exactly ``offset`` and ``scale`` (as written)."""
    try:
        old_offset, old_scale = read_norm_file(path)
    except HoprepError:
        return False
    return (np.array_equal(old_offset, np.asarray(offset, old_offset.dtype).reshape(old_offset.shape))
            and np.array_equal(old_scale, np.asarray(scale, old_scale.dtype).reshape(old_scale.shape)))
