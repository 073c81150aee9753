"""The one error type of the dataset layer: it names the file and the problem."""

from __future__ import annotations

from pathlib import Path


class DatasetError(Exception):
    """A dataset folder or file is missing, corrupt or inconsistent.

    The message is one line: `<path>: <problem>[; <what to do>]`.
    """

    def __init__(self, path: str | Path, problem: str, fix: str | None = None):
        self.path = str(path)
        self.problem = problem
        self.fix = fix
        message = f"{self.path}: {problem}"
        if fix:
            message += f"; {fix}"
        super().__init__(message)
