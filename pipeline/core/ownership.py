"""What kind of output sits at a path: so that a command replaces only what this project made.

Every writer names the `OutputKind` it writes (`atomic_path(final, kind)`). A path that does
not exist, an empty folder or an empty file may be written; a path that holds an output of
that kind, recognised by its stamp or marker, is replaced; anything else (a user's folder or
file, an output of another kind) is a one-line error and is left untouched. Recognition
reads only a header, a stamp or a folder listing, never the whole output.

Replacing an output of the right kind that a user may still want (a trained model replaced
by `import-checkpoint`, a params file) is the caller's decision, behind an explicit flag and
with `keep_backup`, which renames the old one aside under a number never used before.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from pipeline.core.errors import InputError

HEAD_BYTES = 4096  # of a text output: enough for its heading or its JSON keys
JSON_MAX_BYTES = 64 << 20  # a JSON output larger than this is not one of ours


@dataclasses.dataclass(frozen=True)
class OutputKind:
    """An output kind: its name in words, and how to recognise one already at a path."""

    what: str
    recognises: Callable[[Path], bool]

    def check(self, path: Path) -> None:
        """A one-line `InputError` unless `path` may be written as this kind."""
        if not os.path.lexists(path) or _empty(path) or self.recognises(path):
            return
        found = "folder" if path.is_dir() else "file"
        raise InputError(
            path,
            f"a {found} that is not {self.what} made by splattalk is there; it is left as it "
            "is (remove it or choose another path)",
        )


def _empty(path: Path) -> bool:
    if path.is_symlink():
        return False
    if path.is_dir():
        return not any(path.iterdir())
    return path.is_file() and path.stat().st_size == 0


def _entries(path: Path) -> list[str]:
    """The names in folder `path`, hidden ones (locks, temporaries) left out."""
    return [p.name for p in path.iterdir() if not p.name.startswith(".")]


def folder_of(what: str, patterns: Iterable[str], required: str | None = None) -> OutputKind:
    """A folder whose every visible entry matches one of `patterns` (fnmatch), holding
    `required` when given: the layout of a model folder or a folder of metrics files."""
    patterns = tuple(patterns)

    def recognises(path: Path) -> bool:
        if not path.is_dir() or path.is_symlink():
            return False
        names = _entries(path)
        if required is not None and required not in names:
            return False
        return all(any(fnmatch.fnmatchcase(n, p) for p in patterns) for n in names)

    return OutputKind(what, recognises)


def _head(path: Path) -> bytes:
    with path.open("rb") as stream:
        return stream.read(HEAD_BYTES)


def json_with(what: str, *keys: str) -> OutputKind:
    """A JSON file holding an object with every one of `keys` at its top level."""

    def recognises(path: Path) -> bool:
        if not path.is_file() or path.is_symlink() or path.stat().st_size > JSON_MAX_BYTES:
            return False
        try:
            value = json.loads(path.read_bytes())
        except (ValueError, RecursionError):
            return False
        return isinstance(value, dict) and all(k in value for k in keys)

    return OutputKind(what, recognises)


def text_starting(what: str, prefix: bytes) -> OutputKind:
    """A file whose bytes begin with `prefix` (a report's heading, a file format's magic)."""

    def recognises(path: Path) -> bool:
        return path.is_file() and not path.is_symlink() and _head(path).startswith(prefix)

    return OutputKind(what, recognises)


def stamped(what: str) -> OutputKind:
    """An output stamped with a fingerprint (zarr store, Parquet, PLY, PNG, answers file)."""
    from pipeline.core.fingerprint import read_stamp

    def recognises(path: Path) -> bool:
        return not path.is_symlink() and read_stamp(path) is not None

    return OutputKind(what, recognises)


def either(first: OutputKind, second: OutputKind) -> OutputKind:
    """`first` or `second` (a model folder or its disabled marker folder)."""
    return OutputKind(
        f"{first.what} or {second.what}",
        lambda path: first.recognises(path) or second.recognises(path),
    )


# The kinds shared by several writers; a writer with an output of its own defines its kind
# beside it.
DISABLED = folder_of("a disabled stage's marker folder", ["disabled.json"], "disabled.json")
STORE = stamped("a zarr store")
STAMPED_FILE = stamped("a stamped output file")
FRESH = OutputKind("an output", lambda path: False)  # only a new path (inside a new folder)


def _safetensors(path: Path) -> bool:
    """The safetensors layout: an 8-byte header length, then a JSON header object."""
    head = _head(path) if path.is_file() and not path.is_symlink() else b""
    return len(head) > 9 and head[8:9] == b"{"


SAFETENSORS = OutputKind("a safetensors weights file", _safetensors)


def distinct_outputs(*paths: Path | str | None) -> None:
    """A one-line error when two outputs of one command are the same path or one lies
    inside the other (`--out-splat X --out-ae X` would keep only the second)."""
    given = [Path(p) for p in paths if p is not None]
    resolved = [p.resolve() for p in given]
    for i, a in enumerate(resolved):
        for j in range(i + 1, len(resolved)):
            b = resolved[j]
            if a == b or a.is_relative_to(b) or b.is_relative_to(a):
                raise InputError(
                    given[j], f"is the same path as, or nested with, the output {given[i]}"
                )


def keep_backup(path: Path) -> Path:
    """Rename the output at `path` aside as `<name>.bak<N>`, N the first number free (a
    backup is never overwritten), and return where it went."""
    path = Path(path)
    n = 1
    while os.path.lexists(backup := path.with_name(f"{path.name}.bak{n}")):
        n += 1
    os.rename(path, backup)
    return backup
