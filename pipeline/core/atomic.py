"""Atomic outputs: write into a hidden temporary sibling, rename into place when complete.

A crash or a bad input therefore never leaves a half-written artifact behind.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def atomic_path(final: Path | str) -> Iterator[Path]:
    """Yield a temporary path beside `final`: it replaces `final` on success, is removed on error.

    Works for files and directories alike: the caller creates whatever it needs at the
    yielded path.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    for stale in final.parent.glob(f".{final.name}.tmp-*"):  # left by a killed run
        _remove(stale)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if not tmp.exists():
        raise RuntimeError(f"{final}: the stage wrote nothing at its temporary path")
    _remove(final)
    os.replace(tmp, final)


@contextlib.contextmanager
def output_root(root: Path | str) -> Iterator[Path]:
    """Create the output folder `root` if needed; remove it again if a failed stage left it empty.

    Finished per-item outputs inside it are kept (they are complete and let a rerun resume).
    """
    root = Path(root)
    created = not root.exists()
    root.mkdir(parents=True, exist_ok=True)
    try:
        yield root
    except BaseException:
        if created and not any(root.iterdir()):
            root.rmdir()
        raise


def prune_stale(out: Path, keep: set[str], suffixes: tuple[str, ...] = (".zarr",)) -> list[str]:
    """Remove finished per-scene outputs (`<scene><suffix>`, files or folders) of scenes not in
    `keep`: DVC `persist` outputs outlive the scenes they were made for."""
    gone = set()
    for path in sorted(out.iterdir()):
        if path.suffix in suffixes and not path.name.startswith(".") and path.stem not in keep:
            _remove(path)
            gone.add(path.stem)
    return sorted(gone)
