"""Exceptions shared by hoprep, hoeval and hogsdf.

Every error caused by bad input names the file and the problem, so that one line printed by
the CLI is enough to find and fix it. The hierarchy::

    HoprepError                  the toolkit's own errors (the CLIs print them as one line)
    +-- InputError (ValueError)  a bad file (path named) or a bad argument (path None)
    |   +-- UnsafePickleError    a pickle asking for what the restricted unpickler refuses
    +-- OutputError              an output that cannot be written (path named)
"""

from __future__ import annotations

from pathlib import Path


class HoprepError(Exception):
    """Base class of the toolkit's own errors (the CLI prints them as one line)."""


class InputError(HoprepError, ValueError):
    """A file or value given to the toolkit is missing, unreadable or malformed.

    A :class:`ValueError`, so that a library caller catches every bad argument one way
    (``except ValueError``), whether the toolkit or numpy raised it; a bad file keeps its
    path (``error.path``).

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
