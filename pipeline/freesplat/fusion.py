"""Per-pixel Gaussian triplets and Pixel-wise Triplet Fusion (PTF; docs/freesplat.md).

A triplet is (centre, weights, latent). Views are fused in context order: the Gaussians so
far are z-buffered into the new view; where the front-most one agrees with the new view's
depth, a GRU updates its latent from the new pixel's and the positions are averaged;
the new view's other pixels are appended.
"""

from __future__ import annotations

import dataclasses
from typing import Self

import torch
from torch import Tensor, nn

from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.depth import DepthOutput
from pipeline.freesplat.geometry import backproject, project


class Rows:
    """A dataclass of tensors that all have N rows: select rows, concatenate, count."""

    def take(self, index: Tensor) -> Self:
        fields = dataclasses.fields(self)  # type: ignore[arg-type]
        return type(self)(*(getattr(self, f.name)[index] for f in fields))

    @classmethod
    def cat(cls, parts: list[Self]) -> Self:
        names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
        return cls(*(torch.cat([getattr(p, n) for p in parts]) for n in names))

    def __len__(self) -> int:
        return getattr(self, dataclasses.fields(self)[0].name).shape[0]  # type: ignore[arg-type]


@dataclasses.dataclass
class Triplets(Rows):
    """N Gaussians before the head; every field has N rows."""

    means: Tensor  # [N, 3] world
    depth: Tensor  # [N] depth in the view that created it (density-averaged when fused)
    density: Tensor  # [N] sigmoid of the density logit; summed when fused
    confidence: Tensor  # [N] peak depth probability; summed when fused
    latent: Tensor  # [N, L]
    footprint: Tensor  # [N] 1/fx + 1/fy of its view, pixels -> radians
    frame: Tensor  # [N, 3, 3] camera-to-world rotation of the view that created it
    rgb: Tensor  # [N, 3] colour of the pixel it came from (density-averaged when fused)


def view_triplets(
    out: DepthOutput, skip: Tensor, K: Tensor, c2w: Tensor, rgb: Tensor
) -> list[Triplets]:
    """One triplet per pixel of every view, centres back-projected with the view's own camera.

    rgb [V, 3, H, W] is the views' colour, kept per Gaussian for the head's colour offset."""
    v, h, w = out.depth.shape
    pixels = rgb.flatten(2).transpose(1, 2)  # [V, h*w, 3]
    means = backproject(out.depth, K, c2w)  # [V, h*w, 3]
    latent = (out.latent + skip).flatten(2).transpose(1, 2)  # [V, h*w, L]
    footprint = 1 / K[:, 0, 0] + 1 / K[:, 1, 1]  # [V]
    return [
        Triplets(
            means=means[i],
            depth=out.depth[i].reshape(-1),
            density=out.density_logit[i].reshape(-1).sigmoid(),
            confidence=out.confidence[i].reshape(-1),
            latent=latent[i],
            footprint=footprint[i].expand(h * w),
            frame=c2w[i, :3, :3].expand(h * w, 3, 3),
            rgb=pixels[i],
        )
        for i in range(v)
    ]


def encode_weights(a: Tensor, b: Tensor, octaves: int) -> Tensor:
    """Sin/cos positional encoding of two scalars [N] at 2^0..2^(octaves-1) -> [N, 4 * octaves]."""
    freqs = 2.0 ** torch.arange(octaves, dtype=a.dtype, device=a.device)
    angles = torch.stack([a, b], dim=-1)[..., None] * freqs  # [N, 2, octaves]
    return torch.cat([angles.sin(), angles.cos()], dim=-1).flatten(1)


def mlp(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(c_in, c_out), nn.ReLU(), nn.Linear(c_out, c_out))


