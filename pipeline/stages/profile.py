"""`splattalk profile NAME`: make `params.yaml` the complete params file `profiles/NAME.yaml`.

A profile is a whole params file (`demo`: the synthetic demo; `paper`: the paper's setting on
the user's ScanNet scenes and benchmark files; `paper-0.5b`: the same with the 0.5B model on
one GPU). Switching copies it byte for byte, atomically, so switching back to `demo` leaves
`params.yaml` exactly as committed and `dvc repro` up to date.

NAME is a plain name (`PROFILE_NAME`, no `/` or `..`), and the whole profile is checked first
(`check`: every section through its stage's params dataclass, which pipeline/cli.py knows);
an invalid profile leaves `params.yaml` as it is. The file written must be a file path, never
a folder. What it holds decides what happens:

- the bytes of profile NAME: nothing to do;
- the values of a profile (the same YAML values in another layout, as `dvc exp run -S`
  rewrites it without comments): replaced, since no value is lost;
- anything else (edits of the user's, or a file that is no valid params file): replaced only
  with `force`, and then kept as `params.yaml.bak1`, `params.yaml.bak2`, ... (the first
  number free: `core.ownership.keep_backup`, so a backup is never overwritten).

Not a DAG stage.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import OutputKind
from pipeline.core.params import read_params, shown

PROFILES = Path("profiles")
PROFILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")  # and no ".."
# What `run` replaces: a regular file (whether its content may be replaced, it decides).
PARAMS_FILE = OutputKind("a params file", lambda path: path.is_file() and not path.is_symlink())


def profile_names(profiles: Path) -> list[str]:
    """The profiles of folder `profiles` (`<name>.yaml`), sorted."""
    return sorted(p.stem for p in Path(profiles).glob("*.yaml"))


def check_name(name: str) -> None:
    """A one-line error unless `name` is a plain profile name (so `../dvc` names no file
    outside the profiles folder)."""
    if not PROFILE_NAME.fullmatch(name) or ".." in name:
        raise InputError(
            "NAME",
            f"{shown(name)} is not a profile name (a letter or digit, then letters, digits, "
            "'_', '.' or '-'; no '..')",
        )


def _values(path: Path) -> dict[str, Any] | None:
    """The values of params file `path`; None when it is not a valid one."""
    try:
        return read_params(path).data
    except InputError:
        return None


def matching_profile(path: Path, profiles: Path) -> str | None:
    """The name of the first profile whose values are those of params file `path` (the same
    YAML values, whatever their layout and comments), if any."""
    values = _values(path)
    if values is None:
        return None
    for name in profile_names(profiles):
        if _values(Path(profiles) / f"{name}.yaml") == values:
            return name
    return None


def run(
    name: str,
    check: Callable[[Path], None],
    profiles: Path = PROFILES,
    out: Path = Path("params.yaml"),
    force: bool = False,
) -> str:
    """Write profile `name`, checked by `check` (a whole params file), to `out`; returns the
    one line that says what was done."""
    check_name(name)
    source = Path(profiles) / f"{name}.yaml"
    if not source.is_file():
        known = ", ".join(profile_names(profiles)) or "none"
        raise InputError(source, f"no such profile (profiles: {known})")
    check(source)
    text = source.read_bytes()
    out = Path(out)
    if out.is_dir():
        raise InputError(out, "is a folder, not a params file; it is left as it is")
    old = out.read_bytes() if out.is_file() else None
    if old == text:
        return f"profile: {out} is already {source}"
    before = None if old is None else matching_profile(out, profiles)
    if old is not None and before is None and not force:
        raise InputError(
            out,
            "has edits that are in no profile (save them as "
            f"{profiles}/<name>.yaml, or pass --force to replace it, keeping a backup)",
        )
    backups: list[Path] | None = [] if old is not None and before is None else None
    with atomic_path(out, PARAMS_FILE, backups) as tmp:
        tmp.write_bytes(text)
    if backups:
        return f"profile: {out} is now {source}; its edits kept in {backups[0]}"
    if before == name:
        return f"profile: {out} is now {source} (the same values: its layout and comments restored)"
    was = f" (was {Path(profiles) / before}.yaml)" if before else ""
    return f"profile: {out} is now {source}{was}"
