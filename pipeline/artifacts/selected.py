"""The selection `data/selected/<scene>.parquet`: which rows the LLM sees, in which order.

Columns `gaussian_id` int64 (row of `data/gaussians/<scene>.parquet`; for the `frames`
baseline, frame index x 729 + token index into `data/tokens/<scene>.zarr`), `rank` int32
(position in the order handed to the LLM; rows are stored in rank order) and `score`
float32 (the sampler's); file metadata `sampler`, `n_blocks` (= K / 729), `k`, `order`,
`scene_id` and the resume `fingerprint`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.artifacts.tables import metadata_of, read_verified
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.core.errors import InputError
from pipeline.core.params import load_top_level, param

SAMPLERS = ("entropy", "fps", "random", "density", "frames")  # the `sampler` metadata values
DEFAULT_SAMPLER = "entropy"  # the paper's
FRAMES = "frames"  # the 2D baseline: ids index the token store, not the Gaussians


def selection_table(ids: np.ndarray, scores: np.ndarray, metadata: dict[str, str]) -> pa.Table:
    """The `selected` table of ranked `ids` with their `scores`: rows in rank order."""
    schema = pa.schema(
        [
            pa.field("gaussian_id", pa.int64(), nullable=False),
            pa.field("rank", pa.int32(), nullable=False),
            pa.field("score", pa.float32(), nullable=False),
        ],
        metadata=metadata,
    )
    columns = [ids, np.arange(len(ids), dtype=np.int32), scores]
    return pa.Table.from_arrays([pa.array(c) for c in columns], schema=schema)


@dataclasses.dataclass(frozen=True)
class Selected:
    """`data/selected/<scene>.parquet`: ids in the order handed to the LLM, and metadata."""

    path: Path
    ids: np.ndarray  # int64 [N]
    sampler: str
    n_blocks: int


def read_selected(path: Path) -> Selected:
    """The selected rows of one scene, checked: N = n_blocks x 729 distinct ids, sorted by
    `rank`, the columns matching their content hashes."""
    if not path.is_file():
        raise InputError(path, "no selected tokens for this scene (run select-tokens first)")
    table = read_verified(path, ["gaussian_id", "rank"], "selected-tokens file")
    meta = metadata_of(table.schema, path)
    if "sampler" not in meta:
        raise InputError(path, "selected-tokens metadata lacks 'sampler'")
    ids = table.column("gaussian_id").to_numpy().astype(np.int64)
    ranks = table.column("rank").to_numpy()
    n_blocks = n_blocks_of(meta, path)
    if len(ids) != n_blocks * TOKENS_PER_BLOCK:
        raise InputError(
            path, f"{len(ids)} rows, but n_blocks {n_blocks} needs {n_blocks * TOKENS_PER_BLOCK}"
        )
    if not np.array_equal(ranks, np.sort(ranks)):
        raise InputError(path, "rows are not in rank order")
    _check_distinct(ids, path)
    return Selected(path, ids, meta["sampler"], n_blocks)


def n_blocks_of(meta: dict[str, str], path: Path) -> int:
    """The `n_blocks` of a selection's metadata: a positive integer, else a one-line error."""
    value = meta.get("n_blocks")
    if value is None:
        raise InputError(path, "selected-tokens metadata lacks 'n_blocks'")
    if not (value.isascii() and value.isdigit() and int(value) > 0):
        raise InputError(path, f"selected-tokens metadata n_blocks {value!r} is not an integer > 0")
    return int(value)


def _check_distinct(ids: np.ndarray, path: Path) -> None:
    """A one-line error for an id selected twice: every sampler picks each row at most once,
    so copies are damage (the LLM would see one Gaussian many times)."""
    unique, counts = np.unique(ids, return_counts=True)
    if len(unique) < len(ids):
        worst = int(np.argmax(counts))
        raise InputError(
            path, f"gaussian_id {unique[worst]} is selected {counts[worst]} times (ids must differ)"
        )


@dataclasses.dataclass
class SamplerParam:
    """The top-level `sampler` key of params.yaml."""

    sampler: str = param(DEFAULT_SAMPLER, choices=SAMPLERS)


def read_sampler(params_file: Path, override: str | None = None) -> str:
    """The top-level `sampler` of the params file, checked (entropy, the paper's, if it has
    none), or the CLI's `--sampler` `override`, checked the same way."""
    overrides = {"sampler": override}
    return load_top_level(SamplerParam, Path(params_file), overrides).sampler
