"""`splattalk profile NAME`: make `params.yaml` the complete params file `profiles/NAME.yaml`.

A profile is a whole params file (`demo`: the synthetic demo; `paper`: the paper's setting on
the user's ScanNet scenes and benchmark files; `paper-0.5b`: the same with the 0.5B model on
one GPU). Switching copies it byte for byte, atomically, so switching back to `demo` leaves
`params.yaml` exactly as committed and `dvc repro` up to date. A `params.yaml` whose content is
in no profile holds edits of the user's: it is replaced only with `force`, and then kept
beside it as `params.yaml.bak`. Not a DAG stage.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.params import read_yaml

PROFILES = Path("profiles")
BACKUP_SUFFIX = ".bak"


def profile_names(profiles: Path) -> list[str]:
    """The profiles of folder `profiles` (`<name>.yaml`), sorted."""
    return sorted(p.stem for p in Path(profiles).glob("*.yaml"))


def matching_profile(text: bytes, profiles: Path) -> str | None:
    """The name of the profile whose bytes are `text`, if any."""
    for name in profile_names(profiles):
        if (Path(profiles) / f"{name}.yaml").read_bytes() == text:
            return name
    return None


def run(
    name: str, profiles: Path = PROFILES, out: Path = Path("params.yaml"), force: bool = False
) -> str:
    """Write profile `name` to `out`; returns the one line that says what was done."""
    source = Path(profiles) / f"{name}.yaml"
    if not source.is_file():
        known = ", ".join(profile_names(profiles)) or "none"
        raise InputError(source, f"no such profile (profiles: {known})")
    read_yaml(source)  # a params file: a YAML mapping of sections
    text = source.read_bytes()
    out = Path(out)
    before = matching_profile(out.read_bytes(), profiles) if out.is_file() else None
    if out.is_file() and before == name:
        return f"profile: {out} is already {source}"
    kept = ""
    if out.is_file() and before is None:
        if not force:
            raise InputError(
                out,
                "has edits that are in no profile (save them as "
                f"{profiles}/<name>.yaml, or pass --force to replace it)",
            )
        backup = out.with_name(out.name + BACKUP_SUFFIX)
        with atomic_path(backup) as tmp:
            tmp.write_bytes(out.read_bytes())
        kept = f"; its edits kept in {backup}"
    with atomic_path(out) as tmp:
        tmp.write_bytes(text)
    was = f" (was {Path(profiles) / before}.yaml)" if before else kept
    return f"profile: {out} is now {source}{was}"
