"""The token samplers: budgets, the entropy formula, spread, density preference, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from pipeline.core.errors import InputError
from pipeline.selection import samplers

N = 3 * 729 + 100  # three whole blocks and a remainder


def decoder(code_dim: int = 16, dim: int = 48) -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(
        torch.nn.Linear(code_dim, 32), torch.nn.GELU(), torch.nn.Linear(32, dim)
    ).eval()


def run_sampler(name: str, means: np.ndarray, n_blocks: int, seed: int = 0) -> samplers.Selection:
    rng = np.random.default_rng(seed)
    if name == "entropy":
        codes = np.random.default_rng(seed).standard_normal((len(means), 16)).astype(np.float32)
        return samplers.entropy(codes, decoder(), n_blocks, "scene", chunk=500)
    if name == "fps":
        return samplers.fps(means, n_blocks, rng, "scene")
    if name == "random":
        return samplers.random(len(means), n_blocks, rng, "scene")
    if name == "density":
        return samplers.density(means, n_blocks, rng, "scene")
    return samplers.frames(len(means) // 729, n_blocks, "scene")


ALL = ["entropy", "fps", "random", "density", "frames"]


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(("n_blocks", "k"), [(2, 2 * 729), (44, 3 * 729)])
def test_k_whole_blocks_without_duplicates(name, n_blocks, k):
    means = np.random.default_rng(0).uniform(-1, 1, (N, 3)).astype(np.float32)
    ids, scores = run_sampler(name, means, n_blocks)
    assert ids.dtype == np.int64 and scores.dtype == np.float32
    assert len(ids) == len(scores) == k
    assert len(np.unique(ids)) == k and ids.min() >= 0 and ids.max() < N
    assert np.all(np.diff(scores) <= 0), "score order is descending"


@pytest.mark.parametrize("name", ["fps", "random", "density"])
def test_seeded(name):
    means = np.random.default_rng(0).uniform(-1, 1, (N, 3)).astype(np.float32)
    first, again, other = (run_sampler(name, means, 2, seed)[0] for seed in (1, 1, 2))
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)


def test_entropy_equals_float64_reference():
    rng = np.random.default_rng(3)
    codes = rng.standard_normal((N, 16)).astype(np.float32)
    codes[[5, 77]] = np.nan  # a non-finite decoding is dropped, not ranked
    model = decoder()
    ids, scores = samplers.entropy(codes, model, 2, "scene", chunk=333)
    with torch.no_grad():
        tokens = model.double()(torch.from_numpy(codes).double()).numpy()
    logits = tokens - tokens.max(axis=1, keepdims=True)
    p = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    reference = -(p * np.log(p)).sum(axis=1)  # nats
    finite = np.flatnonzero(np.isfinite(reference))
    expected = finite[np.argsort(-reference[finite], kind="stable")[: 2 * 729]]
    assert not {5, 77} & set(ids.tolist())
    assert set(ids.tolist()) == set(expected.tolist())
    np.testing.assert_allclose(scores, reference[ids], rtol=1e-5)
    assert np.all(np.diff(reference[ids]) < 1e-5)  # descending, up to float32 near-ties


def test_entropy_chunking_does_not_change_the_scores():
    codes = np.random.default_rng(4).standard_normal((1500, 16)).astype(np.float32)
    whole = samplers.entropies(codes, decoder(), chunk=10_000)
    pieces = samplers.entropies(codes, decoder(), chunk=97)
    np.testing.assert_allclose(whole, pieces, rtol=1e-6)


def min_pairwise_distance(points: np.ndarray) -> float:
    distances, _ = cKDTree(points).query(points, k=2)
    return float(distances[:, 1].min())


def test_fps_spreads_out_more_than_random(clustered_cloud):
    means = clustered_cloud(3000, 1500)
    fps_ids, _ = run_sampler("fps", means, 1)
    random_ids, _ = run_sampler("random", means, 1)
    assert min_pairwise_distance(means[fps_ids]) > 5 * min_pairwise_distance(means[random_ids])
    assert (fps_ids < 3000).mean() < 0.2  # the cluster is 2/3 of the points, a little of space


def test_fps_with_repeated_centres_still_gives_k_distinct_rows():
    means = np.repeat(np.random.default_rng(0).uniform(size=(300, 3)), 4, axis=0)
    ids, _ = samplers.fps(means.astype(np.float32), 1, np.random.default_rng(0), "scene")
    assert len(np.unique(ids)) == len(ids) == 729
    assert len(np.unique(means[ids], axis=0)) == 300  # every distinct centre is covered first


def test_density_prefers_the_dense_cluster(clustered_cloud):
    means = clustered_cloud(1500, 1500)
    ids, scores = run_sampler("density", means, 1)
    assert (ids < 1500).mean() > 0.8  # half the points, most of the draws
    np.testing.assert_allclose(scores, samplers.densities(means)[ids])


def test_frames_are_uniform_whole_frames():
    ids, _ = samplers.frames(100, 44, "scene")
    frames, tokens = np.divmod(ids, 729)
    picked = frames[::729]
    assert len(picked) == 44 and np.all(np.diff(picked) >= 2)
    assert picked[0] == 1 and picked[-1] == 98  # centred: floor((i + 1/2) * 100 / 44)
    assert np.array_equal(tokens, np.tile(np.arange(729), 44))
    assert np.array_equal(samplers.frames(3, 44, "scene")[0], np.arange(3 * 729))


class GivenExponentials:
    """A generator stand-in whose exponential draws are the given values."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = values

    def exponential(self, size: int) -> np.ndarray:
        assert size == len(self.values)
        return self.values


