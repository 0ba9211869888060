"""The token store `data/tokens/<scene>.zarr` (DESIGN.md): codecs, writing, checked reading.

tokens float16 [F, 729, D] chunked by frame   frame_ids int64 [F]
attrs: model (hub id or path as given), revision, vision_feature_layer, grid [27, 27],
       vision_feature_select_strategy, hidden_size, dtype (of the forward pass),
       scene_id, fingerprint (resume identity), version
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from pipeline.errors import InputError

STORE_VERSION = 1
CODECS = ("none", "zstd", "blosc-zstd", "blosc-lz4")


def compressors(codec: str, level: int) -> Any:
    """zarr v3 `compressors=` for a codec name: none | zstd | blosc-zstd | blosc-lz4.

    Blosc is zarr's native `BloscCodec`, which infers the 2-byte typesize for the shuffle
    (numcodecs' Blosc wrapper loses it and shuffles bytes, notes/stack.md §6).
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
) -> zarr.Array:
    """A new token store group at `path`; returns the empty `tokens` array to fill."""
    group = zarr.open_group(path, mode="w", zarr_format=3)
    ids = group.create_array(
        "frame_ids", shape=frame_ids.shape, dtype="int64", chunks=(max(1, len(frame_ids)),)
    )
    ids[...] = frame_ids
    tokens = group.create_array(
        "tokens",
        shape=(n_frames, tokens_per_frame, dim),
        dtype="float16",
        chunks=(1, tokens_per_frame, dim),
        compressors=compressors(codec, level),
    )
    group.attrs.update({**attrs, "version": STORE_VERSION})
    return tokens


def store_fingerprint(path: Path) -> str | None:
    """The `fingerprint` attribute of a finished store at `path`, or None."""
    if not path.is_dir():
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return zarr.open_group(path, mode="r").attrs.get("fingerprint")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError, ValueError):
        return None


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


def open_tokens(path: Path | str, dim: int | None = None, model: str | None = None) -> TokenStore:
    """Open `<scene>.zarr` read-only; one-line `InputError` on a wrong layout, D or model.

    `dim` / `model` are what the downstream stage expects (its autoencoder's D, the VLM it
    will feed); each is checked when given.
    """
    path = Path(path)
    group, members = open_store(path, "token store", ("tokens", "frame_ids"))
    tokens, ids = members["tokens"], members["frame_ids"]
    if str(tokens.dtype) != "float16" or tokens.ndim != 3:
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
    return TokenStore(path, tokens, ids[...], attrs)
