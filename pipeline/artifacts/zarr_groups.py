"""Opening the zarr v3 groups that hold the per-scene artifacts (views, tokens, targets)."""

from __future__ import annotations

from pathlib import Path

import zarr

from pipeline.core.errors import InputError


def open_store(
    path: Path | str, kind: str, required: tuple[str, ...]
) -> tuple[zarr.Group, dict[str, zarr.Array]]:
    """A zarr group opened read-only, with its arrays by name; a missing group or a missing
    `required` array is a one-line `InputError` naming the store (`kind`: "token store"...)."""
    path = Path(path)
    try:
        group = zarr.open_group(path, mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError) as err:
        raise InputError(path, f"not a {kind} (no zarr group here)") from err
    members = dict(group.arrays())
    for name in required:
        if name not in members:
            raise InputError(path, f"{kind} lacks the array '{name}'")
    return group, members