class FusionGRU(nn.Module):
    """GRU step: hidden = the global latent, input = the new view's latent, both with weights.

    Each side carries a positional encoding of its own (density, confidence); the released
    code crosses the pairs (FreeSplat issue #16), which we do not copy.
    """

    def __init__(self, latent: int, octaves: int):
        super().__init__()
        self.octaves = octaves
        emb = 4 * octaves
        self.reset = mlp(2 * latent + 2 * emb, latent)
        self.update = mlp(2 * latent + 2 * emb, latent)
        self.candidate = mlp(2 * latent + emb, latent)

    def forward(self, old: Triplets, new: Triplets) -> Tensor:
        """Fused latents [M, L] for M matched pairs (old[i], new[i])."""
        h_emb = encode_weights(old.density, old.confidence, self.octaves)
        x_emb = encode_weights(new.density, new.confidence, self.octaves)
        both = torch.cat([old.latent, new.latent, h_emb, x_emb], dim=-1)
        r = self.reset(both).sigmoid()
        z = self.update(both).sigmoid()
        cand = self.candidate(torch.cat([r * old.latent, new.latent, x_emb], dim=-1)).tanh()
        return (1 - z) * old.latent + z * cand


def match_front_most(
    means: Tensor, depth: Tensor, K: Tensor, w2c: Tensor, rel: float, abs_: float
) -> tuple[Tensor, Tensor]:
    """Pairs (global index, pixel index) to fuse into a view with depth map [h, w].

    Global centres are rounded to the nearest pixel and z-buffered; a pair is kept where the
    Gaussian is the front-most at its pixel and |z - depth| < max(rel * depth, abs_). Ties
    keep the highest index, so each pixel pairs with at most one Gaussian.
    """
    h, w = depth.shape
    with torch.no_grad():
        pix, z = project(means, K, w2c)  # [N, 2], [N]
        col, row = pix.floor().long().unbind(-1)  # pixel centres at +0.5 -> floor is nearest
        valid = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        flat = (row * w + col).clamp(0, h * w - 1)
        zbuf = z.new_full((h * w,), 1e4).scatter_reduce(0, flat[valid], z[valid], "amin")
        target = depth.reshape(-1)
        close = (zbuf - target).abs() < torch.clamp(rel * target, min=abs_)
        front = valid & (z == zbuf[flat]) & close[flat]
        ids = torch.arange(len(means), device=means.device)
        owner = torch.full((h * w,), -1, device=means.device).scatter_reduce(
            0, flat[front], ids[front], "amax"
        )
        pixels = torch.nonzero(owner >= 0).squeeze(1)
        return owner[pixels], pixels


def weighted(a: Tensor, b: Tensor, wa: Tensor, wb: Tensor) -> Tensor:
    """Density-weighted average of rows of a and b ([M] or [M, k])."""
    shape = (-1,) + (1,) * (a.dim() - 1)
    return (a * wa.reshape(shape) + b * wb.reshape(shape)) / (wa + wb).reshape(shape)


class TripletFusion(nn.Module):
    """PTF over the views in order -> one set of Gaussians for the scene."""

    def __init__(self, cfg: FreeSplatConfig):
        super().__init__()
        self.cfg = cfg
        self.gru = FusionGRU(cfg.latent_dim, cfg.pe_octaves)

    def forward(self, views: list[Triplets], K: Tensor, c2w: Tensor, size: tuple[int, int]):
        """views[i] holds view i's h*w triplets (row-major); returns the fused Triplets."""
        w2c = torch.linalg.inv(c2w)
        fused = views[0]
        for i in range(1, len(views)):
            new = views[i]
            depth = new.depth.reshape(size)
            old_ids, pix = match_front_most(
                fused.means, depth, K[i], w2c[i],
                self.cfg.fusion_rel_threshold, self.cfg.fusion_abs_threshold,
            )  # fmt: skip
            old, pair = fused.take(old_ids), new.take(pix)
            wo, wn = old.density, pair.density
            merged = Triplets(
                means=weighted(old.means, pair.means, wo, wn),
                depth=weighted(old.depth, pair.depth, wo, wn),
                density=wo + wn,
                confidence=old.confidence + pair.confidence,
                latent=self.gru(old, pair),
                footprint=weighted(old.footprint, pair.footprint, wo, wn),
                frame=old.frame,
                rgb=weighted(old.rgb, pair.rgb, wo, wn),
            )
            keep = torch.ones(len(fused), dtype=torch.bool, device=pix.device)
            keep[old_ids] = False
            fresh = torch.ones(len(new), dtype=torch.bool, device=pix.device)
            fresh[pix] = False
            fused = Triplets.cat([fused.take(keep), merged, new.take(fresh)])
        return fused
