"""``hoeval leaderboard``: compare scored runs (and published results) in one table and page."""

from __future__ import annotations

import argparse

from cli._common import add_out, add_seed, count, param_default

NAME = "leaderboard"
HELP = "compare scored runs (+ published rows): Markdown, CSV, JSON and a self-contained HTML page"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from hoeval.report import build_leaderboard

    parser.add_argument("runs", nargs="+", metavar="RUN_DIR",
                        help="directories written by `hoeval score` (summary.json, per_sample.csv)")
    add_out(parser, "output directory for leaderboard.{md,csv,json,html} and PNGs", metavar="DIR")
    parser.add_argument("--published", choices=("obman", "dexycb"), default=None,
                        help="add the gSDF paper's published rows of this dataset (default: none)")
    parser.add_argument("--baseline", metavar="RUN_DIR", default=None,
                        help="run every other run is compared to and whose conventions are the "
                             "reference (default: the first run; conventions: the majority)")
    parser.add_argument("--n-boot", type=count(100), default=param_default(build_leaderboard, "n_boot"),
                        help="paired bootstrap resamples, count")
    add_seed(parser, param_default(build_leaderboard, "seed"), "bootstrap seed")
    parser.add_argument("--gallery", type=count(0), default=param_default(build_leaderboard, "gallery_k"),
                        metavar="K", help="best and worst samples rendered per run, count, 0 for none")


def run(args: argparse.Namespace) -> int:
    from hoeval.report import build_leaderboard

    record = build_leaderboard(args.runs, args.out, published=args.published,
                               baseline=args.baseline, n_boot=args.n_boot, seed=args.seed,
                               gallery_k=args.gallery, progress=not args.no_progress)
    n_warn = sum(1 for r in record["rows"] if r["warnings"])
    n_apart = sum(1 for r in record["rows"] if not r["comparable"])
    apart = f", {n_apart} not comparable to the published rows" if n_apart else ""
    print(f"{len(record['rows'])} rows ({n_warn} with warnings{apart}) -> "
          f"{args.out}/leaderboard.html")
    return 0
