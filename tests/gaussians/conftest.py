"""Synthetic Gaussians for the file, sampler and select-tokens tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from pipeline.artifacts.gaussians import GaussianTable


def _random_gaussians(n: int, code_dim: int = 16, seed: int = 0) -> GaussianTable:
    rng = np.random.default_rng(seed)
    quats = rng.standard_normal((n, 4))
    return GaussianTable(
        means=rng.uniform(-3, 3, (n, 3)),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(0.001, 0.2, (n, 3)),
        opacities=rng.uniform(0.01, 0.99, n),
        colors=rng.uniform(0, 1, (n, 3)),
        codes=rng.standard_normal((n, code_dim)),
    )


def _clustered_cloud(n_cluster: int, n_sparse: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cluster = rng.uniform(-0.05, 0.05, (n_cluster, 3))
    sparse = rng.uniform(-2, 2, (n_sparse, 3))
    return np.concatenate([cluster, sparse]).astype(np.float32)


@pytest.fixture(scope="session")
def make_gaussians() -> Callable[..., GaussianTable]:
    """`make_gaussians(n, code_dim=16, seed=0)`: every attribute random in its valid range."""
    return _random_gaussians


@pytest.fixture(scope="session")
def clustered_cloud() -> Callable[..., np.ndarray]:
    """`clustered_cloud(n_cluster, n_sparse, seed=0)`: centres [n, 3], a tight 10 cm cluster
    at the origin (the first n_cluster rows) inside a sparse 4 m box."""
    return _clustered_cloud
