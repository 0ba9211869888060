"""Rendering target views with `splatcore.rasterize`: RGB (from SH) and codes in one pass."""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

import splatcore
from pipeline.freesplat.gaussian_head import SH_C0, Gaussians

# Real SH basis constants up to degree 2 (as in 3DGS's sh_utils); SH_C0 is the head's.
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005,
         -1.0925484305920792, 0.5462742152960396)  # fmt: skip


def sh_basis(dirs: Tensor, degree: int) -> Tensor:
    """Unit directions [N, 3] -> real SH basis [N, (degree + 1)^2] (3DGS sign convention)."""
    x, y, z = dirs.unbind(-1)
    basis = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        basis += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        basis += [
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2 * z * z - x * x - y * y),
            SH_C2[3] * x * z,
            SH_C2[4] * (x * x - y * y),
        ]
    return torch.stack(basis, dim=-1)


def sh_colors(g: Gaussians, camera_centre: Tensor) -> Tensor:
    """RGB [N, 3] seen from `camera_centre` [3]: SH at the view direction in each frame."""
    degree = int(g.sh.shape[1] ** 0.5) - 1
    dirs = torch.nn.functional.normalize(g.means - camera_centre, dim=-1)
    local = (dirs[:, None, :] @ g.frame).squeeze(1)  # R^T d: world -> the Gaussian's frame
    rgb = (sh_basis(local, degree)[:, :, None] * g.sh).sum(1)
    return (rgb + 0.5).clamp(min=0.0)


@dataclasses.dataclass
class Rendered:
    rgb: Tensor  # [T, H, W, 3]
    codes: Tensor  # [T, H, W, C]
    depth: Tensor  # [T, H, W] alpha-normalised
    alpha: Tensor  # [T, H, W]


def render(g: Gaussians, c2w: Tensor, K: Tensor, size: tuple[int, int]) -> Rendered:
    """Render T target cameras (c2w [T, 4, 4], K [T, 3, 3]) on a black background.

    One rasterizer call per camera, because the SH colour depends on the view direction.
    """
    h, w = size
    viewmats = torch.linalg.inv(c2w)
    parts = []
    for t in range(c2w.shape[0]):
        out = splatcore.rasterize(
            g.means, g.quats, g.scales, g.opacities, sh_colors(g, c2w[t, :3, 3]), g.codes,
            viewmats[t : t + 1], K[t : t + 1], w, h,
        )  # fmt: skip
        parts.append(out)
    alpha = torch.cat([p.alpha for p in parts])[..., 0]
    return Rendered(
        rgb=torch.cat([p.rgb for p in parts]),
        codes=torch.cat([p.features for p in parts]),
        depth=torch.cat([p.depth for p in parts])[..., 0] / alpha.clamp(min=1e-6),
        alpha=alpha,
    )
