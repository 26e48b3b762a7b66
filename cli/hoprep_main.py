"""``hoprep``: prepare hand-object data (synthetic benchmark, readers, SDF samples)."""

from __future__ import annotations

from cli import _common, hoprep_commands

build_parser, main = _common.entry_point(
    "hoprep",
    "Prepare hand-object data for SDF methods: synthetic benchmark, dataset readers, "
    "SDF training samples. Lengths are metres unless an option names another unit.",
    hoprep_commands)

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
