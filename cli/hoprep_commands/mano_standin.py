"""``hoprep mano-standin``: write the license-free MANO-format stand-in model files."""

from __future__ import annotations

import argparse

from cli._common import add_out

NAME = "mano-standin"
HELP = "write the license-free stand-in MANO_RIGHT.pkl / MANO_LEFT.pkl (usable as --mano-root)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_out(parser, "directory to write MANO_RIGHT.pkl and MANO_LEFT.pkl into, created if missing")


def run(args: argparse.Namespace) -> int:
    from hoprep.mano import load_mano
    from hoprep.mano.standin import write_standin

    root = write_standin(args.out)
    model = load_mano(root, side="right")
    print(f"stand-in MANO model written to {root} "
          f"({model.v_template.shape[0]} vertices, {len(model.faces_closed)} closed faces)")
    return 0
