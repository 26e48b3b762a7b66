"""Exceptions shared by hoprep and hoeval.

Every error caused by bad input names the file and the problem, so that one line printed by
the CLI is enough to find and fix it.
"""

from __future__ import annotations

from pathlib import Path


class HoprepError(Exception):
    """Base class of the toolkit's own errors (the CLI prints them as one line)."""


class InputError(HoprepError):
    """A file or value given to the toolkit is missing, unreadable or malformed.

    Parameters
    ----------
    path : str or Path or None
        The offending file (or directory); ``None`` when the input is not a file.
    problem : str
        What is wrong with it, phrased so that the user knows what to fix.
    """

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else Path(path)
        self.problem = problem
        where = f"{self.path}: " if self.path is not None else ""
        super().__init__(f"{where}{problem}")


class UnsafePickleError(InputError):
    """A pickle asked for a global that the restricted unpickler does not allow."""


class OutputError(HoprepError):
    """An output file could not be written (no space left, read-only file system, ...).

    Parameters
    ----------
    path : str or Path
        The file (or directory) that could not be written.
    problem : str
        What went wrong, e.g. ``"no space left on device"``.
    """

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: cannot write: {problem}")
