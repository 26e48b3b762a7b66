"""``hoprep export-gt``: write a split's ground truth (meshes, COCO annotations) into gSDF's tree."""

from __future__ import annotations

import argparse

from cli._common import add_out, batch_exit_code, failure_lines
from cli.hoprep_commands._data_options import add_dataset_arguments, adapter_options
from cli.hoprep_commands.build_sdf_samples import add_repair_arguments, repair_options

NAME = "export-gt"
HELP = "write a dataset split's ground-truth meshes and annotations (gSDF's tree, read by hoeval)"
DESCRIPTION = (
    "Write the test meshes (camera frame, metres), the COCO-style annotations and gSDF's split "
    "file of one split of DATASET at ROOT into gSDF's dataset tree under OUT (the same tree "
    "build-sdf-samples writes; splits never overwrite each other). hoeval score --gt OUT reads "
    "it. See docs/build-sdf-samples.md.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="dataset name: obman or dexycb")
    parser.add_argument("root", metavar="ROOT", help="dataset root directory (real or `hoprep synth` output)")
    parser.add_argument("--split", default="test", help="split to export")
    add_out(parser, "output directory (gSDF's dataset tree); created if missing")
    add_dataset_arguments(parser)
    add_repair_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from hoprep.datasets import open_dataset
    from hoprep.datasets.export import export_ground_truth

    dataset = open_dataset(args.dataset, args.root, args.split, **adapter_options(args))
    info = export_ground_truth(dataset, args.out, progress=not args.no_progress,
                               object_repair=repair_options(args))
    skipped = ", ".join(f"{k} {v}" for k, v in info["skipped"].items()) or "none"
    record = f"hoprep/{args.dataset}_{info['stage']}/gt_failures.json"
    print(f"{info['n_samples']} samples written to {args.out} "
          f"({info['n_failures']} failures, see {record}; left out by selection: {skipped})")
    for line in failure_lines(dict(sorted(dataset.failures.items())), record):
        print(line)
    if "object_repair" in info:
        pairs = ", ".join(f"{n} {m}" for m, n in info["object_repair"]["pairs"].items()) or "none"
        print(f"object repair ({info['object_repair']['method']}): {pairs}; repaired objects in "
              f"{info['mesh_obj_solid']} (hoeval's inside tests of the object use them)")
    return batch_exit_code(info["n_failures"])
