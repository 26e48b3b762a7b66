"""``hoprep``: prepare hand-object data (synthetic benchmark, readers, SDF samples)."""

from __future__ import annotations

from typing import Sequence

import hoprep
from cli import _common, hoprep_commands


def build_parser():
    """The ``hoprep`` argument parser (also used to check the command lines of the docs)."""
    return _common.build_parser(
        "hoprep",
        "Prepare hand-object data for SDF methods: synthetic benchmark, dataset readers, "
        "SDF training samples. Lengths are metres unless an option names another unit.",
        hoprep_commands,
        hoprep.__version__,
    )


def main(argv: Sequence[str] | None = None) -> int:
    return _common.run_cli(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
