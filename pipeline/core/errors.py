"""The one error type that bad input raises.

Every reader in :mod:`pipeline` turns a problem with a file into an :class:`InputError` that names
the file and says what is wrong in one line. The command line prints it and exits with status 2;
the application shows it in a message box. Nothing else should escape to the user as a traceback.
"""

from __future__ import annotations

import os


class InputError(Exception):
    """A file (or value) the user gave cannot be used.

    Parameters
    ----------
    path
        The file at fault, or ``None`` when the problem is not tied to a file.
    problem
        What is wrong, as one short line without a trailing full stop.
    """

    def __init__(self, path: str | os.PathLike[str] | None, problem: str) -> None:
        self.path = None if path is None else os.fspath(path)
        self.problem = " ".join(str(problem).split())
        super().__init__(str(self))

    def __str__(self) -> str:
        return self.problem if self.path is None else f"{self.path}: {self.problem}"
