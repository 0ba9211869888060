"""Training as released: LPIPS input scaling by `model.mode`, and Adam's beta1 under the
one-cycle schedule with and without `cycle_momentum`."""

from __future__ import annotations

import lpips
import pytest
import torch
from freesplat.wall import tiny_params

from pipeline.core.errors import InputError
from pipeline.core.params import check
from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.losses import LossWeights, SplatLoss
from pipeline.stages.train_splat import make_optimizer


def test_released_lpips_takes_the_images_unscaled():
    """lpips maps inputs x to 2x - 1 with `normalize=True` (ours); the released call passes
    the [0, 1] images as they are, which is ours on (x + 1) / 2."""
    torch.manual_seed(0)
    rgb, gt = torch.rand(2, 64, 64, 3), torch.rand(2, 64, 64, 3)
    codes, codes_gt = torch.randn(2, 64, 64, 4), torch.randn(2, 64, 64, 4)
    weights = LossWeights()
    ours = SplatLoss(weights, "alex", "ours")
    released = SplatLoss(weights, "alex", "released")
    released.lpips.load_state_dict(ours.lpips.state_dict())  # the same random backbone
    _, terms_ours = ours(rgb, gt, codes, codes_gt)
    _, terms_released = released(rgb, gt, codes, codes_gt)
    _, terms_shifted = ours((rgb + 1) / 2, (gt + 1) / 2, codes, codes_gt)
    assert terms_released["lpips"] == pytest.approx(terms_shifted["lpips"], rel=1e-5)
    assert terms_released["lpips"] != pytest.approx(terms_ours["lpips"], rel=1e-2)
    direct = ours.lpips(rgb.permute(0, 3, 1, 2), gt.permute(0, 3, 1, 2), normalize=False)
    assert terms_released["lpips"] == pytest.approx(float(direct.mean()), rel=1e-5)
    assert isinstance(ours.lpips, lpips.LPIPS)


def test_mode_is_checked():
    with pytest.raises(InputError, match="mode must be one of ours, released"):
        check(FreeSplatConfig(mode="paper"), "model")


def betas_over_the_schedule(cycle_momentum: bool) -> list[float]:
    params = tiny_params(steps=200, pct_start=0.05, cycle_momentum=cycle_momentum)
    optimizer, scheduler = make_optimizer(torch.nn.Linear(2, 2), params)
    seen = []
    for _ in range(params.steps):
        optimizer.step()
        scheduler.step()
        seen.append(optimizer.param_groups[0]["betas"][0])
    return seen


def test_beta1_stays_at_adams_default_without_cycle_momentum():
    assert set(betas_over_the_schedule(False)) == {0.9}
    cycled = betas_over_the_schedule(True)  # torch's default: 0.95 -> 0.85 at the peak -> 0.95
    assert min(cycled) == pytest.approx(0.85, abs=1e-3) and max(cycled) > 0.94
    assert cycled[10] == pytest.approx(0.85, abs=2e-3)  # just after the warm-up of 10 steps
