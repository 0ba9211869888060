"""Per-scene preview PNGs: rows of views, columns frame | rendered RGB | codes PCA | depth.

A quick look at what the 3D model learnt: the rendered colour beside the input frame, the
rendered language codes projected onto their first three principal components (one PCA over
all the previewed pixels, so colours agree between rows) and the rendered depth (inverse
depth as grey, near is bright). A black band on top names the columns in PIL's built-in
bitmap font (not antialiased, no FreeType: the same pixels on every install). The PNG
carries its fingerprint as a text chunk for resume.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont, PngImagePlugin

from pipeline.freesplat.render import Rendered

LABELS = ("frame", "rendered RGB", "codes PCA", "depth")  # the panels, left to right
PANELS = len(LABELS)
HEADER = 14  # pixels of the label band above the panels


def unit_range(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """Min-max scaling to [0, 1] (over `axis`; constant values map to 0)."""
    low = values.min(axis=axis, keepdims=True)
    span = values.max(axis=axis, keepdims=True) - low
    return (values - low) / np.maximum(span, 1e-12)


def pca_rgb(codes: np.ndarray) -> np.ndarray:
    """Codes [..., C] -> [..., 3] in [0, 1]: the first three principal components, min-max
    scaled; each component's sign fixed so that its largest loading is positive."""
    flat = codes.reshape(-1, codes.shape[-1]).astype(np.float64)
    flat = flat - flat.mean(axis=0)
    _, _, vh = np.linalg.svd(flat, full_matrices=False)
    axes = vh[:3]
    axes *= np.sign(axes[np.arange(len(axes)), np.abs(axes).argmax(axis=1)])[:, None]
    projected = flat @ axes.T
    if projected.shape[1] < 3:  # C < 3: pad with black channels
        projected = np.pad(projected, ((0, 0), (0, 3 - projected.shape[1])))
    return unit_range(projected, axis=0).reshape(*codes.shape[:-1], 3)


def depth_grey(depth: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Depth [...] -> grey [..., 3] in [0, 1]: inverse depth min-max scaled over the pixels
    the Gaussians cover (alpha > 0.5); uncovered pixels are black."""
    covered = (alpha > 0.5) & np.isfinite(depth) & (depth > 0)
    inverse = np.zeros_like(depth, dtype=np.float64)
    if covered.any():
        inverse[covered] = unit_range(1.0 / depth[covered])
    return np.repeat(inverse[..., None], 3, axis=-1)


def labelled(image: np.ndarray) -> np.ndarray:
    """`image` uint8 [H, W, 3] of PANELS equal-width columns under a HEADER-pixel black band
    with each column's label in white, cut at its column's edge."""
    font, width = ImageFont.load_default_imagefont(), image.shape[1] // PANELS
    bands = []
    for label in LABELS:
        band = Image.new("RGB", (width, HEADER))
        ImageDraw.Draw(band).text((2, 1), label, fill=(255, 255, 255), font=font)
        bands.append(np.asarray(band))
    return np.concatenate([np.concatenate(bands, axis=1), image], axis=0)


def preview_image(frames: np.ndarray, rendered: Rendered, scale: int) -> np.ndarray:
    """uint8 [HEADER + T * h * scale, 4 * w * scale, 3]: the label band, then one row per view,
    panels upscaled by `scale` (nearest neighbour). `frames` uint8 [T, h, w, 3] are the input
    views `rendered` shows."""
    rgb = rendered.rgb.detach().cpu().numpy().clip(0, 1)
    codes = pca_rgb(rendered.codes.detach().cpu().numpy())
    depth = depth_grey(rendered.depth.detach().cpu().numpy(), rendered.alpha.cpu().numpy())
    panels = [frames.astype(np.float64) / 255, rgb, codes, depth]
    rows = np.concatenate(panels, axis=2)  # [T, h, 4 w, 3]
    image = np.concatenate(list(rows), axis=0)  # [T h, 4 w, 3]
    image = np.round(image * 255).astype(np.uint8)
    return labelled(image.repeat(scale, axis=0).repeat(scale, axis=1))


def write_preview(path: Path, image: np.ndarray, fingerprint: str) -> None:
    """The PNG at `path` (the caller makes it atomic), with `fingerprint` in a text chunk."""
    info = PngImagePlugin.PngInfo()
    info.add_text("fingerprint", fingerprint)
    Image.fromarray(image).save(path, format="PNG", pnginfo=info)
