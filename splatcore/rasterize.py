"""`rasterize`: the public entry point (projection, tile binning, then one compositing pass)."""

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from .binning import bin_tiles
from .launch import DEFAULT_TILE
from .precision import check_precision
from .project import project

BACKENDS = ("auto", "torch", "triton")
# tile_size=None: the triton launches are sized for 16 x 16 tiles; the torch compositor
# evaluates every (pixel, Gaussian) pair of a tile densely, so smaller tiles waste less on the
# pixels outside a Gaussian's box: on CPU 8 x 8 ran 1.1-2.9x faster than 16 x 16 (a train-splat
# step at 32 x 32: 1.4x); 4 x 4 was faster still on dense scenes but 1.35x slower than 16 x 16
# on a sparse one with 259 channels, where each step's 128-Gaussian chunk is mostly padding.
# benchmarks/rasterize.py, column torch-16/torch.
TILE_SIZES = {"torch": 8, "triton": DEFAULT_TILE}


@dataclass
class Rasterized:
    """Rendered images (channels last) and per-camera projection results."""

    rgb: Tensor | None  # [C, H, W, 3]; None when `colors` is None
    features: Tensor | None  # [C, H, W, F]; None when `features` is None
    depth: Tensor  # [C, H, W, 1] sum of compositing weight times camera-space z
    alpha: Tensor  # [C, H, W, 1] 1 - final transmittance
    radii: Tensor  # [C, N] int32 pixel extent, 0 where culled
    means2d: Tensor  # [C, N, 2] projected centres in pixels (differentiable)


def resolve_backend(backend: str, device: torch.device) -> str:
    """The one place a backend is chosen: `auto` is triton on CUDA, torch elsewhere."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "triton" or (backend == "auto" and device.type == "cuda"):
        return "triton"
    return "torch"


def _compositor(name: str) -> Callable:
    if name == "triton":
        # Imported on first use: Triton reads TRITON_INTERPRET when the kernels are defined.
        from .composite_triton import composite
    else:
        from .composite_torch import composite
    return composite


def _check_shapes(named: dict[str, tuple[Tensor | None, tuple[int | None, ...]]]) -> None:
    """Raise ValueError for the first tensor whose shape does not match (None = any size)."""
    for name, (tensor, shape) in named.items():
        if tensor is None:
            continue
        ok = tensor.dim() == len(shape) and all(
            want is None or got == want for got, want in zip(tensor.shape, shape, strict=True)
        )
        if not ok:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(tensor.shape)}")


def rasterize(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor | None,
    features: Tensor | None,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    *,
    near: float = 0.01,
    far: float = 1e10,
    background: Tensor | None = None,
    eps2d: float = 0.3,
    tile_size: int | None = None,
    backend: str = "auto",
    precision: str = "ieee",
) -> Rasterized:
    """Render N Gaussians into C pinhole cameras, RGB and features in one compositing pass.

    Conventions follow gsplat: OpenCV camera axes, world-to-camera `viewmats` [C, 4, 4], pixel
    intrinsics `Ks` [C, 3, 3], wxyz `quats` [N, 4], linear `scales` [N, 3], `opacities` [N] in
    (0, 1). `colors` [N, 3] and `features` [N, F] share the compositing weights; `background`
    ([D] or [C, D], D = colour channels then feature channels) is added times the final
    transmittance. Differentiable in means, quats, scales, opacities, colors and features.
    `tile_size` None is the backend's own (`TILE_SIZES`); a Gaussian is evaluated at every
    pixel of the tiles its 3-sigma box touches, so its faint fringe depends on the tiling.
    `precision` of the channel products: "ieee" (float32, exact) or "tf32" (tensor cores on
    GPU; the torch backend emulates it by rounding the products' operands to 10 mantissa bits).
    """
    n = means.shape[0]
    n_cams = viewmats.shape[0]
    _check_shapes(
        {
            "means": (means, (n, 3)),
            "quats": (quats, (n, 4)),
            "scales": (scales, (n, 3)),
            "opacities": (opacities, (n,)),
            "colors": (colors, (n, 3)),
            "features": (features, (n, None)),
            "viewmats": (viewmats, (n_cams, 4, 4)),
            "Ks": (Ks, (n_cams, 3, 3)),
        }
    )
    check_precision(precision)
    channels = [v for v in (colors, features) if v is not None]
    if not channels:
        raise ValueError("pass colors, features or both")
    values = torch.cat(channels, dim=1)  # [N, D]
    n_channels = values.shape[1]
    if background is not None and background.shape not in {(n_channels,), (n_cams, n_channels)}:
        raise ValueError(
            f"background must have shape [{n_channels}] or [{n_cams}, {n_channels}] "
            f"(colour then feature channels), got {tuple(background.shape)}"
        )

    name = resolve_backend(backend, means.device)
    proj = project(means, quats, scales, viewmats, Ks, width, height, near, far, eps2d)
    tile_size = TILE_SIZES[name] if tile_size is None else tile_size
    bins = bin_tiles(proj.means2d, proj.radii, proj.depths, width, height, tile_size)
    image, depth, alpha = _compositor(name)(proj, opacities, values, bins, precision)
    if background is not None:
        image = image + (1 - alpha) * background.reshape(-1, 1, 1, n_channels)

    n_rgb = 3 if colors is not None else 0
    return Rasterized(
        rgb=image[..., :n_rgb] if colors is not None else None,
        features=image[..., n_rgb:] if features is not None else None,
        depth=depth,
        alpha=alpha,
        radii=proj.radii,
        means2d=proj.means2d,
    )
