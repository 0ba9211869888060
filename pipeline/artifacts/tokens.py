"""The token store `data/tokens/<scene>.zarr` (docs/design.md): codecs, writing, reading.

tokens float16 [F, 729, D] a chunk a frame, in at most 16 shard files   frame_ids int64 [F]
attrs: model (hub id or path as given), revision, vision_feature_layer, grid [27, 27],
       vision_feature_select_strategy, hidden_size, dtype ("float16", the stored tokens'),
       compute_dtype (of the forward pass), scene_id, fingerprint (resume identity), version
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from pipeline.artifacts.zarr_groups import (
    FrameWriter,
    create_array,
    create_frames,
    open_store,
    read,
)
from pipeline.core.errors import InputError

STORE_VERSION = 2  # 2: tokens in shards of frames
TOKENS_PER_BLOCK = 729  # one 384x384 tile of LLaVA-OneVision: 27 x 27 tokens, one `<image>`
CODECS = ("none", "zstd", "blosc-zstd", "blosc-lz4")
TOKEN_DTYPE = "float16"  # what `tokens` holds, whatever dtype the VLM ran in


def compressors(codec: str, level: int) -> Any:
    """zarr v3 `compressors=` for a codec name: none | zstd | blosc-zstd | blosc-lz4.

    Blosc is zarr's native `BloscCodec`, which infers the 2-byte typesize for the shuffle
    (numcodecs' Blosc wrapper loses it and shuffles single bytes).
    """
    from zarr.codecs import BloscCodec, ZstdCodec

    if codec == "none":
        return None
    if codec == "zstd":
        return ZstdCodec(level=level)
    if codec in ("blosc-zstd", "blosc-lz4"):
        return BloscCodec(cname=codec.split("-")[1], clevel=level, shuffle="shuffle")
    raise ValueError(f"codec must be one of {', '.join(CODECS)}, not {codec!r}")


def create_tokens(
    path: Path,
    n_frames: int,
    tokens_per_frame: int,
    dim: int,
    frame_ids: np.ndarray,
    attrs: dict[str, Any],
    codec: str,
    level: int,
    batch: int = 1,
) -> FrameWriter:
    """A new token store group at `path`; returns the writer of the empty `tokens` array, to
    fill in frame order (`batch`: the frames of each write, whole shards are a multiple of
    it). Chunks carry a checksum after the codec (`zarr_groups.create_array`); stamp the
    store when full. The `dtype` attribute is set here to the array's, so that it cannot
    disagree."""
    group = zarr.open_group(path, mode="w", zarr_format=3)
    ids = create_array(group, "frame_ids", frame_ids.shape, "int64", (max(1, len(frame_ids)),))
    ids[...] = frame_ids
    shape = (n_frames, tokens_per_frame, dim)
    tokens = create_frames(group, "tokens", shape, TOKEN_DTYPE, batch, compressors(codec, level))
    group.attrs.update({**attrs, "dtype": TOKEN_DTYPE, "version": STORE_VERSION})
    return tokens


@dataclasses.dataclass
class TokenStore:
    """An opened, checked token store: arrays stay on disk until indexed."""

    path: Path
    tokens: zarr.Array  # float16 [F, T, D]
    frame_ids: np.ndarray  # int64 [F]
    attrs: dict[str, Any]

    @property
    def dim(self) -> int:
        return int(self.tokens.shape[2])

    @property
    def model(self) -> str:
        return str(self.attrs.get("model"))


def open_tokens(path: Path | str, dim: int | None = None, model: str | None = None) -> TokenStore:
    """Open `<scene>.zarr` read-only; one-line `InputError` on a wrong layout, D or model.

    `dim` / `model` are what the downstream stage expects (its autoencoder's D, the VLM it
    will feed); each is checked when given.
    """
    path = Path(path)
    group, members = open_store(path, "token store", ("tokens", "frame_ids"))
    tokens, ids = members["tokens"], members["frame_ids"]
    if str(tokens.dtype) != TOKEN_DTYPE or tokens.ndim != 3:
        raise InputError(
            path / "tokens",
            f"expected float16 [F, T, D], found {tokens.dtype} {list(tokens.shape)}",
        )
    if str(ids.dtype) != "int64" or tuple(ids.shape) != (tokens.shape[0],):
        raise InputError(
            path / "frame_ids",
            f"expected int64 [{tokens.shape[0]}], found {ids.dtype} {list(ids.shape)}",
        )
    attrs = dict(group.attrs)
    if dim is not None and tokens.shape[2] != dim:
        raise InputError(
            path,
            f"tokens have D = {tokens.shape[2]} but {dim} is expected "
            f"(model {attrs.get('model')!r})",
        )
    if model is not None and attrs.get("model") != model:
        raise InputError(path, f"tokens come from model {attrs.get('model')!r}, not {model!r}")
    return TokenStore(path, tokens, read(ids, store=path), attrs)


SOURCE_ATTRS = ("model", "revision", "vision_feature_layer")  # must agree across stores


def scene_id(store: TokenStore) -> str:
    """The scene a store belongs to: its folder name without `.zarr`."""
    return store.path.name.removesuffix(".zarr")


def frame_grid(store: TokenStore) -> tuple[int, int]:
    """The token grid (27, 27) of a store, checked against its T tokens per frame."""
    grid = store.attrs.get("grid")
    if not (isinstance(grid, list) and len(grid) == 2 and math.prod(grid) == store.tokens.shape[1]):
        raise InputError(
            store.path, f"attribute grid {grid} does not match {store.tokens.shape[1]} tokens"
        )
    return int(grid[0]), int(grid[1])


def token_source(store: TokenStore) -> dict[str, Any]:
    """The VLM a store's tokens came from (SOURCE_ATTRS)."""
    return {key: store.attrs.get(key) for key in SOURCE_ATTRS}


def read_frames(store: TokenStore, frames: int | slice) -> np.ndarray:
    """Tokens of one frame [T, D] or a run of frames [n, T, D], float16, checked finite.

    Non-finite tokens (float16 overflow at extraction) are an error here: they would turn
    the autoencoder's weights into NaN. Every frame is read in the first epoch, so a bad
    one stops training early.
    """
    tokens = read(store.tokens, frames, store.path)
    if (tokens.view(np.uint16) & 0x7FFF).max() >= 0x7C00:  # exponent all ones: inf or NaN
        raise InputError(store.path / "tokens", f"frames {frames}: non-finite tokens")
    return tokens


def _open(path: Path) -> TokenStore:
    """`open_tokens`, checked to hold frames and a grid that fits them."""
    store = open_tokens(path)
    if store.tokens.shape[0] < 1:
        raise InputError(path / "tokens", "token store holds no frames")
    frame_grid(store)
    return store


def open_token_stores(
    tokens_dir: Path, scene_ids: Sequence[str] | None = None, where: Path | None = None
) -> list[TokenStore]:
    """Every `<scene>.zarr` under `tokens_dir` (or just `scene_ids`, listed in `where`), sorted.

    All stores must share D and the VLM they came from: one autoencoder serves them all.
    """
    tokens_dir = Path(tokens_dir)
    if not tokens_dir.is_dir():
        raise InputError(tokens_dir, "token folder not found")
    if scene_ids is None:
        paths = sorted(p for p in tokens_dir.glob("*.zarr") if not p.name.startswith("."))
    else:
        paths = [tokens_dir / f"{scene}.zarr" for scene in sorted(set(scene_ids))]
        missing = [p.name for p in paths if not p.is_dir()]
        if missing:
            shown = ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else "")
            raise InputError(
                where or tokens_dir,
                f"{len(missing)} listed scene(s) lack a token store in {tokens_dir}: {shown}",
            )
    if not paths:
        raise InputError(tokens_dir, "no token stores (<scene>.zarr)")
    stores = [_open(p) for p in paths]
    first = stores[0]
    for store in stores[1:]:
        if store.dim != first.dim or frame_grid(store) != frame_grid(first):
            raise InputError(
                store.path,
                f"D={store.dim}, grid {list(frame_grid(store))} but {first.path.name} has "
                f"D={first.dim}, grid {list(frame_grid(first))}",
            )
        if token_source(store) != token_source(first):
            raise InputError(
                store.path,
                f"tokens from {token_source(store)}, but {first.path.name}'s are from "
                f"{token_source(first)}",
            )
    return stores
