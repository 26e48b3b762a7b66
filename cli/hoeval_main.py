"""``hoeval``: score hand-object reconstructions and compare runs."""

from __future__ import annotations

import sys
from typing import Sequence

import hoprep
from cli import _common, hoeval_commands


def build_parser(argv: Sequence[str] | None = None):
    """The ``hoeval`` argument parser (also used to check the command lines of the docs);
    ``argv``: see :func:`cli._common.build_parser`."""
    return _common.build_parser(
        "hoeval",
        "Score hand-object reconstructions (Chamfer, F-score, joint and object errors, contact) "
        "and compare runs. Lengths are metres inside; reports name their units (cm, mm).",
        hoeval_commands,
        hoprep.__version__,
        argv,
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return _common.run_cli(build_parser(argv), argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
