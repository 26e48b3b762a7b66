"""``hoprep``: prepare hand-object data (synthetic benchmark, readers, SDF samples)."""

from __future__ import annotations

import sys
from typing import Sequence

import hoprep
from cli import _common, hoprep_commands


def build_parser(argv: Sequence[str] | None = None):
    """The ``hoprep`` argument parser (also used to check the command lines of the docs);
    ``argv``: see :func:`cli._common.build_parser`."""
    return _common.build_parser(
        "hoprep",
        "Prepare hand-object data for SDF methods: synthetic benchmark, dataset readers, "
        "SDF training samples. Lengths are metres unless an option names another unit.",
        hoprep_commands,
        hoprep.__version__,
        argv,
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return _common.run_cli(build_parser(argv), argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
