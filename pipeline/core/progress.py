"""Progress bars for long loops and the one-line summary every stage ends with."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

T = TypeVar("T")

console = Console(stderr=True, soft_wrap=True)


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate over `items` with a rich progress bar on stderr (hidden when not a terminal)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=True) as progress:
        task = progress.add_task(description, total=total)
        for item in items:
            yield item
            progress.advance(task)


class StageTimer:
    """Measures a stage and prints `stage: N unit in S s (R unit/s)` at the end."""

    def __init__(self, stage: str, unit: str):
        self.stage = stage
        self.unit = unit
        self.start = time.perf_counter()

    def summary(self, count: int, extra: str = "") -> str:
        seconds = time.perf_counter() - self.start
        rate = count / seconds if seconds > 0 else float("inf")
        line = f"{self.stage}: {count} {self.unit} in {seconds:.1f} s ({rate:.2f} {self.unit}/s)"
        if extra:
            line += f"; {extra}"
        console.print(line, highlight=False)
        return line
