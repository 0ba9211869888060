"""Launch configuration of the fused Triton kernels: the one place block sizes are chosen.

Kept apart from the kernels so that the compiled-resource check (`splatcore.kernel_resources`)
compiles the very configurations the backend launches. The numbers are sized for sm_80/sm_90:
at most 128 registers per thread and no spills, so every SM keeps at least 16 warps resident.
"""

from dataclasses import dataclass

from .precision import check_precision

BLOCK_K = 16  # Gaussians per chunk; tl.dot needs every dimension >= 16 on GPU
BLOCK_D_CHOICES = (16, 32)  # channel blocks of the forward and value-gradient grids
DEFAULT_TILE = 16  # the triton backend's tile_size (rasterize.TILE_SIZES), which the launches fit


@dataclass(frozen=True)
class KernelLaunch:
    """How one kernel is launched: warps, pixels per program and its channel block."""

    num_warps: int
    pixels: int  # pixels per program, a block of the tile (capped at the tile's pixel count)
    block_d: int | None  # fixed channel block, or None for `block_d_for(n_channels)`


LAUNCHES = {
    "forward": KernelLaunch(num_warps=16, pixels=256, block_d=None),
    "backward_values": KernelLaunch(num_warps=16, pixels=256, block_d=None),
    # Loops over every channel block per chunk; half a tile and BLOCK_D 16 keep it unspilled.
    "backward_geometry": KernelLaunch(num_warps=16, pixels=128, block_d=16),
}


def block_d_for(n_channels: int) -> int:
    """The channel block for n_channels: the smallest choice that holds them, else the largest."""
    return next((b for b in BLOCK_D_CHOICES if b >= n_channels), BLOCK_D_CHOICES[-1])


def block_d_options(kernel: str) -> tuple[int, ...]:
    """Every channel block the backend can launch `kernel` with."""
    fixed = LAUNCHES[kernel].block_d
    return BLOCK_D_CHOICES if fixed is None else (fixed,)


def kernel_constexprs(
    kernel: str, tile_size: int, n_channels: int, precision: str
) -> dict[str, int | str]:
    """Compile-time arguments of `kernel` for a tile size, channel count and precision."""
    check_precision(precision)
    launch = LAUNCHES[kernel]
    return {
        "TILE": tile_size,
        "PIXELS": min(launch.pixels, tile_size * tile_size),
        "BLOCK_K": BLOCK_K,
        "BLOCK_D": launch.block_d or block_d_for(n_channels),
        "PRECISION": precision,
    }
