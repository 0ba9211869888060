"""Plane-sweep cost volume at 1/4 resolution (SimpleRecon's averaged feature volume)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.geometry import backproject, camera_distance, project


def select_sources(c2w: Tensor, num_views: int) -> Tensor:
    """Source views [V, S] per reference: the `num_views` nearest (itself included) minus itself.

    Nearness is centre distance plus rotation angle; with V <= num_views every other view is
    a source, so S = min(V, num_views) - 1.
    """
    v = c2w.shape[0]
    k = min(v, num_views)
    dist = camera_distance(c2w.double())
    dist.fill_diagonal_(-1.0)  # itself first, then dropped
    return dist.topk(k, dim=1, largest=False).indices[:, 1:]


def inverse_depth_planes(cfg: FreeSplatConfig, like: Tensor) -> Tensor:
    """[D] plane depths uniform in inverse depth, near first."""
    inv = torch.linspace(1 / cfg.near, 1 / cfg.far, cfg.num_planes, dtype=like.dtype)
    return 1 / inv.to(like.device)


class CostVolume(nn.Module):
    """Warp every source's features onto the reference's depth planes and match them.

    Per plane and pixel: the unnormalised dot product with the reference feature and the
    warped feature, each averaged over the sources that see the point, then an MLP
    (C + 1) -> hidden -> hidden -> 1 gives the matching score.
    """

    def __init__(self, cfg: FreeSplatConfig, feature_channels: int):
        super().__init__()
        self.cfg = cfg
        hidden = cfg.matching_hidden
        self.mlp = nn.Sequential(
            nn.Linear(feature_channels + 1, hidden),
            nn.LeakyReLU(),
            nn.Linear(hidden, hidden),
            nn.LeakyReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, feats: Tensor, K: Tensor, c2w: Tensor, sources: Tensor) -> Tensor:
        """Matching scores [V, D, h, w]; the arguments are those of `match`."""
        return self.mlp(self.match(feats, K, c2w, sources)).squeeze(-1)

    def match(self, feats: Tensor, K: Tensor, c2w: Tensor, sources: Tensor) -> Tensor:
        """feats [V, C, h, w], K [V, 3, 3] at h x w, c2w [V, 4, 4], sources [V, S] ->
        [V, D, h, w, C + 1]: the mean warped source feature and mean dot product per plane."""
        v, c, h, w = feats.shape
        planes = inverse_depth_planes(self.cfg, feats)  # [D]
        d = planes.numel()
        depth = planes[None, :, None, None].expand(v, d, h, w)
        points = backproject(depth, K, c2w).reshape(v, d * h * w, 3)
        w2c = torch.linalg.inv(c2w)
        size = feats.new_tensor([w, h])

        dot_sum = feats.new_zeros(v, d, h, w)
        feat_sum = feats.new_zeros(v, c, d, h, w)
        count = feats.new_zeros(v, d, h, w)
        for s in range(sources.shape[1]):
            src = sources[:, s]  # [V]
            pix, z = project(points, K[src], w2c[src])  # [V, D*h*w, 2], [V, D*h*w]
            grid = (2 * pix / size - 1).reshape(v, d * h, w, 2)  # align_corners=False: +0.5
            warped = nn.functional.grid_sample(
                feats[src], grid, mode="bilinear", padding_mode="zeros", align_corners=False
            ).reshape(v, c, d, h, w)
            dot = (warped * feats[:, :, None]).sum(1) * (z.reshape(v, d, h, w) > 0)
            seen = (dot != 0).to(feats.dtype)
            dot_sum = dot_sum + dot
            feat_sum = feat_sum + warped * seen[:, None]
            count = count + seen
        count = count.clamp(min=1)
        volume = torch.cat([feat_sum / count[:, None], (dot_sum / count)[:, None]], dim=1)
        return volume.permute(0, 2, 3, 4, 1)
