"""Small building blocks shared by the depth network and the cost-volume encoder."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1)


class BasicBlock(nn.Module):
    """Two 3x3 convs with LeakyReLU(0.2) and a residual, no normalisation (SimpleRecon)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv3x3(c_in, c_out, stride)
        self.conv2 = conv3x3(c_out, c_out)
        self.act = nn.LeakyReLU(0.2)
        same = c_in == c_out and stride == 1
        self.shortcut = nn.Identity() if same else nn.Conv2d(c_in, c_out, 1, stride=stride)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.conv2(self.act(self.conv1(x))) + self.shortcut(x))


def upsample_to(x: Tensor, like: Tensor) -> Tensor:
    """Bilinear resize of x [B, C, h, w] to like's spatial size (x2 when sizes divide)."""
    return torch.nn.functional.interpolate(
        x, size=like.shape[-2:], mode="bilinear", align_corners=False
    )


class ReleasedBlock(nn.Module):
    """SimpleRecon's BasicBlock as the released SplatTalk builds it (released mode).

    Like `BasicBlock`, but the shortcut (`downsample`) is a 1x1 conv for a width change and
    a 3x3 conv (padding 1) for stride 2; the names are the released checkpoint's.
    """

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv3x3(c_in, c_out, stride)
        self.conv2 = conv3x3(c_out, c_out)
        self.act = nn.LeakyReLU(0.2)
        self.downsample: nn.Module | None = None
        if c_in != c_out or stride != 1:
            k = 1 if stride == 1 else 3
            self.downsample = nn.Sequential(
                nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        return self.act(self.conv2(self.act(self.conv1(x))) + identity)


def upsample2(x: Tensor) -> Tensor:
    """x2 bilinear upsampling, align_corners=False (SimpleRecon's `upsample`)."""
    return torch.nn.functional.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
