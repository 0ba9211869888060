"""Camera helpers in the rasterizer's conventions (OpenCV axes, world-to-camera, pixel K)."""

import math

import torch
from torch import Tensor


def look_at(eye: Tensor, target: Tensor, up: tuple[float, float, float] = (0, 0, 1)) -> Tensor:
    """World-to-camera [4, 4] for a camera at `eye` facing `target` (x right, y down, z ahead)."""
    forward = torch.nn.functional.normalize(target - eye, dim=0)
    world_up = torch.tensor(up, dtype=eye.dtype, device=eye.device)
    right = torch.nn.functional.normalize(torch.linalg.cross(forward, world_up), dim=0)
    rot = torch.stack([right, torch.linalg.cross(forward, right), forward])
    view = torch.eye(4, dtype=eye.dtype, device=eye.device)
    view[:3, :3] = rot
    view[:3, 3] = -rot @ eye
    return view


def orbit(n_views: int, radius: float, height: float, width: int, image_height: int,
          fov_deg: float = 60.0) -> tuple[Tensor, Tensor]:  # fmt: skip
    """`n_views` cameras on a circle around the origin, all looking at it: viewmats, Ks."""
    angles = torch.arange(n_views, dtype=torch.float64) * (2 * math.pi / n_views)
    eyes = torch.stack([radius * angles.cos(), radius * angles.sin(), height + 0 * angles], 1)
    viewmats = torch.stack([look_at(eye, torch.zeros(3, dtype=eye.dtype)) for eye in eyes])
    focal = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    K = torch.tensor([[focal, 0, width / 2], [0, focal, image_height / 2], [0, 0, 1]])
    return viewmats.float(), K.expand(n_views, 3, 3).float()
