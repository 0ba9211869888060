"""Pixel-wise triplet fusion as the released SplatTalk runs it (released mode; docs/released.md).

Differences from `fusion.TripletFusion`: the centres of every view come from view 0's
intrinsics at integer pixels; the GRU's weight encodings are crossed ((global density, new
confidence) with the input, (new density, global confidence) with the hidden state) and
interleave sin/cos per frequency; a fused Gaussian averages the full 4x4 camera-to-world
matrices (density-weighted) and keeps the order of its global index; projections are
rounded to the nearest pixel with each view's own intrinsics.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor, nn

from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.fusion import Rows, mlp, weighted


@dataclasses.dataclass
class Splats(Rows):
    """N Gaussians before the released head; every field has N rows."""

    means: Tensor  # [N, 3] world
    depth: Tensor  # [N] (density-averaged when fused)
    density: Tensor  # [N] sigmoid of the density logit; summed when fused
    confidence: Tensor  # [N] peak depth probability; summed when fused
    latent: Tensor  # [N, L]
    c2w: Tensor  # [N, 4, 4] camera-to-world, density-averaged when fused (not a rotation then)


def unproject_integer(depth: Tensor, K: Tensor, c2w: Tensor) -> Tensor:
    """depth [V, h, w] -> world points [V, h*w, 3] at integer pixels (u = col, v = row) with
    the one intrinsics K [3, 3] for every view (released: view 0's)."""
    v, h, w = depth.shape
    rows, cols = torch.meshgrid(
        torch.arange(h, dtype=depth.dtype, device=depth.device),
        torch.arange(w, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    z = depth.reshape(v, h * w)
    x = ((cols.reshape(-1) - K[0, 2]) / K[0, 0]) * z
    y = ((rows.reshape(-1) - K[1, 2]) / K[1, 1]) * z
    cam = torch.stack([x, y, z], dim=-1)  # [V, h*w, 3]
    return cam @ c2w[:, :3, :3].transpose(1, 2) + c2w[:, None, :3, 3]


def interleaved_encoding(a: Tensor, b: Tensor, octaves: int) -> Tensor:
    """[N] x 2 -> [N, 4 * octaves]: a * 2^k then b * 2^k, each angle as (sin, cos) in turn."""
    freqs = 2.0 ** torch.arange(octaves, dtype=a.dtype, device=a.device)
    angles = (torch.stack([a, b], dim=-1)[..., None] * freqs).flatten(-2)  # [N, 2 * octaves]
    return torch.stack([angles.sin(), angles.cos()], dim=-1).flatten(-2)


class ReleasedGRU(nn.Module):
    """The released GRU: gates see [h, h_emb, x, x_emb], the candidate [r * h, x, x_emb]."""

    def __init__(self, latent: int, emb: int):
        super().__init__()
        self.mlp_z = mlp(2 * latent + 2 * emb, latent)
        self.mlp_r = mlp(2 * latent + 2 * emb, latent)
        self.mlp_n = mlp(2 * latent + emb, latent)

    def forward(self, x: Tensor, h: Tensor, x_emb: Tensor, h_emb: Tensor) -> Tensor:
        both = torch.cat([h, h_emb, x, x_emb], dim=-1)
        r = self.mlp_r(both).sigmoid()
        z = self.mlp_z(both).sigmoid()
        q = self.mlp_n(torch.cat([r * h, x, x_emb], dim=-1)).tanh()
        return (1 - z) * h + z * q


def match_released(
    means: Tensor, depth: Tensor, K: Tensor, c2w: Tensor, rel: float, abs_: float
) -> tuple[Tensor, Tensor, Tensor]:
    """(global indices, their pixels, the view's fusion mask [h*w]) for a view with depth [h, w].

    A Gaussian fuses when it projects inside the view in front of the camera, is the
    nearest at its rounded pixel and that pixel's z-buffer depth is within
    max(rel * depth, abs_) of the view's depth. Indices ascend; exact z ties all fuse.
    """
    h, w = depth.shape
    with torch.no_grad():
        w2c = torch.linalg.inv(c2w)
        cam = means @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        focal, centre = torch.stack([K[0, 0], K[1, 1]]), torch.stack([K[0, 2], K[1, 2]])
        col, row = (cam[:, :2] / z[:, None] * focal + centre).round().long().unbind(-1)
        valid = (row >= 0) & (row < h) & (col >= 0) & (col < w) & (z > 0)
        flat = (row * w + col).clamp(0, h * w - 1)
        zbuf = z.new_full((h * w,), 1e4).scatter_reduce(0, flat[valid], z[valid], "amin")
        target = depth.reshape(-1)
        fusion_mask = (zbuf - target).abs() < torch.clamp(target * rel, min=abs_)
        chosen = torch.nonzero(valid & (zbuf[flat] == z) & fusion_mask[flat]).squeeze(1)
        return chosen, flat[chosen], fusion_mask


def fuse_views(views: list[Splats], K: Tensor, c2w: Tensor, size: tuple[int, int],
               gru: ReleasedGRU, cfg: FreeSplatConfig,
               trace: dict[str, Tensor] | None = None) -> Splats:  # fmt: skip
    """Fuse the views in order; new list = unfused globals, fused pairs, unmatched pixels.
    `trace` receives the per-step counts `fused_per_step` and `appended_per_step`."""
    octaves = cfg.pe_octaves
    h, w = size
    fused, counts = views[0], []
    for i in range(1, len(views)):
        new = views[i]
        ids, pix, fusion_mask = match_released(
            fused.means, new.depth.reshape(h, w), K[i], c2w[i],
            cfg.fusion_rel_threshold, cfg.fusion_abs_threshold,
        )  # fmt: skip
        old, pair = fused.take(ids), new.take(pix)
        wo, wn = old.density, pair.density
        merged = Splats(
            means=weighted(old.means, pair.means, wo, wn),
            depth=weighted(old.depth, pair.depth, wo, wn),
            density=wo + wn,
            confidence=old.confidence + pair.confidence,
            latent=gru(
                pair.latent, old.latent,
                interleaved_encoding(wo, pair.confidence, octaves),
                interleaved_encoding(wn, old.confidence, octaves),
            ),
            c2w=weighted(old.c2w, pair.c2w, wo, wn),
        )  # fmt: skip
        keep = torch.ones(len(fused), dtype=torch.bool, device=ids.device)
        keep[ids] = False
        fused = Splats.cat([fused.take(keep), merged, new.take(~fusion_mask)])
        counts.append((len(ids), int((~fusion_mask).sum())))
    if trace is not None:
        trace["fused_per_step"] = torch.tensor([c[0] for c in counts], dtype=torch.int64)
        trace["appended_per_step"] = torch.tensor([c[1] for c in counts], dtype=torch.int64)
    return fused
