"""Training loss: MSE(RGB) + w LPIPS + MSE(codes) + (1 - cosine) per pixel, and metrics;
optionally (`depth` > 0, not in the paper) an L1 of log depth, against the sensor depth the
views store carries (ScanNet's, or the synthetic rooms'), of the context views' predicted
depth (where the Gaussians are put) and the targets' rendered depth (what a view shows).

LPIPS takes images in [-1, 1]. The default (`model.mode: ours`) maps the [0, 1] renders
there (`normalize=True`), the correct use; `model.mode: released` passes them unscaled as
the released code does, so LPIPS compares them as the top half of its input range.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import lpips
import torch
from torch import Tensor, nn

from pipeline.core.params import param

# torchvision's ImageNet weights that lpips loads for its backbone, by net name.
BACKBONE_WEIGHTS = {"alex": "alexnet-owt-7be5be79.pth", "vgg": "vgg16-397923af.pth"}


@dataclasses.dataclass
class LossWeights:
    """The weight of each loss term (the `train_splat.loss` section)."""

    rgb: float = param(1.0, ge=0)
    lpips: float = param(0.05, ge=0)
    code_mse: float = param(1.0, ge=0)
    code_cosine: float = param(1.0, ge=0)
    depth: float = param(0.0, ge=0)  # paper: 0 (RGB only); |log d - log d_sensor|


def backbone_available(net: str) -> bool:
    """Whether the real LPIPS backbone weights are in TORCH_HOME (no download is attempted)."""
    name = BACKBONE_WEIGHTS.get(net)
    return name is not None and (Path(torch.hub.get_dir()) / "checkpoints" / name).is_file()


def make_lpips(net: str) -> tuple[nn.Module, bool]:
    """LPIPS with the real backbone when its weights are present, else a random one (`pnet_rand`).

    Returns the frozen module and whether the backbone is real. The random backbone keeps the
    loss's shape (the linear heads ship with lpips) but it is not the published metric.
    """
    real = backbone_available(net)
    module = lpips.LPIPS(net=net, pnet_rand=not real, verbose=False)
    module.requires_grad_(False)
    return module.eval(), real


class SplatLoss(nn.Module):
    """The weighted sum of the four terms; `forward` also returns each term, detached."""

    def __init__(self, weights: LossWeights, lpips_net: str, mode: str = "ours"):
        super().__init__()
        self.weights = weights
        self.lpips, self.lpips_real = make_lpips(lpips_net)
        self.normalize = mode != "released"  # released: [0, 1] images go in unscaled

    def forward(
        self, rgb: Tensor, rgb_gt: Tensor, codes: Tensor, codes_gt: Tensor,
        depth: Tensor | None = None, depth_gt: Tensor | None = None,
    ) -> tuple[Tensor, dict[str, float]]:
        """rgb, rgb_gt [T, H, W, 3] in [0, 1]; codes, codes_gt [T, H, W, C]; depth, depth_gt
        [n, H, W] metres (predicted or rendered, and sensor depth; 0 = no reading), used only
        when both are given and the `depth` weight is positive."""
        w = self.weights
        mse = (rgb - rgb_gt).square().mean()
        perceptual = self.lpips(
            rgb.permute(0, 3, 1, 2), rgb_gt.permute(0, 3, 1, 2), normalize=self.normalize
        ).mean()
        code_mse = (codes - codes_gt).square().mean()
        cosine = nn.functional.cosine_similarity(codes, codes_gt, dim=-1).mean()
        total = w.rgb * mse + w.lpips * perceptual + w.code_mse * code_mse
        total = total + w.code_cosine * (1 - cosine)
        terms = {"rgb_mse": mse, "lpips": perceptual, "code_mse": code_mse, "cosine": cosine}
        if w.depth > 0 and depth is not None and depth_gt is not None:
            terms["depth_log_l1"] = log_depth_l1(depth, depth_gt)
            total = total + w.depth * terms["depth_log_l1"]
        return total, {k: float(v.detach()) for k, v in terms.items()} | {
            "psnr": psnr(float(mse.detach()))
        }


def log_depth_l1(depth: Tensor, depth_gt: Tensor) -> Tensor:
    """Mean |log depth - log depth_gt| over the pixels with a reading (depth_gt > 0): scale
    free, so near and far surfaces weigh alike, as abs-rel weighs them."""
    valid = depth_gt > 0
    error = (depth.clamp(min=1e-3).log() - depth_gt.clamp(min=1e-3).log()).abs()
    return torch.where(valid, error, 0.0).sum() / valid.sum().clamp(min=1)


def abs_rel(depth: Tensor, gt: Tensor) -> float:
    """Depth abs-rel: mean |d - gt| / gt over the pixels with a sensor reading (gt > 0)."""
    valid = gt > 0
    return float(((depth - gt).abs() / gt)[valid].mean())


def psnr(mse: float) -> float:
    """PSNR in dB of images in [0, 1]."""
    return 10 * math.log10(1 / max(mse, 1e-12))
