"""``hoeval``: score hand-object reconstructions and compare runs."""

from __future__ import annotations

from cli import _common, hoeval_commands

build_parser, main = _common.entry_point(
    "hoeval",
    "Score hand-object reconstructions (Chamfer, F-score, joint and object errors, contact) "
    "and compare runs. Lengths are metres inside; reports name their units (cm, mm).",
    hoeval_commands)

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
