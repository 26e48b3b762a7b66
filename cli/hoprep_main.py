"""``hoprep``: prepare hand-object data (synthetic benchmark, readers, SDF samples)."""

from __future__ import annotations

from typing import Sequence

import hoprep
from cli import _common, hoprep_commands


def main(argv: Sequence[str] | None = None) -> int:
    parser = _common.build_parser(
        "hoprep",
        "Prepare hand-object data for SDF methods: synthetic benchmark, dataset readers, "
        "SDF training samples. Lengths are metres unless an option names another unit.",
        hoprep_commands,
        hoprep.__version__,
    )
    return _common.run_cli(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
