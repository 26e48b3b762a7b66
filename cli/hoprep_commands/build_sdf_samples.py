"""``hoprep build-sdf-samples``: SDF training samples of a dataset split (gSDF layout)."""

from __future__ import annotations

import argparse

from cli._common import (add_out, add_seed, add_workers, batch_exit_code, count, failure_lines,
                         field_default, param_default, printable)
from cli.hoprep_commands._data_options import add_dataset_arguments, adapter_options
from hoprep.errors import HoprepError
from hoprep.geometry import REPAIR_METHODS, RepairOptions
from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions
from hoprep.runner import parse_shard, run_tasks

NAME = "build-sdf-samples"
HELP = "sample points and exact signed distances for every hand-object pair of a split"
DESCRIPTION = (
    "Read every pair of DATASET at ROOT, check and normalise its meshes, sample points near "
    "both surfaces and in the unit cube, compute exact signed distances (negative inside) and "
    "hand-part labels, and write them into gSDF's own dataset tree under OUT (npz files, "
    "COCO-style annotations, split file and, with --lmdb, LMDB stores; our HDF5 store, id "
    "list and run summary under OUT/hoprep/), so that gSDF's datasets/obman or datasets/dexycb can be a link to OUT. "
    "Restarting with the same options skips finished pairs. See docs/build-sdf-samples.md.")


def _shard(text: str) -> tuple[int, int]:
    try:
        return parse_shard(text)
    except HoprepError as exc:  # argparse prints ArgumentTypeError as a usage error
        raise argparse.ArgumentTypeError(str(exc)) from None


def min_num_samples() -> int:
    """The fewest points per mesh that the sampling recipe can split: at least one surface
    point (drawn as two perturbed copies) and one uniform point."""
    from hoprep.geometry import near_surface_count

    return next(n for n in range(1, 1000) if 2 <= near_surface_count(n) < n)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="dataset name: obman or dexycb")
    parser.add_argument("root", metavar="ROOT", help="dataset root directory")
    add_out(parser, "output directory, created if missing")
    parser.add_argument("--split", default="train", help="split to process (default: train)")
    add_workers(parser, param_default(run_tasks, "workers"))
    parser.add_argument("--shard", type=_shard, default=None, metavar="K/N",
                        help="process only shard K of N (0 <= K < N) of the sorted ids "
                             "(default: all ids)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask distributed scheduler address, e.g. tcp://host:8786 "
                             "(default: none, local processes)")
    add_seed(parser, field_default(BuildOptions, "seed"), "sampling seed")
    parser.add_argument("--strict", action="store_true",
                        help="treat mesh warnings as failures (default: off)")
    parser.add_argument("--num-samples", type=count(min_num_samples, why=" (one surface and one uniform point)"),
                        default=field_default(SamplingOptions, "num_samples"),
                        help="points per mesh, hand and object each (default: %(default)s)")
    add_dataset_arguments(parser)
    parser.add_argument("--no-images", action="store_true",
                        help="do not write the 256x256 DexYCB crops rgb/ID.jpg (default: write them)")
    parser.add_argument("--lmdb", action=argparse.BooleanOptionalAction,
                        default=field_default(BuildOptions, "lmdb"),
                        help="write gSDF's LMDB stores at the end, for its use_lmdb: True configs "
                             "(DexYCB: train split only); they hold the samples once more, raw, "
                             "and ObMan's decoded images (default: off)")
    parser.add_argument("--no-space-check", action="store_true",
                        help="start even when the free space of OUT is below the estimated "
                             "output size (default: refuse; the estimate is printed either way)")
    parser.add_argument("--no-check", action="store_true",
                        help="skip the double-sided-triangle test (default: run it)")
    parser.add_argument("--check-views", type=count(1), default=field_default(CheckOptions, "num_views"),
                        help="views of the double-sided-triangle test (default: %(default)s, the "
                             "reference's)")
    parser.add_argument("--check-resolution", type=count(1),
                        default=field_default(CheckOptions, "resolution"),
                        help="rays per side of each view of that test (default: %(default)s; the "
                             "reference rendered 400)")
    add_repair_arguments(parser)


