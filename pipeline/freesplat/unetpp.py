"""The released depth network (released mode): cost-volume encoder and SimpleRecon's nested
UNet++ decoder, with the released module names (docs/released.md).

Decoder node (i, j) sits at scale 1/2^(i+1) after j steps; node (0, 4) feeds the
full-resolution head. Only the outputs that the Gaussians use are computed: the released
code also runs the heads of scales 1/4..1/16 (`output_1..3`, `conv_depth.1..3`), whose
results nothing reads; they are built so that the released checkpoint loads as it is.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor, nn

from pipeline.freesplat.layers import ReleasedBlock, upsample2

LEVELS = 4  # decoder scales 1/2 .. 1/16
LAST_WIDTH = 128  # conv_last's hidden width, fixed in the released code


def double_block(c_in: int, c_out: int) -> nn.Sequential:
    """Two blocks, named `0` and `conv_0` as released."""
    layers = nn.Sequential(ReleasedBlock(c_in, c_out))
    layers.add_module("conv_0", ReleasedBlock(c_out, c_out))
    return layers


class CVEncoder(nn.Module):
    """Per stage: `ds_conv_i` (stride 1 first, then 2), the image feature concatenated,
    `conv_i` = two blocks. Returns the four stages' outputs (1/4 .. 1/32)."""

    def __init__(self, planes: int, feature_channels: list[int], widths: tuple[int, ...]):
        super().__init__()
        self.convs = nn.ModuleDict()
        for i, width in enumerate(widths):
            c_in = planes if i == 0 else widths[i - 1]
            self.convs[f"ds_conv_{i}"] = ReleasedBlock(c_in, width, 1 if i == 0 else 2)
            self.convs[f"conv_{i}"] = nn.Sequential(
                ReleasedBlock(feature_channels[i] + width, width), ReleasedBlock(width, width)
            )
        self.stages = len(widths)

    def forward(self, cost: Tensor, feats: list[Tensor]) -> list[Tensor]:
        x, out = cost, []
        for i in range(self.stages):
            x = self.convs[f"conv_{i}"](torch.cat([self.convs[f"ds_conv_{i}"](x), feats[i]], 1))
            out.append(x)
        return out


@dataclasses.dataclass
class DecoderOutput:
    depth_probs: Tensor  # [V, N, H/2, W/2] softmax over the log-depth candidates (scale 1/2)
    depth_half: Tensor  # [V, 1, H/2, W/2]
    depth: Tensor  # [V, 1, H, W]: exp of the x2 (align_corners) upsampled log-depth
    confidence: Tensor  # [V, 1, H, W]: max over candidates of the x2 upsampled probabilities
    head: Tensor  # [V, 1 + L, H, W]: density logit + latent (conv_last)


class NestedDepthDecoder(nn.Module):
    """Inputs [feature 1/2, cost-volume stages 1/4..1/32] -> `DecoderOutput`."""

    def __init__(self, in_channels: list[int], widths: tuple[int, ...], head: int,
                 candidates: int, near: float, far: float):  # fmt: skip
        super().__init__()
        self.convs = nn.ModuleDict()
        for j in range(1, LEVELS + 1):
            for i in range(LEVELS - j, -1, -1):
                c_out = widths[i]
                self.convs[f"diag_conv_{i + 1}{j - 1}"] = ReleasedBlock(
                    in_channels[i + 1] if j == 1 else widths[i + 1], c_out
                )
                self.convs[f"right_conv_{i}{j - 1}"] = ReleasedBlock(
                    in_channels[i] if j == 1 else widths[i], c_out
                )
                total = 2 * c_out
                if i + j != LEVELS:
                    self.convs[f"up_conv_{i + 1}{j}"] = ReleasedBlock(widths[i + 1], c_out)
                    total += c_out
                self.convs[f"in_conv_{i}{j}"] = double_block(total, c_out)
                self.convs[f"output_{i}"] = nn.Sequential(
                    ReleasedBlock(c_out, c_out) if i else nn.Identity(), nn.Conv2d(c_out, head, 1)
                )
        self.conv_depth = nn.ModuleDict(
            {
                str(i): nn.Sequential(
                    ReleasedBlock(head, candidates), nn.Conv2d(candidates, candidates, 1)
                )
                for i in range(LEVELS)
            }
        )
        self.conv_last = nn.Sequential(
            ReleasedBlock(head, LAST_WIDTH), nn.Conv2d(LAST_WIDTH, head, 1)
        )
        ramp = torch.linspace(0.0, 1.0, candidates)
        log_candidates = torch.tensor(math.log(near)) + ramp * torch.tensor(math.log(far / near))
        self.register_buffer("log_candidates", log_candidates[:, None, None], persistent=False)

    def nodes(self, inputs: list[Tensor]) -> Tensor:
        """The nested decoder's node (0, 4) at scale 1/2."""
        prev = list(inputs)
        for j in range(1, LEVELS + 1):
            row: dict[int, Tensor] = {}
            for i in range(LEVELS - j, -1, -1):
                parts = [
                    self.convs[f"right_conv_{i}{j - 1}"](prev[i]),
                    upsample2(self.convs[f"diag_conv_{i + 1}{j - 1}"](prev[i + 1])),
                ]
                if i + j != LEVELS:
                    parts.append(upsample2(self.convs[f"up_conv_{i + 1}{j}"](row[i + 1])))
                row[i] = self.convs[f"in_conv_{i}{j}"](torch.cat(parts, 1))
            prev = [row[i] for i in range(LEVELS - j + 1)]
        return prev[0]

    def forward(self, inputs: list[Tensor]) -> DecoderOutput:
        half = self.convs["output_0"](self.nodes(inputs))  # [V, 1 + L, H/2, W/2]
        probs = self.conv_depth["0"](half).softmax(dim=1)
        log_depth = (self.log_candidates * probs).sum(1, keepdim=True)
        up = dict(scale_factor=2, mode="bilinear", align_corners=True)
        return DecoderOutput(
            depth_probs=probs,
            depth_half=log_depth.exp(),
            depth=nn.functional.interpolate(log_depth, **up).exp(),
            confidence=nn.functional.interpolate(probs, **up).amax(1, keepdim=True),
            head=self.conv_last(upsample2(half)),
        )
