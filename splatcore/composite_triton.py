"""Fused Triton compositor: one forward and two backward kernels bound by one autograd.Function.

Each program owns one (camera, tile) and walks its depth-sorted Gaussians front to back in
chunks of BLOCK_K. Per chunk it evaluates alpha [P, K] for the P tile pixels, the transmittance
by a cumulative product along K, the weights W = T * alpha, and composites one block of
BLOCK_D channels as the matrix product W @ values[K, BLOCK_D] (`tl.dot`). A channel-block grid
axis keeps each program's accumulator at [P, BLOCK_D].

The backward is split in two passes so that neither holds the other's state:
- the value pass (same grid as the forward) keeps its block of dL/dout [P, BLOCK_D] in
  registers and adds W^T @ dL/dout to the values' gradient;
- the geometry pass (one program per tile) forms dL/dW = dL/dout @ values^T over all channel
  blocks, gets the "behind" term from the saved output minus a running prefix, and adds the
  gradients of the 2D means, conics, opacities and depths.
Both repeat the forward's front-to-back walk, so the stop rule is reproduced exactly. Gradients
are accumulated with atomics.
"""

import torch
import triton
import triton.language as tl
from torch import Tensor
from triton.runtime.interpreter import InterpretedFunction

from . import composite_torch as ref
from .binning import Bins
from .launch import LAUNCHES, kernel_constexprs
from .project import Projected

# Same compositing constants as the reference; jit code may only read constexpr globals.
ALPHA_MAX = tl.constexpr(ref.ALPHA_MAX)
ALPHA_MIN = tl.constexpr(ref.ALPHA_MIN)
T_STOP = tl.constexpr(ref.T_STOP)


@triton.jit
def _chunk_ids(cur, end, ids_ptr, BLOCK_K: tl.constexpr):
    """Which of the next BLOCK_K entries exist, and their Gaussian ids [K]."""
    k = cur + tl.arange(0, BLOCK_K)
    kmask = k < end
    return kmask, tl.load(ids_ptr + k, mask=kmask, other=0)


@triton.jit
def _chunk_alpha(gid, kmask, cam, n_gauss, means2d_ptr, conics_ptr, opac_ptr, px, py):
    """Load one chunk of Gaussians and evaluate their alpha at the tile pixels [P, K]."""
    base = cam * n_gauss + gid
    mx = tl.load(means2d_ptr + base * 2, mask=kmask, other=0.0)
    my = tl.load(means2d_ptr + base * 2 + 1, mask=kmask, other=0.0)
    ca = tl.load(conics_ptr + base * 3, mask=kmask, other=0.0)
    cb = tl.load(conics_ptr + base * 3 + 1, mask=kmask, other=0.0)
    cc = tl.load(conics_ptr + base * 3 + 2, mask=kmask, other=0.0)
    opac = tl.load(opac_ptr + gid, mask=kmask, other=0.0)
    dx = px[:, None] - mx[None, :]
    dy = py[:, None] - my[None, :]
    power = 0.5 * (ca[None, :] * dx * dx + cc[None, :] * dy * dy) + cb[None, :] * dx * dy
    falloff = tl.exp(-power)
    raw = opac[None, :] * falloff
    alpha = tl.minimum(raw, ALPHA_MAX)
    alpha = tl.where(kmask[None, :] & (alpha >= ALPHA_MIN), alpha, 0.0)
    return base, dx, dy, ca, cb, cc, falloff, raw, alpha


@triton.jit
def _chunk_weights(alpha, trans, done):
    """Apply the stop rule to one chunk: which entries composite, T before each, weights."""
    t_after = trans[:, None] * tl.cumprod(1.0 - alpha, axis=1)
    keep = (t_after > T_STOP) & (done[:, None] == 0) & (alpha > 0.0)
    t_before = t_after / (1.0 - alpha)
    weights = tl.where(keep, t_before * alpha, 0.0)
    new_trans = tl.minimum(trans, tl.min(tl.where(keep, t_after, 1.0), axis=1))
    stopped = tl.max(((t_after <= T_STOP) & (alpha > 0.0)).to(tl.int32), axis=1)
    return keep, t_before, weights, new_trans, done | stopped


