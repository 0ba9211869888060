"""Token stores `data/tokens/<scene>.zarr` and random token batches drawn across them.

A store (`pipeline.zarr_store`) holds `tokens` float16 [F, T, D] chunked one frame per
chunk (T = 27 x 27 = 729), `frame_ids` int64 [F] and attrs `model`, `revision`,
`vision_feature_layer`, `grid`. At the paper's scale the stores total 261 GB, so nothing
here reads a whole store: the loader reads whole frames (one chunk each) a few at a time,
in a random order of (scene, frame) pairs, and shuffles tokens within a buffer of a few
frames.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.errors import InputError
from pipeline.zarr_store import TokenStore, open_tokens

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
    try:
        tokens = np.asarray(store.tokens[frames])
    except (RuntimeError, ValueError, OSError) as err:  # a truncated or garbled chunk
        raise InputError(store.path / "tokens", f"frames {frames}: unreadable ({err})") from err
    if (tokens.view(np.uint16) & 0x7FFF).max() >= 0x7C00:  # exponent all ones: inf or NaN
        raise InputError(store.path / "tokens", f"frames {frames}: non-finite tokens")
    return tokens


def _open(path: Path) -> TokenStore:
    """`open_tokens`, with a garbled zarr.json also reported as bad input."""
    try:
        store = open_tokens(path)
    except ValueError as err:
        raise InputError(path, f"not a readable token store ({err.__class__.__name__})") from err
    if store.tokens.shape[0] < 1:
        raise InputError(path / "tokens", "token store holds no frames")
    frame_grid(store)
    return store


def read_split(path: Path) -> list[str]:
    """Scene ids from a ScanNet split file: one per line; blank lines and `#` comments skipped."""
    if not path.is_file():
        raise InputError(path, "split file not found")
    lines = (line.split("#", 1)[0].strip() for line in path.read_text().splitlines())
    scenes = [line for line in lines if line]
    if not scenes:
        raise InputError(path, "split file lists no scenes")
    return scenes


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


def count_tokens(stores: Sequence[TokenStore], pairs: np.ndarray) -> int:
    """Tokens in the frames that (store index, frame) `pairs` name."""
    return sum(int(stores[int(s)].tokens.shape[1]) for s in pairs[:, 0])


class TokenLoader:
    """Batches of tokens [B, D] (float16) from (store, frame) pairs, reading whole frames.

    Each epoch permutes the pairs with (seed, epoch) when `shuffle`, gives rank r every
    world-th pair, reads frames `buffer_frames` at a time with `workers` reader threads
    (a bounded look-ahead, so reading overlaps training), and shuffles the tokens of each
    buffer (plus the remainder of the last one). `equal_shards` drops the last few pairs
    so that every rank gets the same number of batches, which DDP needs.
    """

    def __init__(
        self,
        stores: Sequence[TokenStore],
        pairs: np.ndarray,
        batch_size: int,
        *,
        shuffle: bool,
        equal_shards: bool,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        buffer_frames: int = 8,
        workers: int = 2,
    ):
        if batch_size < 1 or buffer_frames < 1 or workers < 1:
            raise ValueError("batch_size, buffer_frames and workers must be at least 1")
        self.stores = list(stores)
        self.pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)  # (store index, frame)
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.equal_shards = equal_shards
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.buffer_frames = buffer_frames
        self.workers = workers

    def epoch_pairs(self, epoch: int) -> np.ndarray:
        """This rank's (store, frame) pairs for `epoch`, in reading order."""
        pairs = self.pairs
        if self.shuffle:
            pairs = pairs[np.random.default_rng([self.seed, epoch]).permutation(len(pairs))]
        if self.equal_shards:
            pairs = pairs[: len(pairs) - len(pairs) % self.world_size]
        return pairs[self.rank :: self.world_size]

    def tokens_per_epoch(self) -> int:
        """Tokens this rank yields in one epoch."""
        return count_tokens(self.stores, self.epoch_pairs(0))

    def frames(self, pairs: np.ndarray) -> Iterator[np.ndarray]:
        """Frames [T, D] of `pairs` in order, read by a thread pool a bounded distance ahead."""
        lookahead = self.buffer_frames + self.workers
        with ThreadPoolExecutor(self.workers) as pool:
            pending: deque[Future[np.ndarray]] = deque()
            for store, frame in pairs:
                pending.append(pool.submit(read_frames, self.stores[int(store)], int(frame)))
                if len(pending) >= lookahead:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()

    def batches(self, epoch: int = 0) -> Iterator[torch.Tensor]:
        """This rank's batches for `epoch`; the last one may be smaller than `batch_size`."""
        rng = np.random.default_rng([self.seed, epoch, self.rank, 1])
        pairs = self.epoch_pairs(epoch)
        frames = self.frames(pairs)
        rest = np.empty((0, self.stores[0].dim if self.stores else 0), np.float16)
        for start in range(0, len(pairs), self.buffer_frames):
            count = min(self.buffer_frames, len(pairs) - start)
            tokens = np.concatenate([rest, *(next(frames) for _ in range(count))])
            if self.shuffle:
                tokens = tokens[rng.permutation(len(tokens))]
            full = len(tokens) - len(tokens) % self.batch_size
            for first in range(0, full, self.batch_size):
                yield torch.from_numpy(tokens[first : first + self.batch_size])
            rest = tokens[full:]
        if len(rest):
            yield torch.from_numpy(rest)
