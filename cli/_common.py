"""Shared CLI machinery: subcommand discovery, the common options and one-line error reporting.

Each subcommand is a module in ``cli/hoprep_commands`` or ``cli/hoeval_commands`` that
defines ``NAME`` (the subcommand), ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Adding a command means adding one file.

The vocabulary shared by every command lives here too (docs/conventions.md#command-line):
:func:`finish_parsers` gives every command and nested subcommand ``--no-progress`` and
``--debug`` and the defaults formatter; :func:`add_mano_root`, :func:`add_workers`,
:func:`add_seed` and :func:`add_out` declare the options that mean the same thing
everywhere. Defaults come from the library: a dataclass field (:func:`field_default`) or a
function's keyword default (:func:`param_default`), never a number restated here.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import math
import operator
import pkgutil
import signal
import sys
import traceback
from types import ModuleType
from typing import Callable, Sequence


def discover(package: ModuleType) -> list[ModuleType]:
    """Import every subcommand module of ``package``, sorted by command name."""
    mods = []
    for info in pkgutil.iter_modules(package.__path__):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{package.__name__}.{info.name}"))
    return sorted(mods, key=lambda m: m.NAME)


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Append "(default: X)" to option help, unless the help text already states its default;
    a required option gets "(required)" instead (unless its help says so); positionals as is."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.option_strings and action.required:
            return text if "required" in text.lower() else f"{text} (required)"
        if "default" in text.lower():
            return text
        return super()._get_help_string(action)


DEBUG_HELP = "print full tracebacks on errors"
NO_PROGRESS_HELP = "hide the progress bars (default: shown)"


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    return [p for a in parser._actions if isinstance(a, argparse._SubParsersAction)
            for p in dict.fromkeys(a.choices.values())]


def finish_parsers(parser: argparse.ArgumentParser) -> None:
    """Give ``parser`` and every nested subcommand the defaults formatter, and every leaf
    command ``--no-progress`` (``--quiet``: a hidden, deprecated alias) and ``--debug``.

    ``--debug`` defaults to ``SUPPRESS`` so that ``hoprep --debug CMD`` is not reset by the
    command's own flag.
    """
    parser.formatter_class = _DefaultsFormatter
    children = _subparsers(parser)
    for child in children:
        finish_parsers(child)
    if children:
        return
    names = _options(parser)
    if "--debug" not in names:
        parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
    if "--no-progress" not in names:
        parser.add_argument("--no-progress", action="store_true", help=NO_PROGRESS_HELP)
    if "--quiet" not in names:  # the older name of --no-progress (synth, build-sdf-samples)
        parser.add_argument("--quiet", action="store_true", dest="no_progress", help=argparse.SUPPRESS)


def field_default(options: type, name: str):
    """The default of field ``name`` of the dataclass ``options`` (the library's value)."""
    field = next(f for f in dataclasses.fields(options) if f.name == name)
    if field.default is not dataclasses.MISSING:
        return field.default
    return field.default_factory()  # type: ignore[misc]


def param_default(func, name: str):
    """The default of keyword ``name`` of the library function ``func``."""
    value = inspect.signature(func).parameters[name].default
    if value is inspect.Parameter.empty:
        raise TypeError(f"{func.__qualname__}: {name} has no default")
    return value


def count(low: int | Callable[[], int], high: int | None = None, why: str = ""):
    """An argparse ``type``: an integer in ``[low, high]`` (``high`` None: no upper bound).

    Anything else is a usage error (exit 2) naming the option, the range and ``why``.
    ``low`` may be a function, called at the first check, for a minimum read from a library
    whose import the parser should not pay for.
    """
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        lo = low() if callable(low) else low
        if value < lo or (high is not None and value > high):
            bound = f">= {lo}" if high is None else f"in {lo}..{high}"
            raise argparse.ArgumentTypeError(f"must be {bound}{why}, got {value}")
        return value

    parse.__name__ = "count"  # argparse names the type in its own messages
    return parse


def number(low: float | None = None, high: float | None = None, above: float | None = None):
    """An argparse ``type``: a finite number, ``>= low``, ``<= high`` and ``> above`` where
    given; anything else is a usage error (exit 2) naming the option and the range."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        limits = [(name, bound, test) for name, bound, test in
                  ((">=", low, operator.ge), (">", above, operator.gt), ("<=", high, operator.le))
                  if bound is not None]
        if not math.isfinite(value) or not all(test(value, b) for _, b, test in limits):
            bounds = "".join(f" {name} {b:g}" if not k else f" and {name} {b:g}"
                             for k, (name, b, _) in enumerate(limits))
            raise argparse.ArgumentTypeError(f"must be a finite number{bounds}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def add_mano_root(parser: argparse.ArgumentParser) -> None:
    """``--mano-root``: resolved once, by :func:`hoprep.mano.resolve_mano_root`."""
    parser.add_argument("--mano-root", default=None,
                        help="directory with MANO_RIGHT.pkl / MANO_LEFT.pkl, or the official "
                             "download holding them in models/ (default: the license-free stand-in)")


def add_workers(parser: argparse.ArgumentParser, default: int, what: str = "worker processes; "
                "1 runs in this process") -> None:
    """``--workers``: processes (or loader processes) of the command's library function."""
    parser.add_argument("--workers", type=count(1), default=default,
                        help=f"{what} (default: {default})")


def add_seed(parser: argparse.ArgumentParser, default: int, what: str = "random seed") -> None:
    """``--seed``: the run's seed; every draw derives from it (docs/conventions.md)."""
    parser.add_argument("--seed", type=int, default=default,
                        help=f"{what} (default: {default})")


def add_out(parser: argparse.ArgumentParser, what: str, **kwargs) -> None:
    """``--out``: the directory the command writes (required unless ``default`` is given)."""
    kwargs.setdefault("required", "default" not in kwargs)
    parser.add_argument("--out", help=what, **kwargs)


def _chosen(argv: Sequence[str]) -> str:
    """The subcommand named in ``argv``: its first word that is not an option ("" if none).

    The top-level options (``--version``, ``--debug``) take no value, so this is exact.
    """
    return next((a for a in argv if not a.startswith("-")), "")


def build_parser(prog: str, description: str, package: ModuleType, version: str,
                 argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The command's parser. With ``argv``, only the subcommand it names gets its arguments:
    their defaults come from the library (:func:`param_default`), whose imports would otherwise
    all be paid at every start-up. Without ``argv``, every subcommand is complete (the docs'
    command lines are checked against it)."""
    chosen = None if argv is None else _chosen(argv)
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"%(prog)s {version}")
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for mod in discover(package):
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        if chosen is not None and mod.NAME != chosen:
            continue
        mod.add_arguments(p)
        finish_parsers(p)
        p.set_defaults(_run=mod.run)
    return parser


def entry_point(prog: str, description: str, package: ModuleType):
    """The ``build_parser(argv=None)`` and ``main(argv=None)`` of a command made of the
    subcommand modules of ``package`` (``hoprep``, ``hoeval``): :func:`build_parser` and
    :func:`run_cli` with the toolkit's version."""
    def command_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
        import hoprep

        return build_parser(prog, description, package, hoprep.__version__, argv)

    def main(argv: Sequence[str] | None = None) -> int:
        argv = sys.argv[1:] if argv is None else list(argv)
        return run_cli(command_parser(argv), argv)

    command_parser.__doc__ = (f"The ``{prog}`` argument parser (also used to check the command "
                              f"lines of the docs); ``argv``: see :func:`cli._common.build_parser`.")
    main.__doc__ = f"Run ``{prog}`` on ``argv`` (default: the process's arguments); the exit code."
    return command_parser, main


def iter_parsers(parser: argparse.ArgumentParser, name: str | None = None):
    """``(command line, parser)`` of ``parser`` and every nested subcommand, depth first."""
    name = name or parser.prog
    yield name, parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub_name, child in a.choices.items():
                yield from iter_parsers(child, f"{name} {sub_name}")


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and run the chosen subcommand; errors become one line and exit 1.

    Ctrl-C is one line and exit 130; a batch run stopped by SIGTERM (its workers ended, what
    finished recorded: :class:`hoprep.runner.Interrupted`) one line and exit 143.
    """
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt as exc:  # Ctrl-C, or a stopped run (hoprep.runner.Interrupted)
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"{parser.prog}: {'interrupted' if signum == signal.SIGINT else 'terminated'}",
              file=sys.stderr)
        return 128 + signum
    except Exception as exc:  # noqa: BLE001 - the CLI's one place that turns errors into a line
        if getattr(args, "debug", False):
            traceback.print_exc()
        msg = str(exc) or type(exc).__name__
        print(f"{parser.prog} {args.command}: error: {msg}", file=sys.stderr)
        return 1


def printable(text: str) -> str:
    """``text`` for one console line: each control character (a newline, an escape) written
    as its Python escape (``\\n``, ``\\x1b``), so that an id or a message cannot split or
    rewrite the line; printable text as is."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


#: Failures a batch command prints before "... and N more (see RECORD)".
MAX_FAILURE_LINES = 10


def failure_lines(failures: dict[str, str], record: str, verb: str = "failed") -> list[str]:
    """The console lines of a run's ``failures`` (id -> error), in their order: the first
    :data:`MAX_FAILURE_LINES` as ``  VERB ID: error``, then ``  ... and N more (see RECORD)``
    where ``record`` is the file listing them all; ids and errors one line each
    (:func:`printable`)."""
    items = list(failures.items())
    lines = [f"  {verb} {printable(str(k))}: {printable(str(e))}" for k, e in items[:MAX_FAILURE_LINES]]
    if len(items) > MAX_FAILURE_LINES:
        lines.append(f"  ... and {len(items) - MAX_FAILURE_LINES} more (see {printable(str(record))})")
    return lines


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
