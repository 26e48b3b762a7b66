"""``hoprep demo``: the whole chain on the built-in synthetic benchmark."""

from __future__ import annotations

import argparse

from cli._common import add_mano_root, add_out, add_seed, add_workers, count, param_default

NAME = "demo"
HELP = "synthesise, build SDF samples, reconstruct with the bundled gSDF model, score, report"


def min_num() -> int:
    """The fewest synthetic pairs whose split has a training and a test pair."""
    from hoprep.synth.obman import split_counts

    return next(n for n in range(1, 1000) if split_counts(n)["train"] and split_counts(n)["test"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from cli.demo import run_demo

    add_out(parser, "output directory (data/, samples/, gt/, pred/, pred/eval/report.html)")
    parser.add_argument("--num", type=count(min_num, why=" (a training and a test pair)"),
                        default=param_default(run_demo, "num"),
                        help="synthetic hand-object pairs in all")
    add_seed(parser, param_default(run_demo, "seed"), "seed of the synthetic data and of the sampling")
    add_workers(parser, param_default(run_demo, "workers"), "processes for synthesis and sampling")
    parser.add_argument("--weights", default=param_default(run_demo, "weights"),
                        help="'bundled' or a gSDF weights file")
    add_mano_root(parser)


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
