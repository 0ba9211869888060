"""Which K Gaussians (or 2D tokens) become the LLM's visual tokens (docs/selection.md).

K = min(n_blocks, floor(N / 729)) x 729: whole blocks of 729 tokens, one per `<image>`
placeholder (44 x 729 = 32,076 in the paper). Every sampler returns `(ids, scores)`:
int64 [K] row ids and float32 [K] scores, sorted by descending score (ties by id), which
is the order handed to the LLM unless `spatial_order` rearranges it (or, released-mode
switches, density in draw order).

Ranking rule (`ranked`, used wherever rows are sorted by score): descending score, NaN
above every number (where the released code's `torch.topk` puts it), ties by ascending row
index; -0.0 and 0.0 are equal. The same rows in the same order on CPU and CUDA.

| sampler | picks | score |
|---|---|---|
| entropy | top K by the Shannon entropy of softmax(decode(code)) over D | the entropy (nats) |
| | (`precision: released`: the released fp16 arithmetic, NaN rows first) | (NaN allowed) |
| fps | farthest point sampling on the centres | 1 - rank / K in the FPS order |
| random | uniform without replacement | 1 - rank / K in the draw order |
| density | drawn in proportion to 1 / mean 10-NN distance, without replacement | the density |
| | (`order: draw`: in draw order, as released) | |
| frames | the 729 tokens of n_blocks uniformly spaced frames | 1 - rank / K (frame, token) |
| | (`pick: random`: n_blocks frames of `torch.randperm`, as released) | |

So for fps, random and frames "by score" means in selection order: FPS coarse to fine,
the random draw order, frames in time order (or draw order).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import fpsample
import numpy as np
import torch
from scipy.spatial import cKDTree

from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.core.distributed import resolve_device
from pipeline.core.errors import InputError
from pipeline.core.progress import console

MORTON_BITS = 21  # per axis: 3 x 21 = 63 bits fit one uint64
PRECISIONS = ("fp32", "released")  # the entropy's arithmetic
DENSITY_ORDERS = ("score", "draw")  # density rows by descending density | in draw order
FRAME_PICKS = ("spaced", "random")  # the 2D baseline's frames: evenly spaced | torch.randperm

Selection = tuple[np.ndarray, np.ndarray]  # ids int64 [K], scores float32 [K]
Decoder = Callable[[torch.Tensor], torch.Tensor]  # codes [n, C] -> tokens [n, D]


def budget(n: int, n_blocks: int, where: Path | str) -> int:
    """K = min(n_blocks, floor(n / 729)) x 729; fewer than 729 candidates is bad input."""
    if n < TOKENS_PER_BLOCK:
        raise InputError(
            where, f"only {n} Gaussians, fewer than one block of {TOKENS_PER_BLOCK} tokens"
        )
    return min(n_blocks, n // TOKENS_PER_BLOCK) * TOKENS_PER_BLOCK


def ranked(scores: torch.Tensor | np.ndarray, device: torch.device | None = None) -> np.ndarray:
    """Row indices int64 [N] in the ranking rule's order (module docstring), computed on
    `device` (that of `scores` when None). Two stable sorts: by value with NaN as +inf, then
    NaN rows first; -0.0 becomes 0.0 first, since a radix sort (CUDA) orders them apart."""
    values = torch.as_tensor(scores).to(device)
    nan = torch.isnan(values)
    keys = torch.where(nan, torch.inf, values + 0.0)  # -0.0 + 0.0 = 0.0
    order = torch.sort(keys, descending=True, stable=True).indices
    order = order[torch.sort(nan[order].to(torch.uint8), descending=True, stable=True).indices]
    return order.cpu().numpy()


def by_score(ids: np.ndarray, scores: np.ndarray) -> Selection:
    """`(ids, scores)` by the ranking rule, ties by ascending id."""
    ids, scores = np.asarray(ids, np.int64), np.asarray(scores, np.float32)
    by_id = np.argsort(ids, kind="stable")
    order = by_id[ranked(scores[by_id])]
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
    device: torch.device | None = None,
) -> Selection:
    """The paper's sampler: the K Gaussians whose decoded D-dim tokens have the highest
    softmax entropy, by the ranking rule, ranked on `device` (None: CUDA when present, as
    the released code). Rows whose decoding has a NaN or Inf are dropped (with a count), as
    the released code does. `fp32`: the exact entropy (no 1e-8 inside the log).
    `released`: `released_entropies`, whose NaN rows (an underflowed probability) rank
    first, as under the released `torch.topk`."""
    if precision == "released":
        h, finite = released_entropies(codes, decode, chunk)
    else:
        exact = entropies(codes, decode, chunk)
        h, finite = torch.from_numpy(exact), np.isfinite(exact)
    kept = np.flatnonzero(finite)
    if len(kept) < len(codes):
        console.print(
            f"{where}: dropped {len(codes) - len(kept)} Gaussians whose decoded code is not "
            "finite" + (" in float16" if precision == "released" else ""),
            highlight=False,
        )
    k = budget(len(kept), n_blocks, where)
    scores = h[torch.from_numpy(kept)]
    if precision == "released":
        nan = int(torch.isnan(scores).sum())
        console.print(
            f"{where}: {nan} of {len(kept)} Gaussians have a NaN float16 entropy "
            f"({nan / len(kept):.2%}), ranked first",
            highlight=False,
        )
    top = ranked(scores, device or resolve_device("auto"))[:k]
    return kept[top], scores[torch.from_numpy(top)].float().numpy()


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
    order: str = "score",
) -> Selection:
    """K rows drawn in proportion to their density without replacement (the released code's
    `torch.multinomial`), here by exponential keys: the K smallest E_i / w_i, E_i ~ Exp(1),
    are a draw of K without replacement with weights w (Efraimidis-Spirakis), and ascending
    keys are the order of the draws. `order`: `score`, by descending density (ours); `draw`,
    in draw order (as the released code keeps them); the scores are the densities."""
    k = budget(len(means), n_blocks, where)
    weights = densities(means, neighbours)
    keys = rng.exponential(size=len(means)) / weights
    ids = np.argpartition(keys, k - 1)[:k] if k < len(means) else np.arange(len(means))
    ids = ids[np.argsort(keys[ids], kind="stable")]  # in draw order
    if order == "score":
        return by_score(ids, weights[ids])
    return ids.astype(np.int64), weights[ids]


def spaced(n_frames: int, count: int) -> np.ndarray:
    """`count` of `n_frames` rows spaced uniformly (block centres, floor((i + 1/2) F / b)),
    ascending; every row when `count` is 0 or at least `n_frames`."""
    if count == 0 or count >= n_frames:
        return np.arange(n_frames, dtype=np.int64)
    return ((2 * np.arange(count) + 1) * n_frames // (2 * count)).astype(np.int64)


def frames(
    n_frames: int, n_blocks: int, where: Path | str, pick: str = "spaced", seed: int = 0
) -> Selection:
    """The 2D baseline: every token of b = min(n_blocks, F) of the token store's F frames;
    ids = frame index x 729 + token index, frame by frame. `pick`: `spaced` (ours), spaced
    uniformly (block centres, floor((i + 1/2) F / b)), in time order; `random` (as
    released), the first b of `torch.randperm(F)` after seeding torch's CPU generator with
    `seed`, in that order."""
    k = budget(n_frames * TOKENS_PER_BLOCK, n_blocks, where)
    blocks = k // TOKENS_PER_BLOCK
    if pick == "random":
        generator = torch.Generator().manual_seed(seed)
        picked = torch.randperm(n_frames, generator=generator)[:blocks].numpy()
    else:
        picked = spaced(n_frames, blocks)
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
