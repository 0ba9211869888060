"""The per-step view samplers of train-splat: the released rule against torch.linspace, and
the statistics of many draws (every frame reachable, uniform spacing, random start, wrap)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.freesplat.data import context_indices, released_context, sample_batch


@pytest.mark.parametrize("n_context", [1, 2, 3, 7, 16, 100, 130])
def test_released_context_is_torch_linspace_exactly(n_context: int):
    """The released code's expression, run by torch itself, for many pool sizes and starts;
    pool sizes that n_context divides hit the midpoint rounding of linspace (e.g. 14 frames,
    100 views: point 50 is 6.999..., so frame 6, where exact arithmetic gives 7)."""
    for n_frames in [*range(1, 260), 1000, 5578]:
        for start in sorted({0, 1, n_frames // 3, n_frames - 1}):
            expected = (
                torch.linspace(start, start + n_frames, n_context + 1, dtype=torch.int64)[:-1]
                % n_frames
            )
            got = released_context(n_frames, n_context, start)
            assert got.tolist() == expected.tolist(), (n_frames, n_context, start)
    assert released_context(14, 100, 0)[50] == 6 and context_indices(14, 14, 0)[7] == 7


def draws(n_frames: int, n_context: int, n_targets: int, steps: int, sampler: str = "released"):
    pools = [(n_frames, np.arange(0, n_frames, 3, dtype=np.int64))]
    return [sample_batch(pools, n_context, n_targets, 7, step, 0, sampler) for step in range(steps)]


def test_released_draws_reach_every_frame_uniformly_spaced_from_a_random_start():
    n_frames, n_context = 1013, 100  # not a multiple: spacings of 10 and 11
    batches = draws(n_frames, n_context, 100, 3000)
    starts = np.array([b.context[0] for b in batches])
    seen = np.concatenate([b.context for b in batches])
    targets = np.concatenate([b.targets for b in batches])
    # every frame is reachable, as a context view and as a target
    assert set(seen.tolist()) == set(range(n_frames))
    assert set(targets.tolist()) == set(range(n_frames))
    for b in batches:
        assert len(b.context) == n_context and len(b.targets) == 100
        gaps = np.diff(np.append(b.context, b.context[0] + n_frames)) % n_frames
        # uniform spacing: every gap is floor or ceil of F / V, and they go once round
        assert set(gaps.tolist()) <= {n_frames // n_context, n_frames // n_context + 1}
        assert gaps.sum() == n_frames
        assert len(set(b.context.tolist())) == n_context
    # random start: uniform over all frames (chi-square over 10 bins, 9 dof, p ~ 1e-6 at 45)
    counts = np.bincount(starts * 10 // n_frames, minlength=10)
    chi2 = ((counts - len(starts) / 10) ** 2 / (len(starts) / 10)).sum()
    assert chi2 < 45, counts
    # wrap-round: a start past the last gap's reach wraps to the beginning of the sequence
    wrapped = np.array([b.context[-1] < b.context[0] for b in batches])
    assert wrapped.mean() > 0.9  # all but the starts below F / V (~1 %)
    assert np.all(starts[~wrapped] <= n_frames // n_context)
    # targets: uniform over all frames, with replacement, contexts included
    t_counts = np.bincount(targets * 10 // n_frames, minlength=10)
    t_chi2 = ((t_counts - len(targets) / 10) ** 2 / (len(targets) / 10)).sum()
    assert t_chi2 < 45, t_counts
    assert any(len(set(b.targets.tolist())) < len(b.targets) for b in batches)
    assert any(set(b.targets.tolist()) & set(b.context.tolist()) for b in batches)


def test_released_repeats_frames_when_the_pool_is_smaller_than_the_context():
    batch = draws(14, 100, 5, 1)[0]
    assert len(batch.context) == 100 and set(batch.context.tolist()) == set(range(14))


def test_fixed_draws_only_from_the_context_rows():
    batches = draws(300, 8, 4, 500, sampler="fixed")
    rows = set(range(0, 300, 3))
    for b in batches:
        assert set(b.context.tolist()) <= rows and set(b.targets.tolist()) <= rows
    assert set(np.concatenate([b.context for b in batches]).tolist()) == rows


def test_a_draw_depends_on_seed_step_and_rank_only():
    pools = [(50, np.arange(10)), (80, np.arange(20))]
    a = sample_batch(pools, 5, 3, 1, 9, 2, "released")
    b = sample_batch(pools, 5, 3, 1, 9, 2, "released")
    assert a.scene == b.scene and np.array_equal(a.context, b.context)
    assert np.array_equal(a.targets, b.targets)
    others = [sample_batch(pools, 5, 3, 1, s, 2, "released") for s in range(20)]
    assert len({(o.scene, tuple(o.context)) for o in others}) > 10
    with pytest.raises(ValueError, match="view sampler"):
        sample_batch(pools, 5, 3, 1, 9, 2, "nope")
