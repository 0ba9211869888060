"""A synthetic scene with known geometry: a textured wall seen by a short sideways dolly.

The wall is the plane z = WALL_Z in world coordinates; colour and the language code are
smooth functions of the point on it, so every view agrees on them. Views are written in the
views-store layout (with a real crop: the splat image is the centre of a wider frame) and
the 27x27 codes over the full frame in the targets-store layout.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import zarr

from pipeline.artifacts.views import Views, write_views
from pipeline.artifacts.zarr_groups import create_array, create_frames
from pipeline.core.fingerprint import stamp_store

WALL_Z = 3.0
FRAME_W, FRAME_H = 40, 32  # the full frame; the splat image is its centre 32 x 32
FOCAL = 30.0


def wall_colour(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """[..., 3] in [0, 1]: stripes and blobs at a few frequencies."""
    return np.stack(
        [
            0.5 + 0.4 * np.sin(3.0 * x + 1.0),
            0.5 + 0.4 * np.sin(2.0 * y + 0.5 * x),
            0.5 + 0.4 * np.cos(2.5 * x - 1.5 * y),
        ],
        axis=-1,
    )


def wall_code(x: np.ndarray, y: np.ndarray, dim: int) -> np.ndarray:
    """[..., dim] unit vectors varying smoothly over the wall."""
    k = np.arange(dim)
    code = np.cos(np.multiply.outer(x, 0.5 + 0.3 * k) + np.multiply.outer(y, 0.7 - 0.2 * k) + k)
    return code / np.linalg.norm(code, axis=-1, keepdims=True)


def camera(i: int) -> np.ndarray:
    """c2w of view i: 0.15 m steps along x with a small yaw, looking down +z at the wall."""
    yaw = math.radians(4.0 * math.sin(i))
    c2w = np.eye(4)
    c2w[:3, :3] = [[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0],
                   [-math.sin(yaw), 0, math.cos(yaw)]]  # fmt: skip
    c2w[:3, 3] = [0.15 * i - 0.5, 0.05 * math.cos(i), 0.0]
    return c2w


def hit_wall(c2w: np.ndarray, u: np.ndarray, v: np.ndarray, K: np.ndarray):
    """World points on the wall [..., 3] and their camera depth [...] for pixel coords u, v."""
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    world_dirs = rays @ c2w[:3, :3].T
    t = (WALL_Z - c2w[2, 3]) / world_dirs[..., 2]
    return c2w[:3, 3] + t[..., None] * world_dirs, t  # depth = t since ray z = 1


def write_scene(
    root: Path, name: str = "wall0000_00", frames: int = 6, code_dim: int = 8,
    context: np.ndarray | None = None,
):  # fmt: skip
    """Write `<root>/views/<name>.zarr` and `<root>/targets/<name>.zarr` (`context`: the
    context rows, default every frame); return both dirs."""
    x0 = (FRAME_W - 32) / 2
    K_full = np.array([[FOCAL, 0, FRAME_W / 2], [0, FOCAL, FRAME_H / 2], [0, 0, 1]])
    K = K_full.copy()
    K[0, 2] -= x0
    grid = np.arange(32) + 0.5
    u, v = np.meshgrid(grid, grid)
    cells = (np.arange(27) + 0.5) / 27
    cu, cv = np.meshgrid(cells * FRAME_W, cells * FRAME_H)
    c2ws = np.stack([camera(i) for i in range(frames)])
    rgb, depth, codes = [], [], []
    for c2w in c2ws:
        points, d = hit_wall(c2w, u, v, K)
        rgb.append(np.round(wall_colour(points[..., 0], points[..., 1]) * 255).astype(np.uint8))
        depth.append(d.astype(np.float32))
        full, _ = hit_wall(c2w, cu, cv, K_full)
        codes.append(wall_code(full[..., 0], full[..., 1], code_dim))
    views = Views(
        scene_id=name,
        frame_ids=np.arange(frames, dtype=np.int64) * 10,
        c2w=c2ws,
        K=np.repeat(K[None], frames, 0),
        rgb=np.stack(rgb),
        source_size=(FRAME_W, FRAME_H),
        crop=(x0 / FRAME_W, 0.0, 1 - x0 / FRAME_W, 1.0),
        depth=np.stack(depth),
        context=context,
    )
    write_views(root / "views" / f"{name}.zarr", views, {})
    group = zarr.open_group(root / "targets" / f"{name}.zarr", mode="w", zarr_format=3)
    codes = np.stack(codes).astype(np.float16)  # sharded by frame, as encode-targets writes
    create_frames(group, "codes", codes.shape, codes.dtype)[...] = codes
    create_array(group, "frame_ids", views.frame_ids.shape, "int64")[...] = views.frame_ids
    for store in (root / "views" / f"{name}.zarr", root / "targets" / f"{name}.zarr"):
        stamp_store(store, f"wall {name}")  # finished, as the stages leave their stores
    return root / "views", root / "targets"


def tiny_params(**overrides):
    """A tiny model and schedule that trains in about a second a step on a laptop CPU."""
    from pipeline.stages.train_splat import TrainSplatParams

    model = dict(
        backbone="lcnet_050", pretrained=False, latent_dim=16, num_views=4, num_planes=16,
        cv_channels=[16, 16, 32, 32], decoder_channels=[32, 16, 16, 16], depth_candidates=16,
        color_from_pixels=True,
    )  # fmt: skip
    values = dict(
        steps=30, context_views=2, target_views=1, lr=5e-3, pct_start=0.1, grad_clip=1.0,
        lpips_net="alex", model=model, checkpoint_every=1000, keep_checkpoints=2,
        eval_targets=0,
    )  # fmt: skip
    return TrainSplatParams(**{**values, **overrides})