def test_density_draw_order_by_hand():
    """Keys E_i / w_i = 1000 - i (E chosen so): the K = 729 smallest are rows 999 down to
    271, drawn in that order; `score` orders the same rows by descending density."""
    means = np.random.default_rng(0).uniform(-1, 1, (1000, 3)).astype(np.float32)
    weights = samplers.densities(means)
    given = GivenExponentials((1000 - np.arange(1000)) * weights.astype(np.float64))
    ids, scores = samplers.density(means, 1, given, "scene", order="draw")
    assert ids.tolist() == list(range(999, 270, -1))
    np.testing.assert_array_equal(scores, weights[ids])
    by_density, _ = samplers.density(means, 1, given, "scene", order="score")
    assert set(by_density.tolist()) == set(range(271, 1000))
    assert by_density.tolist() == sorted(range(271, 1000), key=lambda i: (-weights[i], i))


def test_released_frames_are_torchs_seeded_randperm_in_draw_order():
    """As released: torch.manual_seed(0), then the first frames of torch.randperm(F)."""
    ids, _ = samplers.frames(10, 4, "scene", pick="random", seed=0)
    frames, tokens = np.divmod(ids, 729)
    assert frames[::729].tolist() == [4, 1, 7, 5]  # drawn without replacement, not sorted
    assert np.array_equal(tokens, np.tile(np.arange(729), 4))
    torch.manual_seed(0)
    official = torch.randperm(100)[:44].tolist()
    assert samplers.frames(100, 44, "scene", "random", 0)[0][::729].tolist() == [
        f * 729 for f in official
    ]
    assert samplers.frames(100, 44, "scene", "random", 1)[0][::729].tolist() != [
        f * 729 for f in official
    ]


def test_spatial_order_is_a_z_order_permutation():
    means = np.random.default_rng(0).uniform(-1, 1, (N, 3)).astype(np.float32)
    ids, scores = run_sampler("random", means, 3)
    spatial_ids, spatial_scores = samplers.spatial_order((ids, scores), means)
    assert sorted(spatial_ids.tolist()) == sorted(ids.tolist())
    assert dict(zip(spatial_ids.tolist(), spatial_scores.tolist(), strict=True)) == dict(
        zip(ids.tolist(), scores.tolist(), strict=True)
    )
    assert np.all(np.diff(samplers.morton_codes(means[spatial_ids].astype(np.float64))) >= 0)

    def mean_step(order: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(means[order], axis=0), axis=1).mean())

    assert mean_step(spatial_ids) < 0.3 * mean_step(ids)


def test_fewer_than_729_is_a_one_line_error():
    means = np.zeros((728, 3), np.float32)
    with pytest.raises(InputError) as err:
        samplers.fps(means, 44, np.random.default_rng(0), "data/gaussians/scene0042_00.parquet")
    message = str(err.value)
    assert "scene0042_00" in message and "728" in message and "\n" not in message
