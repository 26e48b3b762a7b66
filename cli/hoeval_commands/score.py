"""``hoeval score PRED_DIR --gt GT_DIR``: every benchmark metric, per sample and aggregated."""

from __future__ import annotations

from pathlib import Path

NAME = "score"
HELP = "score predicted meshes, joints and object poses against a ground-truth export"
DESCRIPTION = (
    "Score a prediction directory (gSDF layout: sdf_mesh/ID_hand.ply, sdf_mesh/ID_obj.ply, "
    "hand_pose/ID.json, obj_pose/ID.json) against a `hoprep export-gt` directory. Writes "
    "per_sample.csv and summary.json and prints the summary table. See docs/hoeval-score.md.")


def _by_protocol(field: str, show=str) -> str:
    """"the protocol's: gsdf V, exact V, halo V", grouped by value, from ``PROTOCOLS``."""
    from hoeval.metrics.conventions import DEFAULT_PROTOCOL, PROTOCOLS

    groups: dict[str, list[str]] = {}
    for name in (DEFAULT_PROTOCOL, *(n for n in PROTOCOLS if n != DEFAULT_PROTOCOL)):
        groups.setdefault(show(PROTOCOLS[name][field]), []).append(name)
    if len(groups) == 1:
        return f"(default: {next(iter(groups))})"
    return "(default: the protocol's; " + ", ".join(
        f"{' and '.join(names)}: {value}" for value, names in groups.items()) + ")"


def add_arguments(parser) -> None:
    from cli._common import add_out, add_seed, add_workers, count, field_default, number, param_default
    from hoeval.metrics.conventions import (ALIGN_CHOICES, CENTER_CHOICES, DEFAULT_PROTOCOL,
                                            INSIDE_CHOICES, JOINT_CHOICES, PROTOCOLS, Conventions)
    from hoeval.score import score

    parser.add_argument("pred_dir", type=Path, help="prediction directory (gSDF layout)")
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default=DEFAULT_PROTOCOL,
                        help="evaluation procedure: gsdf (gSDF's released chain, as the published "
                             "rows were computed), exact (raw meshes, true distances) or halo "
                             "(Occupancy Networks' settings); the flags below override single "
                             f"steps (default: {DEFAULT_PROTOCOL})")
    parser.add_argument("--gt", type=Path, required=True,
                        help="ground-truth export directory (`hoprep export-gt`)")
    add_out(parser, "output directory (default: PRED_DIR/eval)", type=Path, default=None)
    parser.add_argument("--align", choices=ALIGN_CHOICES, default=None,
                        help="alignment before Chamfer/F-score/IoU; scale-translation: the hand's "
                             "ICP transform, also applied to the object " + _by_protocol("align"))
    parser.add_argument("--joints", choices=JOINT_CHOICES, default=None,
                        help="hand joint error convention " + _by_protocol("joints"))
    parser.add_argument("--center", choices=CENTER_CHOICES, default=None,
                        help="object center/corner error frame " + _by_protocol("center"))
    parser.add_argument("--voxel", type=number(above=0), default=None,
                        help="intersection-volume grid spacing, cm "
                             + _by_protocol("voxel_size_m", lambda m: f"{m * 100:g}"))
    parser.add_argument("--points", type=count(1), default=None,
                        help="surface samples per mesh, count " + _by_protocol("n_points"))
    parser.add_argument("--iou-points", type=count(1), default=None,
                        help="uniform samples in the union box for the volumetric IoU, count "
                             + _by_protocol("iou_points"))
    parser.add_argument("--inside-test", choices=INSIDE_CHOICES, default=None,
                        help="inside test of the contact metrics " + _by_protocol("inside_test"))
    add_seed(parser, field_default(Conventions, "seed"),
             "global seed; each sample's draws derive from (seed, id)")
    add_workers(parser, param_default(score, "workers"), "processes, count; results do not depend on it")
    parser.add_argument("--metrics", default=None,
                        help="comma-separated metric or family names (default: all)")


def run(args) -> int:
    from cli._common import batch_exit_code
    from hoeval.metrics.conventions import for_protocol
    from hoeval.score import format_table, score

    conv = for_protocol(args.protocol, align=args.align, joints=args.joints, center=args.center,
                        voxel_size_m=None if args.voxel is None else args.voxel / 100.0,
                        n_points=args.points, seed=args.seed, iou_points=args.iou_points,
                        inside_test=args.inside_test)
    names = None if args.metrics is None else [n for n in args.metrics.split(",") if n.strip()]
    result = score(args.pred_dir, args.gt, args.out, conv, names, workers=args.workers,
                   progress=not args.no_progress)
    print(format_table(result.summary))
    print(f"wrote {result.csv_path} and {result.summary_path}")
    counts = result.summary["status_counts"]
    return batch_exit_code(counts["error"])