def add_repair_arguments(parser: argparse.ArgumentParser) -> None:
    """``--object-repair`` and ``--repair-epsilon`` (build-sdf-samples and export-gt)."""
    parser.add_argument("--object-repair", choices=REPAIR_METHODS,
                        default=field_default(RepairOptions, "method"),
                        help="object models the double-sided-triangle test rejects: none rejects "
                             "their pairs (the reference's behaviour); orient makes each "
                             "component's faces consistent and outward, then tests again; solid "
                             "builds a stated solid (closed parts united, sheets grown by "
                             "--repair-epsilon) and takes the exact signed distance of it. "
                             "Repaired pairs carry an object_repair record "
                             "(docs/build-sdf-samples.md#object-repair) (default: %(default)s)")
    parser.add_argument("--repair-epsilon", type=float,
                        default=field_default(RepairOptions, "epsilon"),
                        help="solid: how far sheets are grown, in model-frame units (the object "
                             "centred on its bounding box, its farthest vertex at 1/1.03); the "
                             "record gives it in metres (default: %(default)s)")


def repair_options(args: argparse.Namespace) -> RepairOptions:
    return RepairOptions(args.object_repair, epsilon=args.repair_epsilon)


def run(args: argparse.Namespace) -> int:
    from hoprep.pipeline.build import build_sdf_samples

    summary = build_sdf_samples(
        args.dataset, args.root, args.split, args.out, workers=args.workers, shard=args.shard,
        scheduler=args.scheduler, seed=args.seed, strict=args.strict,
        num_samples=args.num_samples, mano_root=args.mano_root, images=not args.no_images,
        lmdb=args.lmdb, dataset_options=adapter_options(args, with_mano=False),
        checks=CheckOptions(run=not args.no_check, num_views=args.check_views,
                            resolution=args.check_resolution), progress=not args.no_progress,
        space_check=not args.no_space_check, object_repair=repair_options(args))
    c, refused = summary["counts"], summary["listing_failures"]
    record = summary["outputs"]["summary"]
    print(f"{c['ok']} pairs written, {c['rejected']} rejected, {c['failed']} failed"
          + (f", {len(refused)} refused" if refused else "")
          + f" ({c['skipped']} already done); summary: {record}")
    stopped, failures = summary.get("stopped"), summary["failures"]
    not_run = {sid for sid, err in failures.items() if stopped and err == stopped}
    failures = {sid: err for sid, err in failures.items() if sid not in not_run}
    stop_line = [f"  {len(not_run)} pairs not run: {printable(stopped)}; the same command (or "
                 f"without --scheduler: locally) resumes"] if stopped else []
    for line in (rejection_lines(summary) + repair_lines(summary) + stop_line
                 + failure_lines(failures, record)
                 + failure_lines(refused, record, "refused")):
        print(line)
    lmdb_error = summary["outputs"].get("lmdb_error")
    if lmdb_error:
        print(f"  LMDB stores not written: {lmdb_error}")
    nothing = summary.get("nothing_built")
    if nothing:
        print(f"  {printable(nothing)}")
    return batch_exit_code(c["failed"] + len(summary["listing_failures"]) + bool(lmdb_error)
                           + bool(nothing))


def repair_lines(summary: dict) -> list[str]:
    """What the object repair did, or (with none) how many rejected pairs it would try."""
    repair = summary["metadata"].get("object_repair")
    if repair is not None:
        pairs = ", ".join(f"{n} by {m}" for m, n in repair["pairs"].items()) or "none"
        return [f"  object repair ({repair['method']}): pairs repaired: {pairs}; "
                f"repairs that failed their checks: {repair['failed']} (each repaired pair's "
                "object_repair record is in the annotations and the HDF5 store)"]
    objects = sum(1 for d in summary.get("rejected_details", {}).values()
                  if d.get("double_sided", {}).get("obj", {}).get("passed") is False)
    if not objects:
        return []
    return [f"  {objects} pair(s) were rejected for their object's double-sided triangles: "
            "--object-repair orient would try to recover those whose only defect is the "
            "orientation of their faces, --object-repair solid all of them "
            "(docs/build-sdf-samples.md#object-repair)"]


def rejection_lines(summary: dict) -> list[str]:
    """Counts by reason, each with its first pair's message and numbers."""
    lines = []
    details = summary.get("rejected_details", {})
    for reason, n in summary["rejections"].items():
        first = next((sid for sid, d in details.items() if d.get("reason") == reason), None)
        line = f"  rejected ({reason}): {n}"
        if first is not None:
            d = details[first]
            line += f", e.g. {printable(first)}: {printable(str(d.get('message')))}"
            if "thresholds" in d:
                t = d["thresholds"]
                line += (f" (thresholds: {t['max_wrong_observation_ratio']} of the pixels, "
                         f"{t['max_bad_triangle_ratio']} of the triangles)")
        lines.append(line)
    return lines
