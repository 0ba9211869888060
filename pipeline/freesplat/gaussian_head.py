"""Gaussian head: fused latents -> opacity, scale, rotation, SH colour and language code.

One ReLU -> Linear layer, as released; the language code is C more outputs of it with no
activation. Rotation and SH are predicted in the frame of the view that created the
Gaussian and turned into world space with that view's rotation (quaternion product here,
view directions rotated back into the frame when the SH are evaluated).
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor, nn

from pipeline.artifacts.gaussians import SH_C0
from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.fusion import Triplets
from pipeline.freesplat.geometry import matrix_to_quaternion, quaternion_multiply


@dataclasses.dataclass
class Gaussians:
    """The scene's N Gaussians in the rasterizer's conventions."""

    means: Tensor  # [N, 3] world
    quats: Tensor  # [N, 4] wxyz, world
    scales: Tensor  # [N, 3] linear
    opacities: Tensor  # [N] in (0, 1)
    sh: Tensor  # [N, (degree + 1)^2, 3] in the Gaussian's frame
    frame: Tensor  # [N, 3, 3] frame-to-world rotation of the SH
    codes: Tensor  # [N, C]


def sh_damping(degree: int) -> Tensor:
    """[(degree + 1)^2] multipliers: 1 for l = 0, 0.1 * 0.25^l above (as released)."""
    per_degree = [1.0] + [0.1 * 0.25**deg for deg in range(1, degree + 1)]
    return torch.tensor([per_degree[d] for d in range(degree + 1) for _ in range(2 * d + 1)])


class GaussianHead(nn.Module):
    """ReLU -> Linear(L -> 1 + 3 + 4 + 3 (degree + 1)^2 + C)."""

    def __init__(self, cfg: FreeSplatConfig):
        super().__init__()
        self.cfg = cfg
        self.n_sh = (cfg.sh_degree + 1) ** 2
        self.linear = nn.Linear(cfg.latent_dim, 1 + 3 + 4 + 3 * self.n_sh + cfg.code_dim)
        self.register_buffer("damping", sh_damping(cfg.sh_degree), persistent=False)

    def forward(self, t: Triplets) -> Gaussians:
        out = self.linear(torch.relu(t.latent))
        opacity, scale, rot, sh, codes = out.split([1, 3, 4, 3 * self.n_sh, self.cfg.code_dim], -1)
        cfg = self.cfg
        size = (cfg.scale_min + cfg.scale_range * scale.sigmoid()) * 0.1  # in footprints
        local = nn.functional.normalize(rot, dim=-1)
        sh = sh.reshape(-1, self.n_sh, 3) * self.damping[:, None]
        if cfg.color_from_pixels:  # the DC term renders as C0 * dc + 0.5 (render.sh_colors)
            sh = torch.cat([sh[:, :1] + ((t.rgb - 0.5) / SH_C0)[:, None], sh[:, 1:]], dim=1)
        return Gaussians(
            means=t.means,
            quats=quaternion_multiply(matrix_to_quaternion(t.frame), local),
            scales=size * (t.depth * t.footprint)[:, None],  # metres per pixel at that depth
            opacities=opacity.squeeze(-1).sigmoid(),
            sh=sh,
            frame=t.frame,
            codes=codes,
        )
