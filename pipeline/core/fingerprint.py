"""Content identities and the "already done" stamp of per-scene outputs, in one place.

A stage that skips finished work computes the `fingerprint` of everything an output is made
from (params, the identities of its inputs, model weights) and stamps the output with it;
a rerun skips the output when its stamp equals the fingerprint it would write now.

Each artifact format carries the stamp where it has room for one:

| output | where the stamp lives |
|---|---|
| `<scene>.zarr` store | the group attribute `fingerprint` (with `manifest`, `stamp_store`) |
| `<scene>.parquet` table | the file metadata key `fingerprint` |
| `<scene>.ply` | the header comment `fingerprint <stamp>` |
| `<scene>.png` preview | the PNG text chunk `fingerprint` |
| any other file (answers) | a sidecar `.<stem>.fingerprint` beside it |

`is_done` also asks that the output's bytes be the ones its writer wrote
(`pipeline.core.integrity`): a zarr store has its manifest, every array and chunk of it,
and every chunk matches its CRC32C; a Parquet file's columns match the row count and
content hashes in its metadata; a PLY's length and SHA-256 match its header; a PNG's chunk
CRCs hold; a sidecar-stamped file has the line count and SHA-256 its sidecar records. A
damaged output is therefore not done, and a rerun rebuilds it.

`identity(path)` is what downstream fingerprints use for an input: its stamp when a stage
made it, else a hash of its content.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

STAMP_KEY = "fingerprint"


def fingerprint(*parts: Any) -> str:
    """SHA-256 over JSON-able parts and numpy arrays (dtype, shape and bytes), in order."""
    digest = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            digest.update(f"{part.dtype}{part.shape}".encode())
            digest.update(np.ascontiguousarray(part).tobytes())
        else:
            digest.update(json.dumps(part, sort_keys=True, default=str).encode())
        digest.update(b"\x00")
    return digest.hexdigest()


def file_sha256(path: Path | str) -> str:
    """SHA-256 of a file's bytes (hex), read in blocks."""
    with Path(path).open("rb") as stream:
        return hashlib.file_digest(stream, "sha256").hexdigest()


def tree_sha256(root: Path | str) -> str:
    """`sha256:<hex>` over a folder's files (names relative to it, then each file's SHA-256),
    hidden files and folders left out: the identity of a model directory or a zarr store,
    independent of where it lies."""
    root = Path(root)
    digest = hashlib.sha256()
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = file.relative_to(root).as_posix()
        if any(part.startswith(".") for part in rel.split("/")):
            continue
        digest.update(rel.encode() + b"\0")
        digest.update(bytes.fromhex(file_sha256(file)))
    return f"sha256:{digest.hexdigest()}"


def sidecar(path: Path | str) -> Path:
    """The stamp file of an output with no room for metadata: `.<stem>.fingerprint` beside it
    (`scanqa.jsonl` -> `.scanqa.fingerprint`)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{STAMP_KEY}")


def write_sidecar(path: Path | str, stamp: str) -> None:
    """Stamp `path` (a finished file) through its sidecar: the stamp, then the file's line
    count and SHA-256 (`integrity.lines_digest`), which `is_done` checks."""
    from pipeline.core.integrity import lines_digest

    sidecar(path).write_text(f"{stamp}\n{lines_digest(path)}\n")


def sidecar_problem(path: Path) -> str | None:
    """What differs between a sidecar-stamped file and its sidecar's line count and digest."""
    from pipeline.core.integrity import lines_digest

    recorded = sidecar(path).read_text(errors="replace").splitlines()[1:2]
    if not recorded:
        return "its sidecar records no line count and content hash"
    found = lines_digest(path)
    if recorded[0] != found:
        lines, expected = found.split()[0], recorded[0].split()[0]
        return f"{lines} lines, its sidecar records {expected}, or other bytes (damaged)"
    return None


def read_stamp(path: Path | str) -> str | None:
    """The stamp of a finished output at `path`, or None (absent, unreadable, never stamped)."""
    path = Path(path)
    if path.is_dir():
        return _zarr_stamp(path)
    if not path.is_file():
        return None
    if path.suffix == ".parquet":
        return _parquet_stamp(path)
    if path.suffix == ".png":
        return _png_stamp(path)
    if path.suffix == ".ply":
        return _ply_stamp(path)
    stamp = sidecar(path)
    if not stamp.is_file():
        return None
    lines = stamp.read_text(errors="replace").splitlines()
    return (lines[0].strip() or None) if lines else None


def is_done(path: Path | str, expected: str) -> bool:
    """A finished output stamped with `expected` is already at `path`, and its bytes are
    the ones written (`damage`)."""
    path = Path(path)
    return read_stamp(path) == expected and damage(path) is None


def damage(path: Path | str) -> str | None:
    """What is damaged in the stamped output at `path` (module docstring), or None."""
    from pipeline.core import integrity

    path = Path(path)
    if path.is_dir():
        return integrity.zarr_problem(path, verify=True)
    checks = {".parquet": integrity.parquet_problem, ".ply": integrity.ply_problem,
              ".png": integrity.png_problem}  # fmt: skip
    return checks.get(path.suffix, sidecar_problem)(path)


def stamp_store(path: Path | str, stamp: str) -> None:
    """Stamp a finished zarr store, last: the `fingerprint` attribute and the `manifest` of
    its arrays (shapes and chunk shapes) that `is_done` checks the chunks on disk against."""
    import zarr

    from pipeline.core.integrity import MANIFEST_KEY, zarr_manifest

    group = zarr.open_group(path, mode="r+")
    group.attrs.update({MANIFEST_KEY: zarr_manifest(group), STAMP_KEY: stamp})


def ply_comment(stamp: str) -> str:
    """The PLY header comment that stamps a `.ply` file (`read_stamp` reads it back)."""
    return f"{STAMP_KEY} {stamp}"


def identity(path: Path | str) -> str:
    """What a downstream fingerprint records of an input: its stamp when a stage wrote it,
    else a hash of its content (a file's SHA-256, a folder's `tree_sha256`)."""
    path = Path(path)
    stamp = read_stamp(path)
    if stamp:
        return stamp
    return tree_sha256(path) if path.is_dir() else file_sha256(path)


def _zarr_stamp(path: Path) -> str | None:
    import zarr

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            value = zarr.open_group(path, mode="r").attrs.get(STAMP_KEY)
    except (FileNotFoundError, zarr.errors.GroupNotFoundError, ValueError):
        return None
    return str(value) if value else None


def _parquet_stamp(path: Path) -> str | None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        metadata = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid):
        return None
    value = metadata.get(STAMP_KEY.encode())
    return value.decode() if value else None


def _png_stamp(path: Path) -> str | None:
    from PIL import Image

    try:
        with Image.open(path) as image:
            return getattr(image, "text", {}).get(STAMP_KEY)
    except (OSError, SyntaxError):
        return None


def _ply_stamp(path: Path) -> str | None:
    prefix = f"comment {STAMP_KEY} ".encode()
    with path.open("rb") as stream:
        for line in stream:
            if line.startswith(prefix):
                return line[len(prefix) :].strip().decode(errors="replace") or None
            if line.strip() == b"end_header" or not line.endswith(b"\n"):
                return None
    return None
