"""Writing and opening the zarr v3 groups that hold the per-scene artifacts (views, tokens,
targets), so that a damaged store is a one-line error, never data read as fill values.

Every array is written with a CRC32C of each chunk after its compressor (flipped bytes fail
the read) and with every chunk on disk, even one that equals the fill value (a missing
chunk is therefore damage, not a zero frame). Opening a store checks that all chunks are
there (`pipeline.core.integrity`); `read` turns a chunk that fails its checksum into an
`InputError` naming the store, the array and the chunk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from pipeline.core.errors import InputError, first_line
from pipeline.core.integrity import bad_checksum, zarr_problem
from pipeline.core.text import read_json

DEFAULT = "auto"  # zarr's default compressor for the dtype (Zstd level 0 for numbers)


def create_array(
    group: zarr.Group,
    name: str,
    shape: tuple[int, ...],
    dtype: Any,
    chunks: tuple[int, ...] | None = None,
    compressors: Any = DEFAULT,
) -> zarr.Array:
    """A new array in `group` whose chunks carry a CRC32C and are all written.

    `compressors`: a codec, a list of codecs, None (no compression) or `DEFAULT`.
    """
    if compressors == DEFAULT:
        from zarr.codecs import ZstdCodec

        codecs = [ZstdCodec(level=0)]
    elif compressors is None:
        codecs = []
    else:
        codecs = list(compressors) if isinstance(compressors, list | tuple) else [compressors]
    return group.create_array(
        name,
        shape=shape,
        dtype=dtype,
        chunks=chunks or shape,
        compressors=[*codecs, Crc32cCodec()],
        config={"write_empty_chunks": True},
    )


def _bad_metadata(path: Path) -> Path:
    """The `zarr.json` under the store at `path` that is not valid JSON (the group's own when
    none of its members' is)."""
    for meta in sorted(path.glob("*/zarr.json")):
        try:
            read_json(meta)
        except InputError:
            return meta
    return path / "zarr.json"


def open_store(
    path: Path | str, kind: str, required: tuple[str, ...]
) -> tuple[zarr.Group, dict[str, zarr.Array]]:
    """A zarr group opened read-only, with its arrays by name; a missing group, a garbled
    `zarr.json`, a missing `required` array or a missing chunk is a one-line `InputError`
    naming the store (`kind`: "token store"...)."""
    path = Path(path)
    try:
        group = zarr.open_group(path, mode="r")
        members = dict(group.arrays())
    except (FileNotFoundError, zarr.errors.GroupNotFoundError) as err:
        raise InputError(path, f"not a {kind} (no zarr group here)") from err
    except (ValueError, TypeError, KeyError, RecursionError) as err:  # JSON zarr cannot parse
        problem = "nested too deep to parse" if isinstance(err, RecursionError) else first_line(err)
        raise InputError(_bad_metadata(path), f"not valid zarr metadata ({problem})") from err
    for name in required:
        if name not in members:
            raise InputError(path, f"{kind} lacks the array '{name}'")
    problem = zarr_problem(path, group)
    if problem is not None:
        raise InputError(path, f"damaged {kind}: {problem}")
    return group, members


def read(
    array: zarr.Array, selection: Any = Ellipsis, store: Path | str = "", orthogonal: bool = False
) -> np.ndarray:
    """`array[selection]` (`array.oindex[selection]` if `orthogonal`) as numpy; a chunk that
    fails its checksum is a one-line `InputError` naming `store`, the array and the chunk,
    one that does not decode names `store` and the array."""
    try:
        return np.asarray(array.oindex[selection] if orthogonal else array[selection])
    except (ValueError, RuntimeError, OSError) as err:
        name = array.basename
        key = bad_checksum(Path(store), name, array) if store else None
        if key is not None:  # zarr's own message holds the two checksums as raw bytes
            problem = f"array '{name}' chunk {key} fails its CRC32C checksum (damaged)"
            raise InputError(store, problem) from err
        where = Path(store) / name if store else Path(name)
        raise InputError(where, f"damaged chunk data ({first_line(err)})") from err
