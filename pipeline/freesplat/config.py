"""The FreeSplat model's configuration: one dataclass, saved as JSON beside the weights.

Defaults are the paper's setting (docs/freesplat.md); the demo profile in params.yaml
shrinks the backbone, the widths and the number of depth planes. `mode` picks the
architecture: `ours` (the default, docs/freesplat.md) or `released`, the released SplatTalk
network and forward pass that its checkpoints need (docs/released.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from pipeline.core.params import from_mapping, param


@dataclasses.dataclass
class FreeSplatConfig:
    """Every width and constant of the model, grouped by the module that uses it."""

    # ours: this repository's model (the default); released: the released SplatTalk's
    # architecture and forward semantics, and its LPIPS input scaling in training
    mode: str = param("ours", choices=("ours", "released"), released="released")

    # encoder.py: timm backbone (features_only, strides 2..32) + full-resolution RGB skip
    backbone: str = "tf_efficientnetv2_s.in21k_ft_in1k"  # ImageNet-21k weights, as released
    pretrained: bool = True
    depth_multiplier: float = param(1.0, gt=0)  # timm's block-count scale (1 = the model's own)
    latent_dim: int = param(64, ge=1)  # Gaussian latent f (and the RGB skip conv's width)
    # cost_volume.py: plane sweep at 1/4 resolution
    num_views: int = param(16, ge=2)  # k nearest views (itself included) -> k - 1 sources
    num_planes: int = param(128, ge=2)  # uniform in inverse depth between near and far
    near: float = param(0.5, gt=0)  # metres
    far: float = 15.0
    matching_hidden: int = param(32, ge=1)  # MLP (C + 1) -> hidden -> hidden -> 1 per plane
    # depth.py: cost-volume encoder (1/4..1/32) and U-Net decoder (1/16..1/2)
    cv_channels: tuple[int, ...] = param((64, 128, 256, 384), ge=1, min_len=4, max_len=4)
    decoder_channels: tuple[int, ...] = param((256, 128, 64, 64), ge=1, min_len=4, max_len=4)
    depth_candidates: int = param(128, ge=2)  # log-spaced between near and far
    # fusion.py: pixel-wise triplet fusion
    fusion_rel_threshold: float = param(0.05, ge=0)  # fuse when |z - depth| < max(rel * d, abs)
    fusion_abs_threshold: float = param(0.1, ge=0)  # metres
    pe_octaves: int = param(6, ge=1)  # positional encoding of the two weights, 2^0 .. 2^5
    # gaussian_head.py
    sh_degree: int = param(2, ge=0, le=2)  # render.sh_basis goes up to degree 2
    code_dim: int = param(256, ge=1)  # C of the language code (set from the targets store)
    scale_min: float = param(0.5, gt=0)  # scale = (min + range * sigmoid) * depth * 0.1 * ...
    scale_range: float = param(14.5, ge=0)
    # SH DC = head output + RGB2SH(colour of the Gaussian's pixel): colours start at the
    # frames' colours instead of grey. False is the released head (colours start grey).
    color_from_pixels: bool = param(False, released=False)

    def __post_init__(self) -> None:
        self.cv_channels = tuple(self.cv_channels)
        self.decoder_channels = tuple(self.decoder_channels)

    def relations(self) -> list[tuple[bool, str]]:
        released = self.mode == "released"
        return [
            (self.far > self.near, f"far must be > near ({self.near:g}), not {self.far:g}"),
            (
                not (released and self.color_from_pixels),
                "color_from_pixels must be false in released mode",
            ),
        ]

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in vars(self).items()}

    @classmethod
    def from_dict(cls, values: dict[str, Any], where: str = "config") -> FreeSplatConfig:
        return from_mapping(cls, values, where)
