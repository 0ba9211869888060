"""The linear probe recovers a linear rule on rows it did not see, and reads nothing from
labels that carry none."""

from __future__ import annotations

import numpy as np

from pipeline.metrics.linear_probe import accuracy, fit_probe

RULE = np.random.default_rng(1).normal(size=(3, 16))  # one direction per class


def _rows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """16-d features, shifted and scaled, labelled by the class direction they go furthest."""
    x = np.random.default_rng(seed).normal(size=(n, 16))
    return x * 3.0 + 5.0, (x @ RULE.T).argmax(axis=1)


def test_the_probe_recovers_a_linear_rule_on_new_rows():
    probe = fit_probe(*_rows(4000, seed=2), n_classes=3)
    assert accuracy(probe, *_rows(2000, seed=3)) > 0.97


def test_labels_independent_of_the_features_give_chance():
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(3000, 16)), rng.integers(0, 4, size=3000)
    probe = fit_probe(x[:2000], y[:2000], n_classes=4)
    assert abs(accuracy(probe, x[2000:], y[2000:]) - 0.25) < 0.05
