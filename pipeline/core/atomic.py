"""Atomic, owned outputs: write into a hidden temporary sibling, rename into place when complete.

A crash or a bad input therefore never leaves a half-written artifact behind. Each output has
one writer at a time: `atomic_path` holds an exclusive lock on `.<name>.lock` beside it while
writing, so a second run into the same folder fails at once (or waits, `LOCK_WAIT_ENV`)
instead of deleting the first run's temporary path; leftovers of a killed run are removed by
the next writer, which holds the lock and so knows their owner is gone.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import fcntl
import os
import secrets
import shutil
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from pipeline.core.errors import InputError
from pipeline.core.ownership import STAMPED_FILE, OutputKind, keep_backup
from pipeline.core.progress import console

LOCK_WAIT_ENV = "SPLATTALK_LOCK_WAIT"  # seconds to wait for another run's lock (default 0)
# Errors of the storage itself: raised without a file name by a write, they are about the
# output being written, so `atomic_path` names it (as it does for errors on its temporary path).
STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG, errno.EIO}


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def lock_wait() -> float:
    """Seconds a writer waits for an output another run is writing (`SPLATTALK_LOCK_WAIT`)."""
    value = os.environ.get(LOCK_WAIT_ENV, "0")
    try:
        seconds = float(value)
    except ValueError:
        seconds = -1.0
    if not seconds >= 0:  # also NaN
        raise InputError(LOCK_WAIT_ENV, f"must be a number of seconds >= 0, not {value!r}")
    return seconds


def _flock(fd: int, wait: float) -> bool:
    """Take the exclusive lock on `fd`, polling for up to `wait` seconds; False if still held."""
    deadline = time.monotonic() + wait
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)


def _is_same_file(fd: int, path: Path) -> bool:
    try:
        return os.path.samestat(os.fstat(fd), path.stat())
    except FileNotFoundError:
        return False


@contextlib.contextmanager
def output_lock(final: Path) -> Iterator[None]:
    """Hold the exclusive lock of output `final`, `.<name>.lock` beside it, holding our pid.

    Another holder is a one-line error naming `final` and its pid (after `lock_wait()`
    seconds). The lock file is removed on release (so no lock is left inside a DVC output
    or shows in `git status`); a waiter that then finds its file replaced locks the new one.
    """
    path = final.with_name(f".{final.name}.lock")
    wait = lock_wait()
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:  # a read-only folder or mount: name the output, not its lock
            raise OSError(err.errno, err.strerror, str(final)) from err
        try:
            if not _flock(fd, wait):
                owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                raise InputError(final, f"another run is writing it (pid {owner})")
        except BaseException:
            os.close(fd)
            raise
        if _is_same_file(fd, path):
            break
        os.close(fd)  # its holder released and removed it while we waited
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        path.unlink(missing_ok=True)  # still held: a waiter on this file sees it is gone
        os.close(fd)


def settle_async_writes() -> None:
    """Wait for the tasks now on zarr's background I/O loop to end.

    zarr v3 writes an array's chunks as concurrent tasks on its own event loop (one
    `asyncio.gather`); when one fails (ENOSPC, say) the call raises at once while the others
    are still writing, and they would recreate a temporary folder after its removal. A call
    that succeeded has no task left. Nothing to do if zarr is not loaded.
    """
    sync = sys.modules.get("zarr.core.sync")
    loop = getattr(sync, "loop", [None])[0]
    if loop is None or loop.is_closed() or not loop.is_running():
        return

    async def others_done() -> None:
        me = asyncio.current_task()
        if pending := [t for t in asyncio.all_tasks() if t is not me and not t.done()]:
            await asyncio.wait(pending)

    asyncio.run_coroutine_threadsafe(others_done(), loop).result()


def _named(err: OSError, tmp: Path, final: Path) -> OSError:
    """`err` about `final` when it was about the (removed) temporary path, or a storage error
    that came without a file name; else `err` itself."""
    inside = err.filename is not None and str(err.filename).startswith(str(tmp))
    if inside or (err.filename is None and err.errno in STORAGE_ERRNOS):
        return OSError(err.errno, err.strerror or os.strerror(err.errno or 0), str(final))
    return err


@contextlib.contextmanager
def atomic_path(
    final: Path | str, kind: OutputKind, backups: list[Path] | None = None
) -> Iterator[Path]:
    """Yield a temporary path beside `final`: it replaces `final` on success, is removed on error.

    Works for files and directories alike: the caller creates whatever it needs at the
    yielded path. `final` must be new, empty, or an output of `kind` (`core.ownership`):
    anything else is a one-line error before anything is written, and nothing is touched.
    The temporary name `.<name>.tmp-<pid>-<token>` says whose it is; older ones are removed
    only under the output's lock, when their writer is gone. The old output is renamed
    aside before the new one takes its place, and removed only after; given a `backups`
    list, it is kept instead as `<name>.bak<N>` (`ownership.keep_backup`), appended to it.
    """
    final = Path(final)
    kind.check(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    with output_lock(final):
        for stale in final.parent.glob(f".{final.name}.tmp-*"):  # left by a killed run
            _remove(stale)
        tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
        try:
            yield tmp
        except BaseException as err:
            settle_async_writes()
            _remove(tmp)
            if isinstance(err, OSError) and (named := _named(err, tmp, final)) is not err:
                raise named from err
            raise
        if not tmp.exists():
            raise RuntimeError(f"{final}: the stage wrote nothing at its temporary path")
        kind.check(final)  # what the run found may have been replaced while it worked
        old = tmp.with_name(tmp.name + ".old")
        if os.path.lexists(final) and backups is not None:
            backups.append(keep_backup(final))
        elif os.path.lexists(final):
            os.rename(final, old)
        os.replace(tmp, final)
        if os.path.lexists(old):
            _remove(old)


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
            with contextlib.suppress(OSError):  # another rank (torchrun) wrote into it since
                root.rmdir()
        raise


def prune_stale(
    outs: Sequence[Path],
    keep: set[str],
    suffixes: tuple[str, ...],
    what: str,
    prune: bool = False,
) -> list[str]:
    """The scenes (sorted) with finished outputs (`<scene><suffix>`) in `outs` but not in
    `keep`, and one line saying so. DVC `persist` outputs outlive the scenes they were made
    for; only with `prune` (`--prune`) are these removed, each under its lock: by default a
    run deletes nothing it was not asked to. Only stamped outputs count: a user's file
    with the same suffix is neither listed nor removed."""
    stale = [
        path
        for out in outs
        for path in sorted(Path(out).iterdir())
        if path.suffix in suffixes and not path.name.startswith(".") and path.stem not in keep
        and STAMPED_FILE.recognises(path)  # a file of the user's is never pruned
    ]
    scenes = sorted({path.stem for path in stale})
    if prune:
        for path in stale:
            with output_lock(path):
                _remove(path)
    if scenes:
        done = "removed" if prune else "kept"
        hint = "" if prune else " (--prune removes them)"
        console.print(
            f"{done} the {what} of {len(scenes)} scene(s) absent from the inputs{hint}",
            highlight=False,
        )
    return scenes
