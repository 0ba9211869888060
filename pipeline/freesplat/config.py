"""The FreeSplat model's configuration: one dataclass, saved as JSON beside the weights.

Defaults are the paper's setting (docs/freesplat.md); the demo profile in params.yaml
shrinks the backbone, the widths and the number of depth planes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from pipeline.core.params import from_mapping


@dataclasses.dataclass
class FreeSplatConfig:
    """Every width and constant of the model, grouped by the module that uses it."""

    # encoder.py: timm backbone (features_only, strides 2..32) + full-resolution RGB skip
    backbone: str = "tf_efficientnetv2_s.in21k_ft_in1k"  # ImageNet-21k weights, as released
    pretrained: bool = True
    latent_dim: int = 64  # Gaussian latent f (and the RGB skip conv's width)
    # cost_volume.py: plane sweep at 1/4 resolution
    num_views: int = 16  # k nearest views (itself included) -> k - 1 sources
    num_planes: int = 128  # uniform in inverse depth between near and far
    near: float = 0.5  # metres
    far: float = 15.0
    matching_hidden: int = 32  # MLP (C + 1) -> hidden -> hidden -> 1 per plane
    # depth.py: cost-volume encoder (1/4..1/32) and U-Net decoder (1/16..1/2)
    cv_channels: tuple[int, ...] = (64, 128, 256, 384)
    decoder_channels: tuple[int, ...] = (256, 128, 64, 64)
    depth_candidates: int = 128  # log-spaced between near and far
    # fusion.py: pixel-wise triplet fusion
    fusion_rel_threshold: float = 0.05  # fuse when |z - depth| < max(rel * depth, abs)
    fusion_abs_threshold: float = 0.1  # metres
    pe_octaves: int = 6  # positional encoding of the two weights, 2^0 .. 2^5
    # gaussian_head.py
    sh_degree: int = 2
    code_dim: int = 256  # C of the language code (set from the targets store)
    scale_min: float = 0.5  # scale = (min + range * sigmoid) * depth * 0.1 * (1/fx + 1/fy)
    scale_range: float = 14.5
    # SH DC = head output + RGB2SH(colour of the Gaussian's pixel): colours start at the
    # frames' colours instead of grey. False is the released head (colours start grey).
    color_from_pixels: bool = False

    def __post_init__(self) -> None:
        self.cv_channels = tuple(self.cv_channels)
        self.decoder_channels = tuple(self.decoder_channels)
        if len(self.cv_channels) != 4 or len(self.decoder_channels) != 4:
            raise ValueError("cv_channels and decoder_channels need four widths each")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in vars(self).items()}

    @classmethod
    def from_dict(cls, values: dict[str, Any], where: str = "config") -> FreeSplatConfig:
        return from_mapping(cls, values, where)
