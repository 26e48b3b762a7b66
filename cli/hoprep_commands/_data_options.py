"""The real-data options shared by ``build-sdf-samples`` and ``export-gt`` (one vocabulary).

Each option reaches the dataset adapter only when given on the command line, so an adapter
never sees an option it does not take unless the user asked for it (then the adapter's
"unknown option" error names the options it accepts, docs/readers.md).
"""

from __future__ import annotations

import argparse
import json

from cli._common import add_mano_root, count

#: Adapter keyword -> the datasets it applies to (for the error of a misplaced option).
_ONLY = {"shapenet_root": "obman", "setup": "dexycb", "frame_step": "dexycb",
         "contact_filter": "dexycb"}


def _option(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)  # numbers, true/false, null
    except json.JSONDecodeError:
        return key, value


def add_dataset_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mano-root``, ``--shapenet-root``, ``--split-file``, ``--setup`` and the rest."""
    s = argparse.SUPPRESS  # not given: the option does not reach the adapter (module docstring)
    add_mano_root(parser)
    parser.add_argument("--shapenet-root", default=s, metavar="DIR",
                        help="ObMan only: ShapeNetCore.v2 directory (default: ROOT/ShapeNetCore.v2 "
                             "if it exists, else each meta's obj_path)")
    parser.add_argument("--split-file", default=s, metavar="JSON",
                        help="JSON list of ids (or gSDF's 8-digit annotation ids) to process "
                             "(default: every sample of the split)")
    parser.add_argument("--setup", choices=("s0", "s1", "s2", "s3"), default=s,
                        help="DexYCB only: the toolkit's split setup (default: s0, as gSDF)")
    parser.add_argument("--frame-step", type=count(1), default=s, metavar="N",
                        help="DexYCB only: keep every N-th frame (default: 5, as gSDF)")
    parser.add_argument("--contact-filter", choices=("on", "off"), default=s,
                        help="DexYCB only: drop frames whose object is > 5 mm from the hand "
                             "(default: on for test, off otherwise)")
    parser.add_argument("--no-check-images", action="store_true",
                        help="do not decode each source image to check it (default: decode)")
    parser.add_argument("--dataset-option", type=_option, action="append", default=[],
                        metavar="KEY=VALUE",
                        help="any other adapter option, repeatable, e.g. right_only=false "
                             "(default: none; see docs/readers.md)")


def adapter_options(args: argparse.Namespace, with_mano: bool = True) -> dict[str, object]:
    """The adapter keyword arguments the command line asked for.

    Raises
    ------
    InputError
        A dataset-specific option given for another dataset (the CLI prints one line).
    """
    from hoprep.errors import InputError

    options: dict[str, object] = dict(args.dataset_option)
    for name in ("shapenet_root", "split_file", "setup", "frame_step", "contact_filter"):
        if hasattr(args, name):
            if _ONLY.get(name, args.dataset) != args.dataset:
                raise InputError(None, f"--{name.replace('_', '-')} is for {_ONLY[name]} only, "
                                  f"not {args.dataset}")
            options[name] = getattr(args, name)
    if "contact_filter" in options and isinstance(options["contact_filter"], str):
        options["contact_filter"] = options["contact_filter"] == "on"
    if args.no_check_images:
        options["check_images"] = False
    if with_mano and args.mano_root is not None:
        options["mano_root"] = args.mano_root
    return options
