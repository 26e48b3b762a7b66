"""``hoeval score PRED_DIR --gt GT_DIR``: every benchmark metric, per sample and aggregated."""

from __future__ import annotations

from pathlib import Path

NAME = "score"
HELP = "score predicted meshes, joints and object poses against a ground-truth export"
DESCRIPTION = (
    "Score a prediction directory (gSDF layout: sdf_mesh/ID_hand.ply, sdf_mesh/ID_obj.ply, "
    "hand_pose/ID.json, obj_pose/ID.json) against a `hoprep export-gt` directory. Writes "
    "per_sample.csv and summary.json and prints the summary table. See docs/hoeval-score.md.")


def add_arguments(parser) -> None:
    from hoeval.metrics.conventions import (ALIGN_CHOICES, CENTER_CHOICES, DEFAULT_PROTOCOL,
                                            INSIDE_CHOICES, JOINT_CHOICES, PROTOCOLS)

    parser.add_argument("pred_dir", type=Path, help="prediction directory (gSDF layout)")
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default=DEFAULT_PROTOCOL,
                        help="evaluation procedure: gsdf (gSDF's released chain, as the published "
                             "rows were computed), exact (raw meshes, true distances) or halo "
                             "(Occupancy Networks' settings); the flags below override single "
                             f"steps (default: {DEFAULT_PROTOCOL})")
    parser.add_argument("--gt", type=Path, required=True,
                        help="ground-truth export directory (`hoprep export-gt`; required)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output directory (default: PRED_DIR/eval)")
    parser.add_argument("--align", choices=ALIGN_CHOICES, default=None,
                        help="alignment before Chamfer/F-score/IoU (default: the protocol's; "
                             "gsdf and exact: scale-translation, the hand's ICP transform also "
                             "applied to the object; halo: none)")
    parser.add_argument("--joints", choices=JOINT_CHOICES, default=None,
                        help="hand joint error convention (default: wrist-relative)")
    parser.add_argument("--center", choices=CENTER_CHOICES, default=None,
                        help="object center/corner error frame (default: camera)")
    parser.add_argument("--voxel", type=float, default=None,
                        help="intersection-volume grid spacing, cm (default: 0.5)")
    parser.add_argument("--points", type=int, default=None,
                        help="surface samples per mesh, count (default: the protocol's; 30000, "
                             "halo: 100000)")
    parser.add_argument("--iou-points", type=int, default=None,
                        help="uniform samples in the union box for the volumetric IoU, count "
                             "(default: the protocol's; 20000, halo: 100000)")
    parser.add_argument("--inside-test", choices=INSIDE_CHOICES, default=None,
                        help="inside test of the contact metrics (default: the protocol's; "
                             "gsdf: libigl, exact and halo: winding-number)")
    parser.add_argument("--seed", type=int, default=0,
                        help="global seed; each sample's draws derive from (seed, id) (default: 0)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes, count; results do not depend on it (default: 1)")
    parser.add_argument("--metrics", default=None,
                        help="comma-separated metric or family names (default: all)")
    parser.add_argument("--no-progress", action="store_true",
                        help="hide the progress bar (default: shown)")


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
