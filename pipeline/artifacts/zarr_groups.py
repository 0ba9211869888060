"""Writing and opening the zarr v3 groups that hold the per-scene artifacts (views, tokens,
targets), so that a damaged store is a one-line error, never data read as fill values.

Every array is written with a CRC32C of each chunk after its compressor (flipped bytes fail
the read) and with every chunk on disk, even one that equals the fill value (a missing
chunk is therefore damage, not a zero frame). Per-frame image arrays (`create_frames`) hold
a chunk a frame inside at most `MAX_SHARDS` shard files, each written whole by one write
(`FrameWriter`), so a scene is a few files, not a few per frame. Opening a store checks
that all chunks are there (`pipeline.core.integrity`: the shard indexes); `read` turns a
chunk that fails its checksum into an `InputError` naming the store, the array and the
chunk (and shard).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import EllipsisType
from typing import Any

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec

from pipeline.core.errors import InputError, first_line
from pipeline.core.integrity import bad_checksum, zarr_problem
from pipeline.core.text import read_json

DEFAULT = "auto"  # zarr's default compressor for the dtype (Zstd level 0 for numbers)
MAX_SHARDS = 16  # shard files per per-frame array


def create_array(
    group: zarr.Group,
    name: str,
    shape: tuple[int, ...],
    dtype: Any,
    chunks: tuple[int, ...] | None = None,
    compressors: Any = DEFAULT,
    shards: tuple[int, ...] | None = None,
) -> zarr.Array:
    """A new array in `group` whose chunks carry a CRC32C and are all written.

    `compressors`: a codec, a list of codecs, None (no compression) or `DEFAULT`. With
    `shards`, the chunks are the inner chunks of shard files of that shape (zarr's default
    shard index: offsets and sizes, then their own CRC32C, at the file's end).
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
        shards=shards,
        compressors=[*codecs, Crc32cCodec()],
        config={"write_empty_chunks": True},
    )


def shard_frames(n_frames: int, batch: int = 1) -> int:
    """Frames per shard of a per-frame array of `n_frames` written `batch` frames at a time:
    the fewest multiple of `batch` that keeps the array within `MAX_SHARDS` shards."""
    per_shard = max(1, math.ceil(n_frames / MAX_SHARDS))
    return batch * math.ceil(per_shard / batch)


class FrameWriter:
    """Rows of a sharded per-frame array, written in order (from row 0) by slices of any size:
    rows are held until their shard is complete and each shard is written in one write, so
    no shard is ever read back and rewritten."""

    def __init__(self, array: zarr.Array) -> None:
        self.array = array
        self.shape = array.shape
        self._held: list[np.ndarray] = []
        self._start = 0  # first row held, not yet written
        self._next = 0  # first row not yet given

    def __getitem__(self, selection: Any) -> np.ndarray:
        return self.array[selection]

    def __setitem__(self, key: int | slice | EllipsisType, value: Any) -> None:
        """`writer[start:stop] = rows` (or `[row]`, `[...]`), from the first row not yet given."""
        n = self.shape[0]
        start, stop = (0, n) if key is Ellipsis else (
            (key, key + 1) if isinstance(key, int) else key.indices(n)[:2]
        )  # fmt: skip
        if start != self._next or stop > n:
            raise ValueError(f"rows must be given in order: expected row {self._next}, got {key}")
        rows = np.broadcast_to(np.asarray(value, self.array.dtype), (stop - start, *self.shape[1:]))
        self._held.append(rows)
        self._next = stop
        size = self.array.shards[0]
        while self._start < self._next:
            end = min((self._start // size + 1) * size, n)
            if self._next < end:
                return
            held = np.concatenate(self._held) if len(self._held) > 1 else self._held[0]
            self.array[self._start : end] = held[: end - self._start]
            self._held, self._start = [held[end - self._start :]], end


def create_frames(
    group: zarr.Group,
    name: str,
    shape: tuple[int, ...],
    dtype: Any,
    batch: int = 1,
    compressors: Any = DEFAULT,
) -> FrameWriter:
    """A new per-frame array [F, ...] (a chunk a frame, `shard_frames(F, batch)` frames a
    shard file), to be filled in row order through the returned `FrameWriter`."""
    frame = (1, *shape[1:])
    shards = (shard_frames(shape[0], batch), *shape[1:])
    return FrameWriter(create_array(group, name, shape, dtype, frame, compressors, shards))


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
    """`array[selection]` (`array.oindex[selection]` if `orthogonal`) as numpy; a chunk (or
    shard index) that fails its checksum is a one-line `InputError` naming `store`, the
    array and the chunk (and shard), one that does not decode names `store` and the array."""
    try:
        return np.asarray(array.oindex[selection] if orthogonal else array[selection])
    except (ValueError, RuntimeError, OSError) as err:
        name = array.basename
        key = bad_checksum(Path(store), name, array) if store else None
        if key is not None:  # zarr's own message holds the two checksums as raw bytes
            problem = f"array '{name}' {key} fails its CRC32C checksum (damaged)"
            raise InputError(store, problem) from err
        where = Path(store) / name if store else Path(name)
        raise InputError(where, f"damaged chunk data ({first_line(err)})") from err
