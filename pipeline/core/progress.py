"""Progress bars for long loops and the one-line summary every stage ends with."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

T = TypeVar("T")

console = Console(stderr=True, soft_wrap=True)


LOG_EVERY_S = 30.0  # without a terminal (CI, `dvc repro | tee`): a progress line this often


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate over `items` with a rich progress bar on stderr; when stderr is not a
    terminal, a plain `description: i/n (s s)` line every `LOG_EVERY_S` seconds instead, so
    that logs show a long loop moving rather than a silent wait."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    if not console.is_terminal:
        yield from _logged(items, description, total)
        return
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


def _logged(items: Iterable[T], description: str, total: int | None) -> Iterator[T]:
    """`items`, printing a progress line after an item when `LOG_EVERY_S` have passed."""
    start = last = time.perf_counter()
    for done, item in enumerate(items, 1):
        yield item
        now = time.perf_counter()
        if now - last >= LOG_EVERY_S:
            of = f"/{total}" if total is not None else ""
            console.print(f"{description}: {done}{of} ({now - start:.0f} s)", highlight=False)
            last = now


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
