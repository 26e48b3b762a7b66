"""``hoeval gsdf ...``: an alias of the ``hogsdf`` commands (``cli/hogsdf_main.py``)."""

from __future__ import annotations

from cli.hogsdf_main import HELP, add_arguments, run  # noqa: F401 - the subcommand interface

NAME = "gsdf"
