"""The optional depth term of the splat loss (`train_splat.loss.depth`)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
import zarr
from freesplat.wall import tiny_params, write_scene

from pipeline.core.errors import InputError
from pipeline.core.fingerprint import stamp_store
from pipeline.freesplat.losses import LossWeights, SplatLoss, log_depth_l1
from pipeline.stages import train_splat


def test_log_depth_l1_by_hand():
    depth = torch.tensor([[2.0, 1.0], [3.0, 0.5]])
    gt = torch.tensor([[1.0, 0.0], [3.0, 1.0]])  # 0: no sensor reading, left out
    expected = (math.log(2.0) + 0.0 + math.log(2.0)) / 3
    assert float(log_depth_l1(depth, gt)) == pytest.approx(expected)
    assert float(log_depth_l1(depth, torch.zeros_like(gt))) == 0.0


def test_the_depth_term_is_weighted_in_only_when_asked():
    rgb = torch.rand(1, 32, 32, 3)  # LPIPS runs whatever its weight: at least 32 px
    codes = torch.randn(1, 32, 32, 8)
    depth = torch.full((2, 4, 4), 2.0, requires_grad=True)
    gt = torch.full((2, 4, 4), 1.0)
    off = SplatLoss(LossWeights(lpips=0.0), "alex")
    on = SplatLoss(LossWeights(lpips=0.0, depth=0.5), "alex")
    base, terms = off(rgb, rgb, codes, codes, depth, gt)
    assert "depth_log_l1" not in terms
    total, terms = on(rgb, rgb, codes, codes, depth, gt)
    assert terms["depth_log_l1"] == pytest.approx(math.log(2.0))
    assert float((total - base).detach()) == pytest.approx(0.5 * math.log(2.0))
    total.backward()  # too deep everywhere: the gradient pulls every pixel nearer
    assert bool((depth.grad > 0).all())


def test_the_depth_loss_needs_views_with_depth(tmp_path):
    views, targets = write_scene(tmp_path)
    store = views / "wall0000_00.zarr"
    del zarr.open_group(store, mode="r+")["depth"]
    stamp_store(store, "wall wall0000_00")  # a finished store without depth, as an RGB-only scan
    params = tiny_params(steps=20)
    params = dataclasses.replace(params, loss=LossWeights(depth=1.0))
    with pytest.raises(InputError, match="needs the views' depth"):
        train_splat.run(params, views, targets, tmp_path / "model", tmp_path / "ckpt",
                        tmp_path / "metrics.json", None, device="cpu")
    assert not (tmp_path / "model").exists()


@pytest.mark.slow
def test_the_depth_term_teaches_depth_on_the_wall(tmp_path):
    threads = torch.get_num_threads()
    scene = write_scene(tmp_path)
    runs = {}
    try:
        for weight in (0.0, 1.0):
            params = tiny_params(steps=25, threads=1, loss=LossWeights(depth=weight))
            runs[weight] = train_splat.run(
                params, *scene, tmp_path / f"{weight}" / "model", tmp_path / f"{weight}" / "ckpt",
                tmp_path / f"{weight}" / "metrics.json", None, device="cpu")
    finally:
        torch.set_num_threads(threads)
    # Held-in context views; the same seed and batches, so only the depth term differs.
    assert runs[1.0]["eval_abs_rel"] < 0.5 * runs[0.0]["eval_abs_rel"], runs
