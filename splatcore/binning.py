"""Tile binning: list, per (camera, tile), the Gaussians touching it in depth order."""

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Bins:
    """Depth-sorted intersections; tile t of camera c owns `gauss_ids[offsets[k]:offsets[k+1]]`,
    k = c * tiles_y * tiles_x + t (row-major tiles of `tile_size` pixels over the image)."""

    gauss_ids: Tensor  # [M] int64 Gaussian index per intersection
    offsets: Tensor  # [C * tiles_y * tiles_x + 1] int64
    width: int
    height: int
    tile_size: int
    tiles_x: int
    tiles_y: int


def bin_tiles(
    means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int, tile_size: int
) -> Bins:
    """Intersect each Gaussian's box with the tile grid and sort by (camera, tile, depth)."""
    n_cams = radii.shape[0]
    tiles_x, tiles_y = -(-width // tile_size), -(-height // tile_size)
    n_tiles = tiles_x * tiles_y
    with torch.no_grad():
        cam_ids, gauss_ids = torch.nonzero(radii > 0, as_tuple=True)
        r = radii[cam_ids, gauss_ids].to(means2d.dtype)
        centre = means2d[cam_ids, gauss_ids]
        lo = torch.floor((centre - r[:, None]) / tile_size).long()
        hi = torch.ceil((centre + r[:, None]) / tile_size).long()
        x0, x1 = lo[:, 0].clamp(0, tiles_x), hi[:, 0].clamp(0, tiles_x)
        y0, y1 = lo[:, 1].clamp(0, tiles_y), hi[:, 1].clamp(0, tiles_y)
        span_x = x1 - x0
        counts = span_x * (y1 - y0)

        pair = torch.repeat_interleave(torch.arange(len(counts), device=radii.device), counts)
        first = torch.cumsum(counts, 0) - counts
        k = torch.arange(len(pair), device=radii.device) - first[pair]
        tile = (y0[pair] + k // span_x[pair]) * tiles_x + x0[pair] + k % span_x[pair]

        # Depth rank over all (camera, Gaussian) pairs keeps the key an exact integer.
        depth_rank = torch.empty_like(cam_ids)
        depth_rank[torch.argsort(depths[cam_ids, gauss_ids].detach())] = torch.arange(
            len(cam_ids), device=radii.device
        )
        keys = (cam_ids[pair] * n_tiles + tile) * max(len(cam_ids), 1) + depth_rank[pair]
        order = torch.argsort(keys)
        tile_keys = (cam_ids[pair] * n_tiles + tile)[order]
        counts_per_tile = torch.bincount(tile_keys, minlength=n_cams * n_tiles)
        offsets = torch.zeros(n_cams * n_tiles + 1, dtype=torch.long, device=radii.device)
        offsets[1:] = torch.cumsum(counts_per_tile, 0)
    return Bins(gauss_ids[pair][order], offsets, width, height, tile_size, tiles_x, tiles_y)
