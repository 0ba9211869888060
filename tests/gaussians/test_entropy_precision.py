"""`select_tokens.entropy_precision: released`: the released float16 entropy, checked against
the same arithmetic done by hand in numpy float16, and its NaN-first ranking."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.selection import samplers

F16, F32 = np.float16, np.float32


def by_hand(logits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float16 entropy op by op as torch computes each float16 op (in float32, rounded once
    to float16): softmax, + 1e-8, log, product, sum (float32 accumulation), negation."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        x16 = logits.astype(F16)
        finite = np.isfinite(x16).all(axis=1)
        x = x16.astype(F32)
        e = np.exp(x - x.max(axis=1, keepdims=True))
        p = (e / e.sum(axis=1, keepdims=True)).astype(F16)
        shifted = (p.astype(F32) + F32(1e-8)).astype(F16)
        log = np.log(shifted.astype(F32)).astype(F16)
        product = (p.astype(F32) * log.astype(F32)).astype(F16)
        h = (-product.astype(F32).sum(axis=1)).astype(F16)
    return h, finite


def constructed_logits() -> np.ndarray:
    """1,500 rows of 64 logits: 200 peaked rows (one logit 30 above the rest: their other
    probabilities underflow float16, true entropy ~1e-11 nats), 1,297 spread rows (entropy
    1-4 nats, logit spread below 17) and 3 rows with a value beyond float16's range."""
    rng = np.random.default_rng(0)
    spread = rng.standard_normal((1297, 64)) * rng.uniform(0.2, 2.0, (1297, 1))
    peaked = rng.standard_normal((200, 64)) * 0.3
    peaked[:, 5] += 30.0
    huge = rng.standard_normal((3, 64))
    huge[:, 0] = 7e4
    rows = np.concatenate([spread, peaked, huge]).astype(F32)
    return rows[rng.permutation(len(rows))]


def identity(codes: torch.Tensor) -> torch.Tensor:
    return codes


def test_released_entropy_is_the_float16_arithmetic_with_nan_first():
    logits = constructed_logits()
    h, finite = by_hand(logits)
    assert (~finite).sum() == 3 and np.isnan(h[finite]).sum() == 200
    got, got_finite = samplers.released_entropies(logits, identity, chunk=256)
    assert got.dtype == torch.float16 and np.array_equal(got_finite, finite)
    np.testing.assert_array_equal(got.numpy()[finite], h[finite])  # NaN == NaN here

    ids, scores = samplers.entropy(logits, identity, 1, "scene", chunk=256, precision="released")
    assert len(ids) == 729 and len(set(ids.tolist())) == 729 and finite[ids].all()
    nan_rows = set(np.flatnonzero(finite & np.isnan(h)).tolist())
    # the 200 underflowed rows come first, then descending float16 entropy
    assert set(ids[:200].tolist()) == nan_rows and np.isnan(scores[:200]).all()
    rest = scores[200:]
    assert not np.isnan(rest).any() and np.all(np.diff(rest) <= 0)
    np.testing.assert_array_equal(rest, h[ids[200:]].astype(F32))
    unpicked = np.setdiff1d(np.flatnonzero(finite & ~np.isnan(h)), ids)
    assert rest.min() >= h[unpicked].astype(F32).max()


def test_fp32_ranks_the_same_rows_last_and_agrees_elsewhere():
    logits = constructed_logits()
    h16, finite = by_hand(logits)
    exact = samplers.entropies(logits, identity, chunk=256)
    peaked = np.flatnonzero(finite & np.isnan(h16))
    assert exact[peaked].max() < 1e-6  # their true entropy is ~0: the lowest of all rows
    ids, _ = samplers.entropy(logits, identity, 1, "scene", chunk=256)
    assert not set(ids.tolist()) & set(peaked.tolist())
    ok = finite & ~np.isnan(h16)
    np.testing.assert_allclose(h16[ok].astype(F32), exact[ok], atol=2e-2)
