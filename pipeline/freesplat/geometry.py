"""Pinhole geometry in the project's conventions: OpenCV axes, camera-to-world poses,
pixel intrinsics with pixel centres at +0.5."""

from __future__ import annotations

import torch
from torch import Tensor


def pixel_centres(h: int, w: int, like: Tensor) -> Tensor:
    """Homogeneous pixel centres [h * w, 3] (u + 0.5, v + 0.5, 1), row-major."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=like.dtype, device=like.device) + 0.5,
        torch.arange(w, dtype=like.dtype, device=like.device) + 0.5,
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)


def backproject(depth: Tensor, K: Tensor, c2w: Tensor) -> Tensor:
    """depth [V, ..., h, w] -> world points [V, ..., h * w, 3] at the pixel centres of view
    V's own camera (K [V, 3, 3], c2w [V, 4, 4]); the middle dims are e.g. depth planes."""
    v, h, w = depth.shape[0], *depth.shape[-2:]
    ones = (1,) * (depth.dim() - 3)
    rays = pixel_centres(h, w, depth) @ torch.linalg.inv(K).transpose(1, 2)  # [V, P, 3], z = 1
    cam = rays.reshape(v, *ones, h * w, 3) * depth.reshape(*depth.shape[:-2], h * w, 1)
    rot = c2w[:, :3, :3].reshape(v, *ones, 3, 3)
    return cam @ rot.transpose(-1, -2) + c2w[:, :3, 3].reshape(v, *ones, 1, 3)


def project(points: Tensor, K: Tensor, w2c: Tensor) -> tuple[Tensor, Tensor]:
    """World points [..., P, 3] -> pixel coordinates [..., P, 2] and camera depth z [..., P].

    K [..., 3, 3] and w2c [..., 4, 4] broadcast against the points' leading dims.
    """
    cam = points @ w2c[..., :3, :3].transpose(-1, -2) + w2c[..., None, :3, 3]
    z = cam[..., 2]
    pix = cam @ K.transpose(-1, -2)
    return pix[..., :2] / z.clamp(min=1e-6)[..., None], z


def scale_intrinsics(K: Tensor, sx: float, sy: float) -> Tensor:
    """Intrinsics of the same cameras on an image resized by (sx, sy) (pixel centres kept)."""
    scaled = K.clone()
    scaled[..., 0, :] *= sx
    scaled[..., 1, :] *= sy
    return scaled


def camera_distance(c2w: Tensor) -> Tensor:
    """[V, V] centre distance (metres) plus relative rotation angle (radians), SimpleRecon's."""
    centres = c2w[:, :3, 3]
    rot = c2w[:, :3, :3]
    relative = rot.transpose(1, 2)[:, None] @ rot[None]  # [V, V, 3, 3] R_i^T R_j
    trace = relative.diagonal(dim1=-2, dim2=-1).sum(-1)
    angle = torch.arccos(((trace - 1) / 2).clamp(-1.0, 1.0))
    return torch.cdist(centres, centres) + angle


def matrix_to_quaternion(rot: Tensor, grad: bool = False) -> Tensor:
    """Rotation matrices [..., 3, 3] -> unit quaternions [..., 4] (wxyz, w >= 0); a gradient
    only with `grad`.

    Shepperd's method: build the candidate from the largest of w, x, y, z for stability.
    """
    m = rot if grad else rot.detach()
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    candidates = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2],
                         m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                         m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                         1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                         m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # fmt: skip  # [..., 4, 4]: row j is 4 * q_j * q
    best = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                        1 - m00 - m11 + m22], -1).argmax(-1)  # fmt: skip
    q = candidates.gather(-2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = torch.nn.functional.normalize(q, dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a * b of wxyz quaternions [..., 4] (rotation b, then a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )
