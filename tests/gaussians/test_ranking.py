"""The ranking rule of the samplers (`samplers.ranked`): descending score, NaN first, ties by
ascending row index, the same on CPU and CUDA; and the entropy sampler's selection under it,
against a float64 numpy reference, with many ties and NaNs in both precisions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.selection import samplers

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def reference(scores: np.ndarray) -> np.ndarray:
    """The rule in float64 numpy: NaN rows first, then descending score, ties by index."""
    x = np.asarray(scores, np.float64)
    nan = np.isnan(x)
    return np.lexsort((np.arange(len(x)), -np.where(nan, 0.0, x), ~nan))


def tied_scores(dtype: type, n: int = 20_000, seed: int = 0) -> np.ndarray:
    """`n` scores on a coarse grid (about 200 rows share each value), 10% NaN, some -0.0."""
    rng = np.random.default_rng(seed)
    x = (rng.integers(-50, 50, n) / 7).astype(dtype)
    x[rng.random(n) < 0.1] = np.nan
    x[rng.random(n) < 0.05] = -0.0
    x[rng.random(n) < 0.05] = 0.0
    x[rng.random(n) < 0.01] = np.inf
    return x


@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_ranked_is_the_float64_reference(dtype):
    scores = tied_scores(dtype)
    np.testing.assert_array_equal(samplers.ranked(scores), reference(scores))
    np.testing.assert_array_equal(samplers.ranked(torch.from_numpy(scores)), reference(scores))


def test_ranked_by_hand():
    scores = np.array([1.0, np.nan, 2.0, -0.0, 1.0, np.nan, 0.0, 2.0], np.float16)
    assert samplers.ranked(scores).tolist() == [1, 5, 2, 7, 0, 4, 3, 6]


def test_by_score_breaks_ties_by_id():
    ids, scores = samplers.by_score(np.array([9, 4, 7, 2]), np.array([1.0, 2.0, 1.0, 1.0]))
    assert ids.tolist() == [4, 2, 7, 9] and scores.tolist() == [2.0, 1.0, 1.0, 1.0]


def tied_logits(seed: int = 0) -> np.ndarray:
    """2,200 rows of 64 logits: 300 spread rows each copied 4 times (equal entropies in any
    precision; the top 729 = 182 x 4 + 1 cut a group of copies), 600 other spread rows and
    400 peaked rows (NaN float16 entropies), shuffled."""
    rng = np.random.default_rng(seed)
    spread = rng.standard_normal((300, 64)) * rng.uniform(0.1, 0.5, (300, 1))
    other = rng.standard_normal((600, 64)) * rng.uniform(0.6, 2.0, (600, 1))
    peaked = rng.standard_normal((400, 64)) * 0.3
    peaked[:, 3] += 30.0
    rows = np.concatenate([np.repeat(spread, 4, axis=0), other, peaked]).astype(np.float32)
    return rows[rng.permutation(len(rows))]


def identity(codes: torch.Tensor) -> torch.Tensor:
    return codes


@pytest.mark.parametrize("precision", ["fp32", "released"])
def test_entropy_selection_is_the_reference_with_ties_and_nans(precision):
    logits = tied_logits()
    if precision == "released":
        h16, finite = samplers.released_entropies(logits, identity, chunk=512)
        h = h16.float().numpy()
    else:
        h = samplers.entropies(logits, identity, chunk=512)
        finite = np.isfinite(h)
    kept = np.flatnonzero(finite)
    expected = kept[reference(h[kept])[:729]]
    ids, scores = samplers.entropy(logits, identity, 1, "scene", 512, precision)
    np.testing.assert_array_equal(ids, expected)
    np.testing.assert_array_equal(scores, h[expected])
    unpicked = np.setdiff1d(kept, ids)
    tie = h[ids[-1]]
    assert (h[unpicked] == tie).any(), "the K-th score is tied with a row left out"
    assert np.array_equal(unpicked[h[unpicked] == tie], np.sort(unpicked[h[unpicked] == tie]))
    assert unpicked[h[unpicked] == tie].min() > ids[h[ids] == tie].max()  # lower ids win
    if precision == "released":
        assert np.isnan(scores[:400]).all() and not np.isnan(scores[400:]).any()


@CUDA
@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_ranked_on_cuda_is_ranked_on_cpu(dtype):
    scores = torch.from_numpy(tied_scores(dtype, n=300_000))
    on_cpu = samplers.ranked(scores, torch.device("cpu"))
    np.testing.assert_array_equal(samplers.ranked(scores, torch.device("cuda")), on_cpu)
    np.testing.assert_array_equal(on_cpu, reference(scores.numpy()))


@CUDA
@pytest.mark.parametrize("precision", ["fp32", "released"])
def test_entropy_on_cuda_selects_as_on_cpu(precision):
    logits = tied_logits()
    cpu = samplers.entropy(logits, identity, 1, "s", 512, precision, torch.device("cpu"))
    cuda = samplers.entropy(logits, identity, 1, "s", 512, precision, torch.device("cuda"))
    np.testing.assert_array_equal(cpu[0], cuda[0])
    np.testing.assert_array_equal(cpu[1], cuda[1])
