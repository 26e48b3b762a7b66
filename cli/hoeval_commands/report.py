"""``hoeval report``: the HTML page of one scored run (RUN_DIR/report.html + PNGs)."""

from __future__ import annotations

import argparse

from cli._common import count, param_default

NAME = "report"
HELP = "write RUN_DIR/report.html (table, distributions, F-score curve, gallery) for one scored run"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hoeval.report import build_report

    parser.add_argument("run_dir", metavar="RUN_DIR",
                        help="directory written by `hoeval score` (summary.json, per_sample.csv)")
    parser.add_argument("--published", choices=("obman", "dexycb"), default=None,
                        help="add the gSDF paper's published rows of this dataset (default: none)")
    parser.add_argument("--gallery", type=count(0), default=param_default(build_report, "gallery_k"),
                        metavar="K", help="best and worst samples rendered, count, 0 for none")


def run(args: argparse.Namespace) -> int:
    from hoeval.report import build_report

    record = build_report(args.run_dir, published=args.published, gallery_k=args.gallery,
                          progress=not args.no_progress)
    apart = [r for r in record["rows"] if not r["comparable"]]
    if apart:
        print("not comparable to the published rows: " + "; ".join(apart[0]["not_comparable"]))
    print(f"-> {args.run_dir}/report.html")
    return 0
