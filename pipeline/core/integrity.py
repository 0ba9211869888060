"""Completeness and content checks of finished outputs: what `is_done` and the readers trust.

A zarr store is complete when every array its manifest lists (the group attribute
`manifest`: name -> shape and chunk shape, written with the stamp) is there with that
shape, and every chunk of every array is on disk. Presence only: the bytes of a chunk are
verified when it is read (every chunk carries a CRC32C), not here, so that a rerun's
"already done" check costs a directory walk, not a read of the whole store.

A Parquet table is whole when its row count and the SHA-256 of each column's values
equal what its writer recorded in the file metadata (`rows`, `content_sha256`).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.fingerprint import fingerprint

MANIFEST_KEY = "manifest"
ROWS_KEY = "rows"
DIGESTS_KEY = "content_sha256"


def zarr_manifest(group: Any) -> dict[str, dict[str, list[int]]]:
    """Array name -> {shape, chunks} of every array in an open zarr group."""
    return {
        name: {"shape": list(array.shape), "chunks": list(array.chunks)}
        for name, array in sorted(group.arrays())
    }


def missing_chunk(path: Path, name: str, array: Any) -> str | None:
    """The key of the first chunk of `array` (member `name` of the store at `path`) that has
    no file on disk, or None when all are there."""
    grid = [math.ceil(s / c) for s, c in zip(array.shape, array.chunks, strict=True)]
    for coords in np.ndindex(*grid):
        key = array.metadata.encode_chunk_key(coords)
        if not (path / name / key).is_file():
            return key
    return None


def zarr_problem(path: Path | str, group: Any = None) -> str | None:
    """What makes the zarr store at `path` incomplete (a missing array, shape or chunk), or
    None when it is complete. `group` is the store already opened, if it is."""
    import zarr

    path = Path(path)
    if group is None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                group = zarr.open_group(path, mode="r")
        except (FileNotFoundError, zarr.errors.GroupNotFoundError, ValueError) as err:
            return f"not a readable zarr group ({err.__class__.__name__})"
    arrays = dict(group.arrays())
    for name, spec in dict(group.attrs.get(MANIFEST_KEY) or {}).items():
        if name not in arrays:
            return f"array '{name}' is missing"
        array = arrays[name]
        found = {"shape": list(array.shape), "chunks": list(array.chunks)}
        if found != spec:
            return f"array '{name}' is {found}, its manifest says {spec}"
    for name, array in sorted(arrays.items()):
        key = missing_chunk(path, name, array)
        if key is not None:
            return f"array '{name}' lacks chunk {key} (deleted or never written)"
    return None


def column_sha256(column: Any) -> str:
    """SHA-256 of one Arrow column's values (dtype, shape and bytes of its numpy form); a
    fixed-size-list column is hashed as its [rows, size] value matrix."""
    import pyarrow as pa

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if pa.types.is_fixed_size_list(array.type):
        values = array.flatten().to_numpy(zero_copy_only=False)
        values = values.reshape(len(array), array.type.list_size)
    else:
        values = array.to_numpy(zero_copy_only=False)
    return fingerprint(np.ascontiguousarray(values))


def content_metadata(table: Any) -> dict[str, str]:
    """The metadata pairs that let a reader verify `table`: row count and column digests."""
    digests = {name: column_sha256(table.column(name)) for name in table.column_names}
    return {ROWS_KEY: str(table.num_rows), DIGESTS_KEY: json.dumps(digests, sort_keys=True)}


def table_problem(table: Any, metadata: dict[str, str], columns: Iterable[str]) -> str | None:
    """What disagrees between a read `table` (holding `columns`) and the row count and
    digests in the file's `metadata`, or None when they agree."""
    if ROWS_KEY not in metadata or DIGESTS_KEY not in metadata:
        return "no row count or content hash in its metadata (not written by this pipeline)"
    if str(table.num_rows) != metadata[ROWS_KEY]:
        return f"{table.num_rows} rows, its metadata records {metadata[ROWS_KEY]} (damaged)"
    try:
        digests = json.loads(metadata[DIGESTS_KEY])
    except json.JSONDecodeError:
        return "its content hash metadata is not valid JSON (damaged)"
    for name in columns:
        if column_sha256(table.column(name)) != digests.get(name):
            return f"column {name} does not match its content hash (damaged)"
    return None


def parquet_problem(path: Path | str) -> str | None:
    """What makes the Parquet file at `path` unreadable or damaged, or None when every column
    matches the row count and digests recorded in its metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        return f"not a readable Parquet file ({err.__class__.__name__})"
    metadata = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    return table_problem(table, metadata, table.column_names)
