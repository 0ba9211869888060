"""Random batches of tokens drawn across many token stores, for training the autoencoder.

At the paper's scale the stores (`pipeline.artifacts.tokens`) total 261 GB, so nothing
here reads a whole store: the loader reads whole frames (one chunk each) a few at a time,
in a random order of (scene, frame) pairs, and shuffles tokens within a buffer of a few
frames.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import torch

from pipeline.artifacts.tokens import TokenStore, read_frames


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
