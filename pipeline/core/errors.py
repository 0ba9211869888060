"""The one exception type for bad user input; the CLI turns it into a one-line message."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input found at `path`: the message says what is wrong with it."""

    def __init__(self, path: Path | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
