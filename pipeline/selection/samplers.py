"""Which K Gaussians (or 2D tokens) become the LLM's visual tokens (docs/selection.md).

K = min(n_blocks, floor(N / 729)) x 729: whole blocks of 729 tokens, one per `<image>`
placeholder (44 x 729 = 32,076 in the paper). Every sampler returns `(ids, scores)`:
int64 [K] row ids and float32 [K] scores, sorted by descending score (ties by id), which
is the order handed to the LLM unless `spatial_order` rearranges it.

| sampler | picks | score |
|---|---|---|
| entropy | top K by the Shannon entropy of softmax(decode(code)) over D | the entropy (nats) |
| | (`precision: released`: the released fp16 arithmetic, NaN rows first) | (NaN allowed) |
| fps | farthest point sampling on the centres | 1 - rank / K in the FPS order |
| random | uniform without replacement | 1 - rank / K in the draw order |
| density | drawn in proportion to 1 / mean 10-NN distance, without replacement | the density |
| frames | the 729 tokens of n_blocks uniformly spaced frames | 1 - rank / K (frame, token) |

So for fps, random and frames "by score" means in selection order: FPS coarse to fine,
the random draw order, frames in time order.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import fpsample
import numpy as np
import torch
from scipy.spatial import cKDTree

from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.core.errors import InputError
from pipeline.core.progress import console

MORTON_BITS = 21  # per axis: 3 x 21 = 63 bits fit one uint64
PRECISIONS = ("fp32", "released")  # the entropy's arithmetic

Selection = tuple[np.ndarray, np.ndarray]  # ids int64 [K], scores float32 [K]
Decoder = Callable[[torch.Tensor], torch.Tensor]  # codes [n, C] -> tokens [n, D]


def budget(n: int, n_blocks: int, where: Path | str) -> int:
    """K = min(n_blocks, floor(n / 729)) x 729; fewer than 729 candidates is bad input."""
    if n < TOKENS_PER_BLOCK:
        raise InputError(
            where, f"only {n} Gaussians, fewer than one block of {TOKENS_PER_BLOCK} tokens"
        )
    return min(n_blocks, n // TOKENS_PER_BLOCK) * TOKENS_PER_BLOCK


def by_score(ids: np.ndarray, scores: np.ndarray) -> Selection:
    """`(ids, scores)` sorted by descending score, ties by ascending id."""
    ids, scores = np.asarray(ids, np.int64), np.asarray(scores, np.float32)
    order = np.lexsort((ids, -scores))
    return ids[order], scores[order]


def rank_scores(k: int) -> np.ndarray:
    """1 - rank / k for ranks 0..k-1: descending, so that score order is selection order."""
    return (1.0 - np.arange(k) / k).astype(np.float32)


@torch.inference_mode()
def entropies(codes: np.ndarray, decode: Decoder, chunk: int) -> np.ndarray:
    """H(softmax(decode(code))) in nats per row, float32 [N]; NaN where the decoding is not
    finite. Decoded `chunk` rows at a time, so memory stays at chunk x D."""
    out = np.empty(len(codes), np.float32)
    for start in range(0, len(codes), chunk):
        tokens = decode(torch.tensor(codes[start : start + chunk])).float()  # copies: read-only ok
        log_p = torch.log_softmax(tokens, dim=-1)
        h = -(log_p.exp() * log_p).sum(dim=-1)
        h[~torch.isfinite(tokens).all(dim=-1)] = float("nan")
        out[start : start + len(h)] = h.cpu().numpy()
    return out


@torch.inference_mode()
def released_entropies(codes: np.ndarray, decode: Decoder, chunk: int):
    """The released entropy, op by op in float16: tokens = decode(code).half(),
    p = softmax(tokens) (float16 out), H = -sum(p * log(p + 1e-8)) (every op float16; the
    1e-8 rounds to 0 there, so a probability that underflowed to 0 gives 0 * -inf = NaN).
    Returns H float16 [N] (a tensor, for `torch.topk`) and whether each row's float16 tokens
    are finite, bool [N] (a decoded value beyond 65504 is Inf in float16)."""
    h = torch.empty(len(codes), dtype=torch.float16)
    finite = np.empty(len(codes), bool)
    for start in range(0, len(codes), chunk):
        tokens = decode(torch.tensor(codes[start : start + chunk])).half()
        p = torch.softmax(tokens, dim=1)
        rows = slice(start, start + len(tokens))
        h[rows] = (-torch.sum(p * torch.log(p + 1e-8), dim=1)).cpu()
        finite[rows] = torch.isfinite(tokens).all(dim=1).cpu().numpy()
    return h, finite


def entropy(
    codes: np.ndarray,
    decode: Decoder,
    n_blocks: int,
    where: Path | str,
    chunk: int = 8192,
    precision: str = "fp32",
) -> Selection:
    """The paper's sampler: the K Gaussians whose decoded D-dim tokens have the highest
    softmax entropy. Rows whose decoding has a NaN or Inf are dropped (with a count), as the
    released code does. `fp32`: the exact entropy (no 1e-8 inside the log), ranked by
    descending value, ties by id. `released`: `released_entropies`, ranked by `torch.topk`,
    which puts NaN first, so rows with an underflowed probability are picked first."""
    if precision == "released":
        h16, finite = released_entropies(codes, decode, chunk)
    else:
        h = entropies(codes, decode, chunk)
        finite = np.isfinite(h)
    kept = np.flatnonzero(finite)
    if len(kept) < len(codes):
        console.print(
            f"{where}: dropped {len(codes) - len(kept)} Gaussians whose decoded code is not "
            "finite" + (" in float16" if precision == "released" else ""),
            highlight=False,
        )
    k = budget(len(kept), n_blocks, where)
    if precision == "released":
        top = torch.topk(h16[torch.from_numpy(kept)], k, largest=True, sorted=True)
        nan = int(torch.isnan(h16[torch.from_numpy(kept)]).sum())
        console.print(
            f"{where}: {nan} of {len(kept)} Gaussians have a NaN float16 entropy "
            f"({nan / len(kept):.2%}), ranked first",
            highlight=False,
        )
        return kept[top.indices.numpy()], top.values.float().numpy()
    top = kept[np.argpartition(-h[kept], k - 1)[:k]] if k < len(kept) else kept
    return by_score(top, h[top])


def fps(
    means: np.ndarray,
    n_blocks: int,
    rng: np.random.Generator,
    where: Path | str,
    height: int = 7,
) -> Selection:
    """Farthest point sampling on the centres: fpsample's bucket method (QuickFPS, KD-tree of
    height `height`, 2**height points a bucket; within 0.2 % of exact FPS's coverage).

    Seeding: the start is drawn from `rng` and passed as a Python int, because `start_idx=None`
    makes fpsample draw from the global np.random. Gotcha: in the bucket methods `start_idx`
    indexes the KD-tree's reordered points, so the first id returned is generally not
    `start_idx`; the result is still deterministic for a fixed `start_idx`. With fewer
    distinct centres than K it repeats ids; repeats are replaced by unpicked rows in a
    seeded random order.
    """
    k = budget(len(means), n_blocks, where)
    start = int(rng.integers(len(means)))
    picked = fpsample.bucket_fps_kdline_sampling(
        np.ascontiguousarray(means, np.float32), k, h=height, start_idx=start
    ).astype(np.int64)
    _, first = np.unique(picked, return_index=True)
    ids = picked[np.sort(first)]
    if len(ids) < k:
        rest = np.setdiff1d(np.arange(len(means)), ids)
        ids = np.concatenate([ids, rng.permutation(rest)[: k - len(ids)]])
    return ids, rank_scores(k)


def random(n: int, n_blocks: int, rng: np.random.Generator, where: Path | str) -> Selection:
    """K of the n rows, uniformly without replacement, in draw order."""
    k = budget(n, n_blocks, where)
    return rng.choice(n, size=k, replace=False).astype(np.int64), rank_scores(k)


def densities(means: np.ndarray, neighbours: int = 10) -> np.ndarray:
    """1 / (mean distance to the `neighbours` nearest other centres + 1e-6), float32 [N]."""
    distances, _ = cKDTree(means).query(means, k=neighbours + 1, workers=-1)
    return (1.0 / (distances[:, 1:].mean(axis=1) + 1e-6)).astype(np.float32)


def density(
    means: np.ndarray,
    n_blocks: int,
    rng: np.random.Generator,
    where: Path | str,
    neighbours: int = 10,
) -> Selection:
    """K rows drawn in proportion to their density without replacement (the released code's
    `torch.multinomial`), here by exponential keys: the K smallest E_i / w_i, E_i ~ Exp(1),
    are a draw of K without replacement with weights w (Efraimidis-Spirakis)."""
    k = budget(len(means), n_blocks, where)
    weights = densities(means, neighbours)
    keys = rng.exponential(size=len(means)) / weights
    ids = np.argpartition(keys, k - 1)[:k] if k < len(means) else np.arange(len(means))
    return by_score(ids, weights[ids])


def frames(n_frames: int, n_blocks: int, where: Path | str) -> Selection:
    """The 2D baseline: every token of min(n_blocks, F) frames spaced uniformly over the F
    frames of the token store (block centres, floor((i + 1/2) F / b)); ids = frame index x
    729 + token index, in (frame, token) order."""
    k = budget(n_frames * TOKENS_PER_BLOCK, n_blocks, where)
    blocks = k // TOKENS_PER_BLOCK
    picked = (2 * np.arange(blocks) + 1) * n_frames // (2 * blocks)
    ids = (picked[:, None] * TOKENS_PER_BLOCK + np.arange(TOKENS_PER_BLOCK)).reshape(-1)
    return ids.astype(np.int64), rank_scores(k)


def morton_codes(points: np.ndarray) -> np.ndarray:
    """Z-order codes (uint64) of 3D points quantised to 2**21 cells a side of their box."""
    low, high = points.min(axis=0), points.max(axis=0)
    cells = (1 << MORTON_BITS) - 1
    scaled = (points - low) / np.where(high > low, high - low, 1.0) * cells
    code = np.zeros(len(points), np.uint64)
    for axis in range(3):
        v = scaled[:, axis].astype(np.uint64)
        for shift, mask in (
            (32, 0x1F00000000FFFF),
            (16, 0x1F0000FF0000FF),
            (8, 0x100F00F00F00F00F),
            (4, 0x10C30C30C30C30C3),
            (2, 0x1249249249249249),
        ):  # spread the 21 bits to every third bit
            v = (v | (v << np.uint64(shift))) & np.uint64(mask)
        code |= v << np.uint64(axis)
    return code


def spatial_order(selection: Selection, means: np.ndarray) -> Selection:
    """The selection reordered along a Z-order (Morton) curve through the selected centres
    (`means` of all rows), so that neighbouring tokens are near in space; ties keep the
    score order."""
    ids, scores = selection
    order = np.lexsort((np.arange(len(ids)), morton_codes(means[ids].astype(np.float64))))
    return ids[order], scores[order]
