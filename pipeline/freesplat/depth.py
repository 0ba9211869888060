"""Depth network: a cost-volume encoder with image features, then a U-Net decoder.

Output per pixel at full resolution: depth (expected log-depth over log-spaced candidates,
exponentiated), confidence (the peak candidate probability) and a density logit + latent.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor, nn

from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.layers import BasicBlock, upsample_to


@dataclasses.dataclass
class DepthOutput:
    depth: Tensor  # [V, H, W] metres
    confidence: Tensor  # [V, H, W] peak softmax probability
    density_logit: Tensor  # [V, H, W]
    latent: Tensor  # [V, L, H, W]


class CVStage(nn.Module):
    """Downsample (or not), concatenate the image feature of that scale, two BasicBlocks."""

    def __init__(self, c_in: int, c_feat: int, c_out: int, stride: int):
        super().__init__()
        self.down = BasicBlock(c_in, c_out, stride)
        self.blocks = nn.Sequential(BasicBlock(c_out + c_feat, c_out), BasicBlock(c_out, c_out))

    def forward(self, x: Tensor, feat: Tensor) -> Tensor:
        return self.blocks(torch.cat([self.down(x), feat], dim=1))


class DepthNet(nn.Module):
    """Cost volume [V, D, H/4, W/4] + backbone features -> DepthOutput at H x W."""

    def __init__(self, cfg: FreeSplatConfig, feature_channels: list[int]):
        super().__init__()
        cv = cfg.cv_channels  # at 1/4, 1/8, 1/16, 1/32
        ins = (cfg.num_planes, *cv[:-1])
        self.encoder = nn.ModuleList(
            CVStage(ins[i], feature_channels[i + 1], cv[i], 1 if i == 0 else 2) for i in range(4)
        )
        dec = cfg.decoder_channels  # at 1/16, 1/8, 1/4, 1/2
        skips = (cv[2], cv[1], cv[0], feature_channels[0])
        prev = (cv[3], *dec[:-1])
        self.decoder = nn.ModuleList(BasicBlock(prev[i] + skips[i], dec[i]) for i in range(4))
        head = 1 + cfg.latent_dim  # density logit + latent
        self.head = nn.Conv2d(dec[-1], head, 1)
        n = cfg.depth_candidates
        self.depth_logits = nn.Sequential(BasicBlock(head, n), nn.Conv2d(n, n, 1))
        self.full_res = nn.Sequential(BasicBlock(head, 2 * head), nn.Conv2d(2 * head, head, 1))
        log_candidates = torch.linspace(math.log(cfg.near), math.log(cfg.far), cfg.depth_candidates)
        self.register_buffer("log_candidates", log_candidates, persistent=False)

    def forward(self, cost: Tensor, feats: list[Tensor], size: tuple[int, int]) -> DepthOutput:
        """cost [V, D, H/4, W/4], feats at strides 2..32, size (H, W)."""
        x = cost
        encoded = []
        for stage, feat in zip(self.encoder, feats[1:], strict=True):
            x = stage(x, feat)
            encoded.append(x)  # 1/4, 1/8, 1/16, 1/32
        skips = [encoded[2], encoded[1], encoded[0], feats[0]]
        for block, skip in zip(self.decoder, skips, strict=True):
            x = block(torch.cat([upsample_to(x, skip), skip], dim=1))
        head = self.head(x)  # [V, 1 + L, H/2, W/2]

        prob = self.depth_logits(head).softmax(dim=1)  # [V, N, H/2, W/2]
        log_depth = (prob * self.log_candidates[:, None, None]).sum(1, keepdim=True)
        up = dict(size=size, mode="bilinear", align_corners=True)
        depth = nn.functional.interpolate(log_depth, **up).exp()[:, 0]
        confidence = nn.functional.interpolate(prob.amax(1, keepdim=True), **up)[:, 0]
        full = self.full_res(nn.functional.interpolate(head, **up))  # [V, 1 + L, H, W]
        return DepthOutput(depth, confidence, full[:, 0], full[:, 1:])
