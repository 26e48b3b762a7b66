"""``hoprep synth obman|dexycb``: the built-in synthetic benchmark in the ObMan or DexYCB layout."""

from __future__ import annotations

import argparse

from cli._common import (add_mano_root, add_out, add_seed, add_workers, batch_exit_code, count,
                         failure_lines, field_default, number, param_default)

NAME = "synth"
HELP = "write a synthetic hand-object dataset in the exact ObMan or DexYCB layout"
DESCRIPTION = (
    "Generate hand-object grasps (stand-in or real MANO hand, analytic object shapes placed "
    "against the palm at a controlled contact gap), ray-cast RGB images, segmentation masks and "
    "optional depth, and write them with the annotations in the file layout of ObMan or "
    "DexYCB. The same seed writes byte-identical files. See docs/synth.md.")


def _common(p: argparse.ArgumentParser, generate) -> None:
    from hoprep.synth.grasp import GraspOptions

    add_out(p, "output dataset root, created if missing")
    add_seed(p, param_default(generate, "seed"))
    add_workers(p, param_default(generate, "workers"))
    add_mano_root(p)
    p.add_argument("--preview", action="store_true",
                   help="also write OUT/preview.png: images with masks and 2-D joints "
                        "(default: off)")
    p.add_argument("--depth", action="store_true",
                   help="also write depth images (default: off)")
    p.add_argument("--share-penetrating", type=number(0, 1),
                   default=field_default(GraspOptions, "share_penetrating"),
                   help="share of grasps that interpenetrate by 0.5-2 mm (default: %(default)s)")
    p.add_argument("--share-separated", type=number(0, 1),
                   default=field_default(GraspOptions, "share_separated"),
                   help="share of grasps with a 2-10 mm gap, not touching (default: %(default)s)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hoprep.synth import dexycb, obman

    sub = parser.add_subparsers(dest="layout", metavar="LAYOUT", required=True)
    ob = sub.add_parser("obman", help="ObMan layout: {train,val,test}/{rgb,segm,meta}")
    ob.add_argument("--num", type=count(1), required=True,
                    help="total pairs, split 70/10/20 %% into train/val/test")
    ob.add_argument("--num-objects", type=count(1), default=None,
                    help="size of the object pool the pairs draw from (default: min(num, 200))")
    _common(ob, obman.generate)
    dx = sub.add_parser("dexycb", help="DexYCB layout: subjects/sequences/serials, calibration, models")
    for name, text, kind in (("num_subjects", "subjects, 1-10", count(1, len(dexycb.SUBJECTS))),
                             ("num_sequences", "sequences (videos) per subject", count(1)),
                             ("num_serials", "cameras, 1-8", count(1, len(dexycb.SERIALS))),
                             ("num_frames", "frames per sequence, >= 2", count(2))):
        dx.add_argument(f"--{name.replace('_', '-')}", type=kind,
                        default=param_default(dexycb.generate, name), help=text)
    _common(dx, dexycb.generate)


def run(args: argparse.Namespace) -> int:
    from hoprep.synth.grasp import GraspOptions

    opts = GraspOptions(share_penetrating=args.share_penetrating,
                        share_separated=args.share_separated)
    common = dict(seed=args.seed, workers=args.workers, mano_root=args.mano_root,
                  preview=args.preview, depth=args.depth, options=opts, progress=not args.no_progress)
    if args.layout == "obman":
        from hoprep.synth import obman

        info = obman.generate(args.out, args.num, num_objects=args.num_objects, **common)
        counts = ", ".join(f"{k} {v}" for k, v in info["splits"].items())
        print(f"{info['written']} ObMan-layout pairs written to {args.out} ({counts})")
    else:
        from hoprep.synth import dexycb
        info = dexycb.generate(args.out, num_subjects=args.num_subjects,
                               num_sequences=args.num_sequences, num_serials=args.num_serials,
                               num_frames=args.num_frames, **common)
        print(f"{info['written']} DexYCB-layout sequences written to {args.out}")
    for line in failure_lines(info["failures"], f"{args.out}/synth_info.json"):
        print(line)
    if args.preview:
        print(f"preview: {args.out}/preview.png")
    return batch_exit_code(len(info["failures"]))
