"""``hoprep demo``: the whole chain on the built-in synthetic benchmark."""

from __future__ import annotations

import argparse

NAME = "demo"
HELP = "synthesise, build SDF samples, reconstruct with the bundled gSDF model, score, report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cli.demo import DEMO_SEED

    parser.add_argument("--out", required=True, default=argparse.SUPPRESS,
                        help="output directory (data/, samples/, gt/, pred/, pred/eval/report.html)")
    parser.add_argument("--num", type=int, default=40, help="synthetic hand-object pairs in all")
    parser.add_argument("--seed", type=int, default=DEMO_SEED,
                        help="seed of the synthetic data and of the sampling")
    parser.add_argument("--workers", type=int, default=1, help="processes for synthesis and sampling")
    parser.add_argument("--weights", default="bundled", help="'bundled' or a gSDF weights file")
    parser.add_argument("--mano-root", default=None,
                        help="directory with MANO_RIGHT.pkl/MANO_LEFT.pkl (default: the stand-in)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def run(args: argparse.Namespace) -> int:
    from cli.demo import run_demo

    res = run_demo(args.out, num=args.num, seed=args.seed, workers=args.workers,
                   weights=args.weights, mano_root=args.mano_root, progress=not args.no_progress)
    print("seconds per stage: " + ", ".join(f"{k} {v}" for k, v in res["stage_seconds"].items()))
    print(f"report: {res['report']}\npreview of the synthetic data: {res['preview']}")
    failed = len(res["predict_failures"] or {})
    print("demo finished: every stage ran"
          + (f"; {failed} test samples not reconstructed (see pred/failures.json)" if failed else "")
          + "; open the report above")
    return 0
