"""EWA projection of 3D Gaussians to pixel-space 2D Gaussians (pinhole, OpenCV camera)."""

from dataclasses import dataclass

import torch
from torch import Tensor

# 3.33 sigma: opacity < 1 and the 1/255 alpha cut-off give exp(-r^2/2) >= 1/255, r <= 3.33.
EXTENT_SIGMAS = 3.33
# Jacobian evaluated with x/z, y/z clamped 30% beyond the frustum, as in 3DGS and gsplat.
FRUSTUM_MARGIN = 0.3


@dataclass
class Projected:
    """Per-camera 2D Gaussians; `radii == 0` marks culled ones."""

    means2d: Tensor  # [C, N, 2] pixels, pixel centres at +0.5
    conics: Tensor  # [C, N, 3] inverse 2D covariance (a, b, c)
    depths: Tensor  # [C, N] camera-space z
    radii: Tensor  # [C, N] int32 pixel extent (box half-size)


def quat_scale_to_covar(quats: Tensor, scales: Tensor) -> Tensor:
    """World covariances R diag(s)^2 R^T [N, 3, 3] from wxyz quaternions (any norm)."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    rot = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)  # fmt: skip
    m = rot * scales[:, None, :]
    return m @ m.transpose(-1, -2)


def project(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    near: float,
    far: float,
    eps2d: float,
) -> Projected:
    """Project N Gaussians into C cameras with the EWA (local affine) approximation."""
    rot, trans = viewmats[:, None, :3, :3], viewmats[:, None, :3, 3]  # [C, 1, 3, 3], [C, 1, 3]
    means_c = (rot @ means[None, :, :, None]).squeeze(-1) + trans  # [C, N, 3]
    covars_c = rot @ quat_scale_to_covar(quats, scales)[None] @ rot.transpose(-1, -2)
    x, y, z = means_c.unbind(-1)
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]

    in_range = (z > near) & (z < far)
    z_safe = torch.where(in_range, z, torch.ones_like(z))  # keeps culled entries finite
    margin_x, margin_y = FRUSTUM_MARGIN * width / (2 * fx), FRUSTUM_MARGIN * height / (2 * fy)
    tx = z_safe * torch.clamp(x / z_safe, -(cx / fx + margin_x), (width - cx) / fx + margin_x)
    ty = z_safe * torch.clamp(y / z_safe, -(cy / fy + margin_y), (height - cy) / fy + margin_y)
    zeros = torch.zeros_like(z)
    jac = torch.stack(
        [fx / z_safe, zeros, -fx * tx / z_safe**2, zeros, fy / z_safe, -fy * ty / z_safe**2],
        dim=-1,
    ).reshape(*z.shape, 2, 3)
    cov2d = jac @ covars_c @ jac.transpose(-1, -2)  # [C, N, 2, 2]
    a = cov2d[..., 0, 0] + eps2d  # eps2d: low-pass dilation, as in 3DGS
    b = cov2d[..., 0, 1]
    c = cov2d[..., 1, 1] + eps2d
    det = (a * c - b * b).clamp_min(1e-10)
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    means2d = torch.stack([fx * x / z_safe + cx, fy * y / z_safe + cy], dim=-1)

    with torch.no_grad():
        rx = torch.ceil(EXTENT_SIGMAS * a.sqrt())
        ry = torch.ceil(EXTENT_SIGMAS * c.sqrt())
        radius = torch.maximum(rx, ry)
        u, v = means2d.unbind(-1)
        on_image = (
            (u + radius > 0) & (u - radius < width) & (v + radius > 0) & (v - radius < height)
        )
        radii = torch.where(in_range & on_image, radius, 0).to(torch.int32)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii)
