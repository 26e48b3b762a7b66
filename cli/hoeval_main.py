"""``hoeval``: score hand-object reconstructions and compare runs."""

from __future__ import annotations

from typing import Sequence

import hoprep
from cli import _common, hoeval_commands


def build_parser():
    """The ``hoeval`` argument parser (also used to check the command lines of the docs)."""
    return _common.build_parser(
        "hoeval",
        "Score hand-object reconstructions (Chamfer, F-score, joint and object errors, contact) "
        "and compare runs. Lengths are metres inside; reports name their units (cm, mm).",
        hoeval_commands,
        hoprep.__version__,
    )


def main(argv: Sequence[str] | None = None) -> int:
    return _common.run_cli(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
