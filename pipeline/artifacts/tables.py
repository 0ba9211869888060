"""The pipeline's Parquet files (Gaussians, selected rows): one writer, one verified reader.

The writer fixes the options (same table, same bytes) and records the row count and the
SHA-256 of each column's values in the file metadata (`pipeline.core.integrity`); the
reader checks the columns it reads against them, so flipped bytes in a file are a one-line
error, not silently changed values. Writers write at the path given: the stage makes the
file atomic (`core.atomic.atomic_path`), with its paired files where it has some.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.core.errors import InputError, first_line
from pipeline.core.integrity import content_metadata, table_problem
from pipeline.core.text import decode_utf8

# Parquet writer options, fixed so that the same table gives the same bytes. zstd(1) with
# byte-stream-split takes ~16 % off float32 codes (benchmarks/select_tokens.py); floats gain
# nothing from dictionaries.
WRITE_OPTIONS = {
    "compression": "zstd",
    "compression_level": 1,
    "use_dictionary": False,
    "use_byte_stream_split": True,
}


def write_table(path: Path | str, table: pa.Table) -> None:
    """Write `table` at `path` with the fixed options, its row count and column hashes added
    to its metadata (its folder is created if needed)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    metadata = {**(table.schema.metadata or {}), **_encode(content_metadata(table))}
    pq.write_table(table.replace_schema_metadata(metadata), path, **WRITE_OPTIONS)


def _encode(pairs: dict[str, str]) -> dict[bytes, bytes]:
    return {k.encode(): v.encode() for k, v in pairs.items()}


def metadata_of(schema: pa.Schema, path: Path) -> dict[str, str]:
    """The key-value metadata of the schema of the file at `path` as strings (Arrow's own
    schema entry left out); bytes that are not UTF-8 are a one-line error naming the file."""
    pairs = [(k, v) for k, v in (schema.metadata or {}).items() if k != b"ARROW:schema"]
    try:
        return {decode_utf8(k, path): decode_utf8(v, path) for k, v in pairs}
    except InputError as err:
        raise InputError(path, f"its metadata is {err.problem}") from err


def read_schema(path: Path, what: str) -> pa.Schema:
    """The schema of the Parquet file at `path`; a one-line `InputError` if it is not one."""
    try:
        return pq.read_schema(path)
    except (OSError, pa.ArrowException) as err:
        raise InputError(path, f"not a readable {what} ({err.__class__.__name__})") from err


def read_verified(path: Path, columns: Sequence[str], what: str) -> pa.Table:
    """`columns` of the Parquet file at `path`, checked against the row count and content
    hashes in its metadata; a missing column, an unreadable or a damaged file is a one-line
    `InputError` (`what`: "Gaussians file"...)."""
    missing = [c for c in columns if c not in read_schema(path, what).names]
    if missing:
        raise InputError(path, f"not a {what}: no column(s) {', '.join(missing)}")
    try:
        table = pq.read_table(path, columns=list(columns))
    except (OSError, pa.ArrowException) as err:
        problem = first_line(err)
        raise InputError(path, f"damaged {what} ({problem})") from err
    problem = table_problem(table, metadata_of(table.schema, path), columns)
    if problem is not None:
        raise InputError(path, problem)
    return table
