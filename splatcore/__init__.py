"""splatcore: differentiable Gaussian rasterization of RGB plus high-dimensional features."""

from .rasterize import Rasterized, rasterize

__all__ = ["Rasterized", "rasterize"]
