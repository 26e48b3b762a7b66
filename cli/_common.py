"""Shared CLI machinery: subcommand discovery and one-line error reporting.

Each subcommand is a module in ``cli/hoprep_commands`` or ``cli/hoeval_commands`` that
defines ``NAME`` (the subcommand), ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Adding a command means adding one file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import traceback
from types import ModuleType
from typing import Sequence


def discover(package: ModuleType) -> list[ModuleType]:
    """Import every subcommand module of ``package``, sorted by command name."""
    mods = []
    for info in pkgutil.iter_modules(package.__path__):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{package.__name__}.{info.name}"))
    return sorted(mods, key=lambda m: m.NAME)


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Append "(default: X)" to option help, unless the help text already states its default."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text.lower():
            return text
        return super()._get_help_string(action)


def build_parser(prog: str, description: str, package: ModuleType, version: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"%(prog)s {version}")
    parser.add_argument("--debug", action="store_true", help="print full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for mod in discover(package):
        p = sub.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=getattr(mod, "DESCRIPTION", mod.HELP),
            formatter_class=_DefaultsFormatter,
        )
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="print full tracebacks on errors")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run the chosen subcommand; errors become one line and exit 1."""
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI's one place that turns errors into a line
        if getattr(args, "debug", False):
            traceback.print_exc()
        msg = str(exc) or type(exc).__name__
        print(f"{parser.prog} {args.command}: error: {msg}", file=sys.stderr)
        return 1


def batch_exit_code(n_failed: int) -> int:
    """The exit code of a batch command (``synth``, ``build-sdf-samples``, ``export-gt``,
    ``score``), the one policy of docs/conventions.md.

    0 when every item the command was asked for produced its output (a scored sample whose
    inputs are incomplete is an output: its row says why); 1 when any item failed (it is listed
    in the run's failures record, the others are written). Errors that stop the whole run
    (a missing directory, nothing to process) are exit 1 with one line, from :func:`run_cli`;
    usage errors are 2 (argparse).
    """
    return 1 if n_failed else 0
