"""Image encoder: a timm backbone's five feature scales plus a full-resolution RGB skip."""

from __future__ import annotations

import timm
from torch import Tensor, nn

from pipeline.freesplat.config import FreeSplatConfig

STRIDES = (2, 4, 8, 16, 32)


def make_backbone(cfg: FreeSplatConfig) -> nn.Module:
    """The timm backbone, features only, at strides 2..32 (a `ValueError` otherwise)."""
    extra = {} if cfg.depth_multiplier == 1.0 else {"depth_multiplier": cfg.depth_multiplier}
    backbone = timm.create_model(
        cfg.backbone, pretrained=cfg.pretrained, features_only=True, out_indices=(0, 1, 2, 3, 4),
        **extra,
    )  # fmt: skip
    if tuple(backbone.feature_info.reduction()) != STRIDES:
        raise ValueError(f"{cfg.backbone}: need feature strides {STRIDES}")
    return backbone


class ImageEncoder(nn.Module):
    """Multi-scale features at strides 2..32 and a 7x7 conv of the RGB at full resolution.

    RGB in [0, 1] goes straight into the backbone with no ImageNet normalisation, as the
    released code does. The skip is added to the Gaussian latent.
    """

    def __init__(self, cfg: FreeSplatConfig):
        super().__init__()
        self.backbone = make_backbone(cfg)
        self.channels: list[int] = self.backbone.feature_info.channels()
        self.rgb_skip = nn.Sequential(nn.Conv2d(3, cfg.latent_dim, 7, padding=3), nn.ReLU())

    def forward(self, rgb: Tensor) -> tuple[list[Tensor], Tensor]:
        """rgb [V, 3, H, W] -> five feature maps [V, c_i, H/s_i, W/s_i], skip [V, L, H, W]."""
        return self.backbone(rgb), self.rgb_skip(rgb)