@triton.jit
def _tile_setup(
    offsets_ptr, width, height, tiles_x, tiles_per_cam, TILE: tl.constexpr, PIXELS: tl.constexpr
):
    """This program's camera, pixel coordinates [P], in-image mask and Gaussian range.

    Program axis 0 enumerates (tile, block of PIXELS consecutive pixels of the tile)."""
    tile_id = tl.program_id(0) // (TILE * TILE // PIXELS)
    cam = tile_id // tiles_per_cam
    tile = tile_id % tiles_per_cam
    p = tl.program_id(0) % (TILE * TILE // PIXELS) * PIXELS + tl.arange(0, PIXELS)
    x = (tile % tiles_x) * TILE + p % TILE
    y = (tile // tiles_x) * TILE + p // TILE
    inside = (x < width) & (y < height)
    pix = (cam * height + y) * width + x
    start = tl.load(offsets_ptr + tile_id)
    end = tl.load(offsets_ptr + tile_id + 1)
    return cam, x.to(tl.float32) + 0.5, y.to(tl.float32) + 0.5, inside, pix, start, end


@triton.jit
def _forward_kernel(
    means2d_ptr, conics_ptr, opac_ptr, values_ptr, depths_ptr, ids_ptr, offsets_ptr,
    out_ptr, depth_out_ptr, alpha_out_ptr,
    n_gauss, n_channels, width, height, tiles_x, tiles_per_cam,
    TILE: tl.constexpr, PIXELS: tl.constexpr, BLOCK_K: tl.constexpr, BLOCK_D: tl.constexpr,
    PRECISION: tl.constexpr,
):  # fmt: skip
    cam, px, py, inside, pix, cur, end = _tile_setup(
        offsets_ptr, width, height, tiles_x, tiles_per_cam, TILE, PIXELS
    )
    ch = tl.program_id(1) * BLOCK_D + tl.arange(0, BLOCK_D)
    chmask = ch < n_channels
    trans = tl.full([PIXELS], 1.0, tl.float32)
    done = (~inside).to(tl.int32)
    acc = tl.zeros([PIXELS, BLOCK_D], tl.float32)
    depth = tl.zeros([PIXELS], tl.float32)
    while (cur < end) & (tl.min(done, axis=0) == 0):
        kmask, gid = _chunk_ids(cur, end, ids_ptr, BLOCK_K)
        base, _, _, _, _, _, _, _, alpha = _chunk_alpha(
            gid, kmask, cam, n_gauss, means2d_ptr, conics_ptr, opac_ptr, px, py
        )
        _, _, weights, trans, done = _chunk_weights(alpha, trans, done)
        vmask = kmask[:, None] & chmask[None, :]
        values = tl.load(values_ptr + gid[:, None] * n_channels + ch[None, :], vmask, other=0.0)
        acc = tl.dot(weights, values, acc, input_precision=PRECISION)
        z = tl.load(depths_ptr + base, mask=kmask, other=0.0)
        depth += tl.sum(weights * z[None, :], axis=1)
        cur += BLOCK_K
    omask = inside[:, None] & chmask[None, :]
    tl.store(out_ptr + pix[:, None] * n_channels + ch[None, :], acc, mask=omask)
    if tl.program_id(1) == 0:
        tl.store(depth_out_ptr + pix, depth, mask=inside)
        tl.store(alpha_out_ptr + pix, 1.0 - trans, mask=inside)


@triton.jit
def _pixel_sum_of_products(
    weights, v_out, PIXELS: tl.constexpr, BLOCK_K: tl.constexpr, BLOCK_D: tl.constexpr,
    PRECISION: tl.constexpr,
):  # fmt: skip
    """W^T @ dL/dout [K, BLOCK_D], a sum over the P pixels.

    tf32: one tensor-core product. ieee: a batch of 16-pixel slabs, then a sum over slabs, as
    an FMA product whose reduction spans all P pixels would hold them all in every thread."""
    if PRECISION == "ieee":
        w = tl.permute(tl.reshape(weights, [PIXELS // 16, 16, BLOCK_K]), [0, 2, 1])
        g = tl.reshape(v_out, [PIXELS // 16, 16, BLOCK_D])
        return tl.sum(tl.dot(w, g, input_precision="ieee"), axis=0)
    else:
        return tl.dot(tl.trans(weights), v_out, input_precision=PRECISION)


@triton.jit
def _backward_values_kernel(
    means2d_ptr, conics_ptr, opac_ptr, ids_ptr, offsets_ptr, v_out_ptr, v_values_ptr,
    n_gauss, n_channels, width, height, tiles_x, tiles_per_cam,
    TILE: tl.constexpr, PIXELS: tl.constexpr, BLOCK_K: tl.constexpr, BLOCK_D: tl.constexpr,
    PRECISION: tl.constexpr,
):  # fmt: skip
    """dL/dvalues for one channel block: W^T @ dL/dout, dL/dout held for the whole walk."""
    cam, px, py, inside, pix, cur, end = _tile_setup(
        offsets_ptr, width, height, tiles_x, tiles_per_cam, TILE, PIXELS
    )
    ch = tl.program_id(1) * BLOCK_D + tl.arange(0, BLOCK_D)
    chmask = ch < n_channels
    gmask = inside[:, None] & chmask[None, :]
    v_out = tl.load(v_out_ptr + pix[:, None] * n_channels + ch[None, :], gmask, other=0.0)
    trans = tl.full([PIXELS], 1.0, tl.float32)
    done = (~inside).to(tl.int32)
    while (cur < end) & (tl.min(done, axis=0) == 0):
        kmask, gid = _chunk_ids(cur, end, ids_ptr, BLOCK_K)
        _, _, _, _, _, _, _, _, alpha = _chunk_alpha(
            gid, kmask, cam, n_gauss, means2d_ptr, conics_ptr, opac_ptr, px, py
        )
        _, _, weights, trans, done = _chunk_weights(alpha, trans, done)
        v_values = _pixel_sum_of_products(weights, v_out, PIXELS, BLOCK_K, BLOCK_D, PRECISION)
        vmask = kmask[:, None] & chmask[None, :]
        tl.atomic_add(v_values_ptr + gid[:, None] * n_channels + ch[None, :], v_values, vmask)
        cur += BLOCK_K


@triton.jit
def _backward_geometry_kernel(
    means2d_ptr, conics_ptr, opac_ptr, values_ptr, depths_ptr, ids_ptr, offsets_ptr,
    alpha_out_ptr, v_out_ptr, v_depth_out_ptr, v_alpha_out_ptr, behind_total_ptr,
    v_means2d_ptr, v_conics_ptr, v_opac_ptr, v_depths_ptr,
    n_gauss, n_channels, width, height, tiles_x, tiles_per_cam,
    TILE: tl.constexpr, PIXELS: tl.constexpr, BLOCK_K: tl.constexpr, BLOCK_D: tl.constexpr,
    PRECISION: tl.constexpr,
):  # fmt: skip
    """dL/d(means2d, conics, opacities, depths) through dL/dW, summed over all channel blocks."""
    cam, px, py, inside, pix, cur, end = _tile_setup(
        offsets_ptr, width, height, tiles_x, tiles_per_cam, TILE, PIXELS
    )
    t_final = 1.0 - tl.load(alpha_out_ptr + pix, mask=inside, other=1.0)
    v_depth = tl.load(v_depth_out_ptr + pix, mask=inside, other=0.0)
    v_alpha = tl.load(v_alpha_out_ptr + pix, mask=inside, other=0.0)
    # sum over composited Gaussians of weight * (dL/dout . value); what lies behind = total - prefix
    total = tl.load(behind_total_ptr + pix, mask=inside, other=0.0)
    prefix = tl.zeros([PIXELS], tl.float32)
    trans = tl.full([PIXELS], 1.0, tl.float32)
    done = (~inside).to(tl.int32)
    while (cur < end) & (tl.min(done, axis=0) == 0):
        # dL/dweight [P, K] first, while no per-Gaussian geometry is live
        kmask, gid = _chunk_ids(cur, end, ids_ptr, BLOCK_K)
        z = tl.load(depths_ptr + cam * n_gauss + gid, mask=kmask, other=0.0)
        v_w = v_depth[:, None] * z[None, :]
        for d0 in range(0, n_channels, BLOCK_D):
            ch = d0 + tl.arange(0, BLOCK_D)
            vmask = kmask[:, None] & (ch[None, :] < n_channels)
            gmask = inside[:, None] & (ch[None, :] < n_channels)
            v_out = tl.load(v_out_ptr + pix[:, None] * n_channels + ch[None, :], gmask, other=0.0)
            values = tl.load(values_ptr + gid[:, None] * n_channels + ch[None, :], vmask, other=0.0)
            v_w = tl.dot(v_out, tl.trans(values), v_w, input_precision=PRECISION)

        base, dx, dy, ca, cb, cc, falloff, raw, alpha = _chunk_alpha(
            gid, kmask, cam, n_gauss, means2d_ptr, conics_ptr, opac_ptr, px, py
        )
        keep, t_before, weights, trans, done = _chunk_weights(alpha, trans, done)
        tl.atomic_add(v_depths_ptr + base, tl.sum(weights * v_depth[:, None], axis=0), mask=kmask)
        contrib = weights * v_w
        behind = total[:, None] - prefix[:, None] - tl.cumsum(contrib, axis=1)
        prefix += tl.sum(contrib, axis=1)
        v_alpha_k = t_before * v_w + (v_alpha[:, None] * t_final[:, None] - behind) / (1.0 - alpha)
        v_raw = tl.where(keep & (raw <= ALPHA_MAX), v_alpha_k, 0.0)  # clamp blocks the gradient
        v_power = -v_raw * raw
        tl.atomic_add(v_opac_ptr + gid, tl.sum(v_raw * falloff, axis=0), mask=kmask)
        v_conics = v_conics_ptr + base * 3
        tl.atomic_add(v_conics, tl.sum(0.5 * dx * dx * v_power, axis=0), mask=kmask)
        tl.atomic_add(v_conics + 1, tl.sum(dx * dy * v_power, axis=0), mask=kmask)
        tl.atomic_add(v_conics + 2, tl.sum(0.5 * dy * dy * v_power, axis=0), mask=kmask)
        v_mx = -tl.sum(v_power * (ca[None, :] * dx + cb[None, :] * dy), axis=0)
        v_my = -tl.sum(v_power * (cb[None, :] * dx + cc[None, :] * dy), axis=0)
        tl.atomic_add(v_means2d_ptr + base * 2, v_mx, mask=kmask)
        tl.atomic_add(v_means2d_ptr + base * 2 + 1, v_my, mask=kmask)
        cur += BLOCK_K


def _launch(kernel, name: str, n_tiles: int, tile_size: int, n_channels: int, precision: str,
            *args) -> None:  # fmt: skip
    """Launch one kernel over (tile, pixel block) x channel block, configured by `launch`.

    The geometry pass sums over every channel block itself, so its grid has one."""
    constexprs = kernel_constexprs(name, tile_size, n_channels, precision)
    programs = n_tiles * (tile_size * tile_size // constexprs["PIXELS"])
    channel_blocks = triton.cdiv(n_channels, constexprs["BLOCK_D"])
    grid = (programs, 1 if name == "backward_geometry" else channel_blocks)
    kernel[grid](*args, **constexprs, num_warps=LAUNCHES[name].num_warps)


class _Composite(torch.autograd.Function):
    """Thin binding: forward launches the forward kernel, backward the two backward passes."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, values, depths, gauss_ids, offsets, layout, prec):
        n_cams, n_gauss = depths.shape
        n_channels = values.shape[1]
        width, height, tile_size, tiles_x, tiles_per_cam = layout
        tiles = (n_cams * tiles_per_cam, tile_size)
        out = values.new_zeros(n_cams, height, width, n_channels)
        depth = values.new_zeros(n_cams, height, width)
        alpha = values.new_zeros(n_cams, height, width)
        _launch(
            _forward_kernel, "forward", *tiles, n_channels, prec,
            means2d, conics, opacities, values, depths, gauss_ids, offsets, out, depth, alpha,
            n_gauss, n_channels, width, height, tiles_x, tiles_per_cam,
        )  # fmt: skip
        ctx.save_for_backward(
            means2d, conics, opacities, values, depths, gauss_ids, offsets, out, depth, alpha
        )
        ctx.layout, ctx.precision = layout, prec
        return out, depth, alpha

    @staticmethod
    def backward(ctx, v_out, v_depth, v_alpha):
        means2d, conics, opacities, values, depths, gauss_ids, offsets, out, depth, alpha = (
            ctx.saved_tensors
        )
        width, height, tile_size, tiles_x, tiles_per_cam = ctx.layout
        n_cams, n_gauss = depths.shape
        tiles = (n_cams * tiles_per_cam, tile_size)
        n_channels = values.shape[1]
        v_out, v_depth, v_alpha = (g.contiguous() for g in (v_out, v_depth, v_alpha))
        behind_total = ((v_out * out).sum(-1) + v_depth * depth).contiguous()
        v_means2d, v_conics, v_opacities, v_values, v_depths = (
            torch.zeros_like(t) for t in (means2d, conics, opacities, values, depths)
        )
        _launch(
            _backward_values_kernel, "backward_values", *tiles, n_channels, ctx.precision,
            means2d, conics, opacities, gauss_ids, offsets, v_out, v_values,
            n_gauss, n_channels, width, height, tiles_x, tiles_per_cam,
        )  # fmt: skip
        _launch(
            _backward_geometry_kernel, "backward_geometry", *tiles, n_channels, ctx.precision,
            means2d, conics, opacities, values, depths, gauss_ids, offsets,
            alpha, v_out, v_depth, v_alpha, behind_total,
            v_means2d, v_conics, v_opacities, v_depths,
            n_gauss, n_channels, width, height, tiles_x, tiles_per_cam,
        )  # fmt: skip
        return v_means2d, v_conics, v_opacities, v_values, v_depths, None, None, None, None


def composite(
    proj: Projected, opacities: Tensor, values: Tensor, bins: Bins, precision: str = "ieee"
) -> tuple[Tensor, ...]:
    """Same contract as `composite_torch.composite`, computed in float32 by the fused kernels."""
    tile_size = bins.tile_size
    if tile_size < 4 or tile_size & (tile_size - 1):
        raise ValueError(f"triton backend needs a power-of-two tile_size >= 4, got {tile_size}")
    if values.device.type != "cuda" and not isinstance(_forward_kernel, InterpretedFunction):
        raise RuntimeError(
            "triton backend on CPU tensors needs TRITON_INTERPRET=1 set before splatcore's "
            "triton backend is first used"
        )
    inputs = (proj.means2d, proj.conics, opacities, values, proj.depths)
    f32 = [t.float().contiguous() for t in inputs]
    layout = (bins.width, bins.height, tile_size, bins.tiles_x, bins.tiles_x * bins.tiles_y)
    ids = bins.gauss_ids.to(torch.int32)
    offsets = bins.offsets.to(torch.int32)
    out, depth, alpha = _Composite.apply(*f32, ids, offsets, layout, precision)
    dtype = values.dtype
    return out.to(dtype), depth[..., None].to(dtype), alpha[..., None].to(dtype)
