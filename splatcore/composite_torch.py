"""Reference compositor in plain PyTorch (CPU or CUDA); autograd provides the backward.

All tiles advance together, one chunk of their depth-sorted Gaussians per step, so memory per
step is [tiles, tile pixels, chunk]; tiles that are exhausted or fully opaque drop out. When the
activations autograd would keep for the whole pass exceed `CHECKPOINT_ABOVE_BYTES`, each step is
checkpointed, so autograd keeps only the per-pixel transmittance between steps and the backward
pass recomputes the step; below it (small images, as in training at 32 x 32) nothing is
recomputed, which halves the backward time.
"""

from functools import partial

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from .binning import Bins
from .precision import channel_matmul
from .project import Projected

ALPHA_MAX = 0.99  # as in 3DGS (Inria); gsplat uses 0.999
ALPHA_MIN = 1 / 255  # Gaussians fainter than this at a pixel are skipped
T_STOP = 1e-4  # a pixel stops before the Gaussian that would bring T to this or below
CHUNK = 128  # Gaussians per tile per step (128 measured 6x faster than 32 on CPU)
CHECKPOINT_ABOVE_BYTES = 1 << 30  # activations kept for backward beyond this: checkpoint steps
BYTES_KEPT_PER_PAIR = 16 * 4  # about 16 float32 [tiles, pixels, chunk] tensors per step


def activation_bytes(counts: Tensor, n_pix: int, n_channels: int) -> int:
    """What autograd keeps over the whole pass without checkpoints: every (tile, pixel, chunk
    slot) pair of every step, plus each step's gathered values (an upper bound: no early stop)."""
    slots = int((-(-counts // CHUNK)).sum()) * CHUNK
    return slots * (n_pix * BYTES_KEPT_PER_PAIR + n_channels * 4)


def tile_pixel_centres(bins: Bins) -> tuple[Tensor, Tensor]:
    """Pixel centres [tiles, P, 2] (+0.5 convention) and their in-image mask [tiles, P]."""
    tile_size = bins.tile_size
    tile = torch.arange(bins.offsets.numel() - 1, device=bins.offsets.device)
    local = torch.arange(tile_size * tile_size, device=tile.device)
    px = (tile % bins.tiles_x * tile_size)[:, None] + local % tile_size
    py = (tile // bins.tiles_x % bins.tiles_y * tile_size)[:, None] + local // tile_size
    return torch.stack([px, py], dim=-1) + 0.5, (px < bins.width) & (py < bins.height)


def tiles_to_image(tiled: Tensor, bins: Bins) -> Tensor:
    """[C * tiles, P, D] in tile order to [C, H, W, D]."""
    tile_size = bins.tile_size
    channels = tiled.shape[-1]
    image = tiled.reshape(-1, bins.tiles_y, bins.tiles_x, tile_size, tile_size, channels)
    image = image.permute(0, 1, 3, 2, 4, 5)
    image = image.reshape(-1, bins.tiles_y * tile_size, bins.tiles_x * tile_size, channels)
    return image[:, : bins.height, : bins.width]


def _composite_chunk(
    means2d: Tensor,
    conics: Tensor,
    opacities: Tensor,
    values: Tensor,
    depths: Tensor,
    cam: Tensor,
    gid: Tensor,
    valid: Tensor,
    centres: Tensor,
    t_in: Tensor,
    done: Tensor,
    precision: str,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """One chunk for A tiles: Gaussians gid [A, K] (valid where real) at centres [A, P, 2].

    Returns value and depth contributions [A, P, D], [A, P], transmittance after the chunk and
    which pixels reached the stop rule [A, P].
    """
    dx, dy = (centres[:, :, None, :] - means2d[cam, gid][:, None]).unbind(-1)  # [A, P, K]
    a, b, c = conics[cam, gid][:, None].unbind(-1)
    power = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = (opacities[gid][:, None] * torch.exp(-power)).clamp(max=ALPHA_MAX)
    alpha = torch.where(valid[:, None] & (alpha >= ALPHA_MIN), alpha, 0.0)

    t_after = t_in[..., None] * torch.cumprod(1 - alpha, dim=-1)  # [A, P, K]
    keep = (t_after > T_STOP) & ~done[..., None]
    t_before = torch.cat([t_in[..., None], t_after[..., :-1]], dim=-1)
    weights = torch.where(keep, t_before * alpha, 0.0)
    return (
        channel_matmul(weights, values[gid], precision),
        (weights * depths[cam, gid][:, None]).sum(-1),
        t_in * torch.where(keep, 1 - alpha, 1.0).prod(-1),
        (t_after <= T_STOP).any(-1),
    )


def composite(
    proj: Projected, opacities: Tensor, values: Tensor, bins: Bins, precision: str = "ieee"
) -> tuple[Tensor, ...]:
    """Front-to-back alpha compositing of values [N, D] and camera depths over the bins.

    Returns the composited values [C, H, W, D], depth [C, H, W, 1] and alpha [C, H, W, 1].
    """
    n_tiles = bins.offsets.numel() - 1
    tiles_per_cam = bins.tiles_x * bins.tiles_y
    centres, inside = tile_pixel_centres(bins)
    centres = centres.to(values.dtype)
    starts, counts = bins.offsets[:-1], bins.offsets[1:] - bins.offsets[:-1]
    n_pix = bins.tile_size**2
    inputs = (proj.means2d, proj.conics, opacities, values, proj.depths)
    step = _composite_chunk
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in inputs)
    if needs_grad and activation_bytes(counts, n_pix, values.shape[1]) > CHECKPOINT_ABOVE_BYTES:
        step = partial(checkpoint, _composite_chunk, use_reentrant=False)

    out = values.new_zeros(n_tiles, n_pix, values.shape[1])
    depth = values.new_zeros(n_tiles, n_pix)
    trans = values.new_ones(n_tiles, n_pix)
    done = ~inside
    for first in range(0, int(counts.max()) if n_tiles else 0, CHUNK):
        act = torch.nonzero((counts > first) & ~done.all(1)).squeeze(1)  # [A]
        if act.numel() == 0:
            break
        rank = first + torch.arange(CHUNK, device=act.device)
        valid = rank < counts[act, None]  # [A, K]
        gid = bins.gauss_ids[(starts[act, None] + rank).clamp(max=bins.gauss_ids.numel() - 1)]
        cam = (act // tiles_per_cam)[:, None]
        contrib, depth_contrib, t_out, stopped = step(
            *inputs, cam, gid, valid, centres[act], trans[act], done[act], precision
        )
        out.index_add_(0, act, contrib)
        depth.index_add_(0, act, depth_contrib)
        trans.index_copy_(0, act, t_out)
        done[act] |= stopped

    alpha = 1 - trans
    return (
        tiles_to_image(out, bins),
        tiles_to_image(depth[..., None], bins),
        tiles_to_image(alpha[..., None], bins),
    )
