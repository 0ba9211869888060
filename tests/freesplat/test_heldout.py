"""Held-out-view geometry (`pipeline.freesplat.heldout`) on the wall scene, whose depth is
known in closed form."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from freesplat.wall import tiny_params, write_scene

from pipeline.freesplat.data import open_scene
from pipeline.freesplat.heldout import Baseline, heldout_rows, scene_geometry
from pipeline.freesplat.losses import abs_rel
from pipeline.freesplat.model import FreeSplat


def test_abs_rel_by_hand():
    depth = torch.tensor([[1.0, 3.0], [2.0, 9.0]])
    gt = torch.tensor([[2.0, 3.0], [1.0, 0.0]])  # the 0 has no reading
    assert abs_rel(depth, gt) == pytest.approx((0.5 + 0.0 + 1.0) / 3)


def test_the_constant_baseline_and_the_heldout_rows(tmp_path):
    views, targets = write_scene(tmp_path, frames=6, context=np.array([0, 2, 4]))
    store = open_scene(views / "wall0000_00.zarr", targets / "wall0000_00.zarr")
    assert heldout_rows(store).tolist() == [1, 3, 5]
    baseline = Baseline.of([store])
    every = store.frames(np.arange(6), codes=False, depth=True)
    assert baseline.depth == pytest.approx(float(every.depth[every.depth > 0].median()), rel=1e-3)
    torch.manual_seed(0)
    model = FreeSplat(tiny_params().model).eval()
    result = scene_geometry(model, store, baseline)
    held = store.frames(np.array([1, 3, 5]), codes=False, depth=True)
    expected = abs_rel(torch.full_like(held.depth, baseline.depth), held.depth)
    assert result["constant"]["abs_rel"] == pytest.approx(expected, rel=1e-5)
    assert np.isfinite(result["model"]["abs_rel"]) and np.isfinite(result["model"]["psnr"])
