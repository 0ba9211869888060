"""Completeness and content checks of finished outputs: what `is_done` and the readers trust.

A zarr store is complete when every array its manifest lists (the group attribute
`manifest`: name -> shape, chunk and shard shape, written with the stamp) is there with that
shape, and every chunk of every array is on disk: a file per chunk of an unsharded array; for
a sharded one, every shard file, with an index (its tail: offset and size of each inner
chunk, then their CRC32C) that passes its CRC and marks no inner chunk empty. Opening an
input checks that much (a stat per chunk, a read of each shard's index). It is intact when,
besides, every chunk's bytes match the CRC32C its writer appended: `is_done` asks for that
(`verify`), so a rerun rebuilds a store with flipped bytes instead of calling it done. That
reads every chunk once, at disk speed.

A Parquet table is whole when its row count and the SHA-256 of each column's values
equal what its writer recorded in the file metadata (`rows`, `content_sha256`). A PLY is
whole when its length is what its header describes and its body's SHA-256 is the one in
its header comment `content_sha256`; a PNG when every chunk's CRC holds and it decodes; a
file stamped through a sidecar (answers) when its line count and SHA-256 are the sidecar's.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.fingerprint import fingerprint

MANIFEST_KEY = "manifest"
ROWS_KEY = "rows"
DIGESTS_KEY = "content_sha256"
EMPTY = 2**64 - 1  # offset and size of an inner chunk a shard index marks as not written


def _layout(array: Any) -> dict[str, list[int]]:
    """The shape and chunk shape of an array, and its shard shape when it is sharded."""
    layout = {"shape": list(array.shape), "chunks": list(array.chunks)}
    return layout | ({"shards": list(array.shards)} if array.shards else {})


def zarr_manifest(group: Any) -> dict[str, dict[str, list[int]]]:
    """Array name -> {shape, chunks[, shards]} of every array in an open zarr group."""
    return {name: _layout(array) for name, array in sorted(group.arrays())}


def _stored(array: Any) -> list[tuple[tuple[int, ...], str]]:
    """(grid coordinates, key) of every file `array` stores its data in: a chunk each, or,
    sharded, a shard each."""
    outer = array.shards or array.chunks
    grid = [math.ceil(s / c) for s, c in zip(array.shape, outer, strict=True)]
    return [(coords, array.metadata.encode_chunk_key(coords)) for coords in np.ndindex(*grid)]


def missing_chunk(path: Path, name: str, array: Any) -> str | None:
    """The key of the first chunk of `array` (member `name` of the store at `path`) that has
    no file on disk, or None when all are there."""
    for _, key in _stored(array):
        if not (path / name / key).is_file():
            return key
    return None


def _has_crc32c(array: Any) -> bool:
    """Whether the last codec of `array` (of its inner chunks, sharded) appends a CRC32C to
    each chunk (ours all do)."""
    from zarr.codecs import Crc32cCodec, ShardingCodec

    codecs = getattr(array.metadata, "codecs", ())
    if codecs and isinstance(codecs[0], ShardingCodec):
        codecs = codecs[0].codecs
    return bool(codecs) and isinstance(codecs[-1], Crc32cCodec)


def _crc_ok(data: bytes) -> bool:
    """Whether `data` ends with the CRC32C of the bytes before it."""
    import google_crc32c

    return len(data) >= 4 and google_crc32c.value(data[:-4]) == int.from_bytes(data[-4:], "little")


def _inner(array: Any, coords: tuple[int, ...]) -> np.ndarray:
    """Which inner chunks (in the shard index's C order) of shard `coords` of `array` lie in
    the array (an edge shard's others are never written)."""
    per = np.array(array.shards) // np.array(array.chunks)
    first = np.array(coords) * np.array(array.shards)
    offsets = np.indices(per).reshape(len(per), -1) * np.array(array.chunks)[:, None]
    return np.all(first[:, None] + offsets < np.array(array.shape)[:, None], axis=0)


def shard_index(file: Path, n_chunks: int, data: bytes | None = None) -> np.ndarray | None:
    """The (offset, nbytes) pairs [n_chunks, 2] of a shard file's index, read from its tail
    (zarr's default: little-endian uint64 pairs, then their CRC32C; `data`: the file's bytes
    when read already), or None when that CRC fails or an entry points past the chunk data."""
    size = 16 * n_chunks + 4
    if data is None:
        with file.open("rb") as stream:
            length = stream.seek(0, 2)
            stream.seek(max(0, length - size))
            tail = stream.read()
    else:
        length, tail = len(data), data[-size:]
    if len(tail) < size or not _crc_ok(tail):
        return None
    index = np.frombuffer(tail[:-4], "<u8").reshape(n_chunks, 2)
    written = index[:, 0] != EMPTY
    if np.any(index[written, 0] + index[written, 1] > length - size):
        return None
    return index


FAULTS = {
    "missing": "is missing (deleted or never written)",
    "empty": "is marked empty in its shard's index (never written)",
    "crc": "fails its CRC32C checksum (damaged)",
}


def _shard_faults(path: Path, name: str, array: Any, verify: bool) -> Iterator[tuple[str, str]]:
    """(where, fault) of the sharded `array` (member `name` of the store at `path`), shard by
    shard: `shard <key>` missing, `shard <key> index` failing its CRC32C (a truncated or
    damaged file), `shard <key> inner chunk <i>` empty and, with `verify`, failing its CRC32C.
    A fault of a shard's file or index ends that shard's checks."""
    for coords, key in _stored(array):
        file = path / name / key
        if not file.is_file():
            yield f"shard {key}", "missing"
            continue
        inner = _inner(array, coords)
        data = file.read_bytes() if verify else None
        index = shard_index(file, len(inner), data)
        if index is None:
            yield f"shard {key} index", "crc"
            continue
        written = np.any(index != EMPTY, axis=1)
        for i in np.flatnonzero(inner & ~written):
            yield f"shard {key} inner chunk {i}", "empty"
        for i in np.flatnonzero(inner & written) if data is not None else ():
            offset, nbytes = index[i].tolist()
            if not _crc_ok(data[offset : offset + nbytes]):
                yield f"shard {key} inner chunk {i}", "crc"


def bad_checksum(path: Path, name: str, array: Any) -> str | None:
    """Where `array` (member `name` of the store at `path`) first fails a CRC32C: `chunk
    <key>`, or, sharded, `shard <key> index` or `shard <key> inner chunk <i>`; None when
    every checksum of the chunks on disk matches."""
    if array.shards:
        faults = _shard_faults(path, name, array, verify=True)
        return next((where for where, fault in faults if fault == "crc"), None)
    for _, key in _stored(array):
        file = path / name / key
        if file.is_file() and not _crc_ok(file.read_bytes()):
            return f"chunk {key}"
    return None


def zarr_problem(path: Path | str, group: Any = None, verify: bool = False) -> str | None:
    """What makes the zarr store at `path` incomplete (a missing array, shape, chunk or shard,
    a shard index that fails its CRC32C or lacks an inner chunk), or, with `verify`, damaged
    (no manifest, a chunk whose bytes fail their CRC32C); None when it is neither. `group`
    is the store already opened, if it is."""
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
    manifest = group.attrs.get(MANIFEST_KEY)
    if verify and not isinstance(manifest, dict):
        return "it has no manifest of its arrays (never finished, or its attributes were edited)"
    for name, spec in dict(manifest or {}).items():
        if name not in arrays:
            return f"array '{name}' is missing"
        found = _layout(arrays[name])
        if found != spec:
            return f"array '{name}' is {found}, its manifest says {spec}"
    for name, array in sorted(arrays.items()):
        if array.shards:
            first = next(_shard_faults(path, name, array, verify and _has_crc32c(array)), None)
            if first is not None:
                return f"array '{name}' {first[0]} {FAULTS[first[1]]}"
            continue
        key = missing_chunk(path, name, array)
        if key is not None:
            return f"array '{name}' lacks chunk {key} (deleted or never written)"
        key = bad_checksum(path, name, array) if verify and _has_crc32c(array) else None
        if key is not None:
            return f"array '{name}' {key} fails its CRC32C checksum (damaged)"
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
    except (json.JSONDecodeError, RecursionError):
        return "its content hash metadata is not valid JSON (damaged)"
    if not isinstance(digests, dict):
        return "its content hash metadata is not a mapping (damaged)"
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


PLY_HEADER_MAX = 1 << 16
PLY_SIZES = {b"float": 4, b"float32": 4, b"double": 8, b"uchar": 1, b"uint8": 1, b"int": 4,
             b"int32": 4, b"uint": 4, b"uint32": 4, b"short": 2, b"ushort": 2}  # fmt: skip


def ply_header(path: Path) -> tuple[list[bytes], int] | None:
    """The header lines of the PLY at `path` (`end_header` excluded) and the body's offset,
    or None when the file has no complete header in its first `PLY_HEADER_MAX` bytes."""
    with path.open("rb") as stream:
        head = stream.read(PLY_HEADER_MAX)
    end = head.find(b"\nend_header\n")
    if not head.startswith(b"ply\n") or end < 0:
        return None
    return head[:end].split(b"\n"), end + len(b"\nend_header\n")


def ply_problem(path: Path | str) -> str | None:
    """What makes our binary PLY at `path` damaged (a garbled header, a length that is not
    the header's vertex count times its row size, a body whose SHA-256 differs from the
    header's `content_sha256` comment), or None when it is whole."""
    path = Path(path)
    parsed = ply_header(path)
    if parsed is None:
        return "no complete PLY header (damaged)"
    lines, offset = parsed
    count, row, digest = None, 0, None
    for line in lines:
        words = line.split()
        if words[:2] == [b"element", b"vertex"] and len(words) == 3 and words[2].isdigit():
            count = int(words[2])
        elif words[:1] == [b"property"] and len(words) == 3 and words[1] in PLY_SIZES:
            row += PLY_SIZES[words[1]]
        elif words[:2] == [b"comment", DIGESTS_KEY.encode()] and len(words) == 3:
            digest = words[2].decode(errors="replace")
    if count is None or digest is None:
        return "its header lacks the vertex count or the content hash (not written by splattalk)"
    size = path.stat().st_size - offset
    if size != count * row:
        return f"{size} bytes after the header, {count} vertices need {count * row} (damaged)"
    with path.open("rb") as stream:
        stream.seek(offset)
        if hashlib.file_digest(stream, "sha256").hexdigest() != digest:
            return "its vertex data does not match its content hash (damaged)"
    return None


def png_problem(path: Path | str) -> str | None:
    """What makes the PNG at `path` damaged (a chunk failing its CRC, a truncated or
    undecodable image), or None."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            image.verify()
        with Image.open(path) as image:
            image.load()
    except (OSError, SyntaxError, ValueError) as err:
        return f"not a whole PNG image ({err.__class__.__name__}, damaged)"
    return None


def lines_digest(path: Path | str) -> str:
    """`<line count> <SHA-256>` of a text file: what its sidecar records of it."""
    data = Path(path).read_bytes()
    lines = data.count(b"\n")
    return f"{lines} {hashlib.sha256(data).hexdigest()}"
