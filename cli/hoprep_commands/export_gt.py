"""``hoprep export-gt``: write a split's ground truth (meshes, COCO annotations) for hoeval."""

from __future__ import annotations

import argparse

from cli._common import batch_exit_code

NAME = "export-gt"
HELP = "write a dataset split's ground-truth meshes and annotations (the layout hoeval reads)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="dataset name: obman or dexycb")
    parser.add_argument("root", metavar="ROOT", help="dataset root directory (real or `hoprep synth` output)")
    parser.add_argument("--split", default="test", help="split to export")
    parser.add_argument("--out", required=True, default=argparse.SUPPRESS,
                        help="output directory (GT_DIR); created if missing")
    parser.add_argument("--mano-root", default=argparse.SUPPRESS,
                        help="directory with MANO_RIGHT.pkl/MANO_LEFT.pkl (default: the license-free stand-in)")
    parser.add_argument("--shapenet-root", default=argparse.SUPPRESS,
                        help="ObMan only: ShapeNetCore.v2 directory (default: ROOT/ShapeNetCore.v2 if it "
                             "exists, else each meta's obj_path)")
    parser.add_argument("--split-file", default=argparse.SUPPRESS,
                        help="JSON list of ids to export (default: every sample of the split)")
    parser.add_argument("--setup", default=argparse.SUPPRESS,
                        help="DexYCB only: split setup s0/s1/s2/s3 (default: s0)")
    parser.add_argument("--frame-step", type=int, default=argparse.SUPPRESS, metavar="N",
                        help="DexYCB only: keep every N-th frame (default: 5, as gSDF)")
    parser.add_argument("--contact-filter", choices=("on", "off"), default=argparse.SUPPRESS,
                        help="DexYCB only: drop frames whose object is > 5 mm from the hand "
                             "(default: on for test, off otherwise)")
    parser.add_argument("--no-check-images", action="store_true",
                        help="do not decode each image to check it")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    from hoprep.datasets import open_dataset
    from hoprep.datasets.export import export_ground_truth

    # Only the options given on the command line reach the adapter (each has its own set).
    names = ("mano_root", "split_file", "shapenet_root", "setup", "frame_step", "contact_filter")
    options = {k: getattr(args, k) for k in names if hasattr(args, k)}
    if "contact_filter" in options:
        options["contact_filter"] = options["contact_filter"] == "on"
    if args.no_check_images:
        options["check_images"] = False
    dataset = open_dataset(args.dataset, args.root, args.split, **options)
    info = export_ground_truth(dataset, args.out, progress=not args.no_progress)
    skipped = ", ".join(f"{k} {v}" for k, v in info["skipped"].items()) or "none"
    print(f"{info['n_samples']} samples written to {args.out} "
          f"({info['n_failures']} failures, see failures.json; left out by selection: {skipped})")
    return batch_exit_code(info["n_failures"])
