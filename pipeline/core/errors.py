"""The one exception type for bad user input; the CLI turns it into a one-line message."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input found at `path`: the message says what is wrong with it."""

    def __init__(self, path: Path | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self) -> tuple:
        """Pickled as (path, problem), so that one raised in a worker process reaches the
        parent as it was (sample-frames' `--workers`)."""
        return type(self), (self.path, self.problem)


def first_line(err: BaseException) -> str:
    """An exception's message cut to its first line (its class name when it has none), for
    the `problem` of an `InputError` that wraps a library's error."""
    text = str(err).strip()
    return text.splitlines()[0] if text else err.__class__.__name__
