"""Object surface patterns: the cells by hand, and every kind's pattern distinct."""

from __future__ import annotations

import numpy as np

from pipeline.synth.catalog import KINDS
from pipeline.synth.render import PATTERNS, pattern_cells


def test_pattern_cells_by_hand():
    points = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.15], [0.1, 0.05, 0.05], [0.1, 0.05, 0.15]])
    assert pattern_cells(points, "bands", 0.1).tolist() == [0, 1, 0, 1]  # height only
    assert pattern_cells(points, "stripes", 0.1).tolist() == [0, 0, 1, 1]  # x + y only
    assert pattern_cells(points, "checks", 0.1).tolist() == [0, 1, 1, 0]  # both
    assert pattern_cells(points, "plain", 0.1).tolist() == [0, 0, 0, 0]


def test_every_kind_has_its_own_pattern():
    looks = [(kind.pattern, kind.period) for kind in KINDS]
    assert len(set(looks)) == len(KINDS)
    assert all(kind.pattern in PATTERNS for kind in KINDS)
