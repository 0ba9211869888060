"""The released SplatTalk 3D model (`mode: released`; docs/released.md).

Module names are the released checkpoint's keys without their `encoder.` prefix, so a
converted checkpoint loads with `strict=True`. The forward pass keeps the released
semantics the weights were trained with: BatchNorm of the backbone always in train mode
(batch statistics), the nested UNet++ depth decoder, view 0's intrinsics for every view's
centres, `released_fusion`, and the released Gaussian head (covariance rotated by the
averaged, non-orthonormal camera matrix; SH not rotated).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.cost_volume import CostVolume, select_sources
from pipeline.freesplat.encoder import make_backbone
from pipeline.freesplat.gaussian_head import Gaussians, sh_damping
from pipeline.freesplat.geometry import matrix_to_quaternion, scale_intrinsics
from pipeline.freesplat.released_fusion import ReleasedGRU, Splats, fuse_views, unproject_integer
from pipeline.freesplat.unetpp import CVEncoder, NestedDepthDecoder

Trace = dict[str, Tensor]


class NamedMLP(nn.Module):
    """The cost-volume MLP under the released name `mlp.net`."""

    def __init__(self, net: nn.Sequential):
        super().__init__()
        self.net = net

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def quaternion_xyzw_to_matrix(q: Tensor, eps: float = 1e-8) -> Tensor:
    """xyzw quaternions [N, 4] -> matrices [N, 3, 3], with 2 / (|q|^2 + eps) as released."""
    i, j, k, r = q.unbind(-1)
    s = 2 / ((q * q).sum(-1) + eps)
    rows = [
        1 - s * (j * j + k * k), s * (i * j - k * r), s * (i * k + j * r),
        s * (i * j + k * r), 1 - s * (i * i + k * k), s * (j * k - i * r),
        s * (i * k - j * r), s * (j * k + i * r), 1 - s * (i * i + j * j),
    ]  # fmt: skip
    return torch.stack(rows, -1).reshape(*q.shape[:-1], 3, 3)


def rotation_and_scales(factor: Tensor) -> tuple[Tensor, Tensor]:
    """A covariance factor M [N, 3, 3] (cov = M M^T) -> wxyz quaternions [N, 4] and scales
    [N, 3] of the same covariance (M's SVD: cov = U diag(s)^2 U^T, U made a rotation)."""
    u, s, _ = torch.linalg.svd(factor)
    flip = torch.ones_like(s)
    flip[..., 2] = torch.linalg.det(u).sign()
    return matrix_to_quaternion(u * flip[:, None, :], grad=True), s


class ReleasedFreeSplat(nn.Module):
    def __init__(self, cfg: FreeSplatConfig):
        super().__init__()
        self.cfg = cfg
        self.backbone = make_backbone(cfg)
        channels = self.backbone.feature_info.channels()
        latent = cfg.latent_dim
        self.high_resolution_skip = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(3, latent, 7, 1, 3), nn.ReLU())]
        )  # the released code builds four more skips (strides 2..16) that it never runs
        self.n_sh = (cfg.sh_degree + 1) ** 2
        self.to_gaussians = nn.Sequential(
            nn.ReLU(), nn.Linear(latent, 2 + cfg.code_dim + 7 + 3 * self.n_sh)
        )
        self.cost_volume = CostVolume(cfg, channels[1])
        self.cost_volume.mlp = NamedMLP(self.cost_volume.mlp)
        self.cv_encoder = CVEncoder(cfg.num_planes, channels[1:], cfg.cv_channels)
        self.depth_decoder = NestedDepthDecoder(
            [channels[0], *cfg.cv_channels], tuple(reversed(cfg.decoder_channels)),
            1 + latent, cfg.depth_candidates, cfg.near, cfg.far,
        )  # fmt: skip
        self.gru = ReleasedGRU(latent, 4 * cfg.pe_octaves)
        self.register_buffer("damping", sh_damping(cfg.sh_degree), persistent=False)

    def forward(self, rgb: Tensor, K: Tensor, c2w: Tensor,
                trace: Trace | None = None) -> tuple[Gaussians, Tensor]:  # fmt: skip
        """rgb [V, 3, H, W] in [0, 1], K [V, 3, 3] pixel intrinsics, c2w [V, 4, 4] -> the fused
        Gaussians and every view's depth [V, H, W]. `trace`, if given, receives the
        intermediates the parity tests compare (docs/released.md)."""
        size = tuple(rgb.shape[-2:])
        for m in self.backbone.modules():
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.train()  # as released: batch statistics, also at test time
        feats = self.backbone(rgb)
        sources = select_sources(c2w, self.cfg.num_views).sort(dim=1).values
        K4 = scale_intrinsics(K, feats[1].shape[-1] / size[1], feats[1].shape[-2] / size[0])
        cost = self.cost_volume(feats[1], K4, c2w, sources)
        out = self.depth_decoder([feats[0], *self.cv_encoder(cost, feats[1:])])
        latent = out.head[:, 1:] + self.high_resolution_skip[0](rgb)  # [V, L, H, W]
        v = rgb.shape[0]
        depth = out.depth[:, 0]
        means = unproject_integer(depth, K[0], c2w)
        views = [
            Splats(
                means=means[i],
                depth=depth[i].reshape(-1),
                density=out.head[i, 0].reshape(-1).sigmoid(),
                confidence=out.confidence[i, 0].reshape(-1),
                latent=latent[i].flatten(1).T,
                c2w=c2w[i].expand(means.shape[1], 4, 4),
            )
            for i in range(v)
        ]
        if trace is not None:
            trace.update(
                src_indices=sources,
                depth_probs_s0=out.depth_probs,
                depth_s0=out.depth_half,
                depth=out.depth,
                pre_fusion_weights=out.confidence.reshape(v, -1),
                pre_fusion_densities=torch.stack([s.density for s in views]),
            )
        fused = fuse_views(views, K, c2w, size, self.gru, self.cfg, trace)
        return self.head(fused, K[0], trace), depth

    def head(self, s: Splats, K0: Tensor, trace: Trace | None) -> Gaussians:
        """The released Gaussian head: ReLU -> Linear -> [opacity, unused, code, scale, xyzw
        rotation, SH]; scales use view 0's pixel footprint, 0.1 (1/fx + 1/fy)."""
        cfg = self.cfg
        out = self.to_gaussians(s.latent)
        codes, scale, rot, sh = out[:, 2:].split([cfg.code_dim, 3, 4, 3 * self.n_sh], -1)
        footprint = 0.1 * torch.linalg.inv(K0[:2, :2]).sum(-1).sum()
        scales = (cfg.scale_min + cfg.scale_range * scale.sigmoid()) * s.depth[:, None] * footprint
        rot = rot / (rot.norm(dim=-1, keepdim=True) + 1e-8)
        factor = s.c2w[:, :3, :3] @ quaternion_xyzw_to_matrix(rot) @ torch.diag_embed(scales)
        harmonics = sh.reshape(-1, 3, self.n_sh) * self.damping
        opacities = out[:, 0].sigmoid()
        if trace is not None:
            covariances = factor @ factor.transpose(1, 2)  # = R_avg (R S S^T R^T) R_avg^T
            trace.update(means=s.means, covariances=covariances, harmonics=harmonics,
                         opacities=opacities, features=codes, scales=scales,
                         rotations=rot)  # fmt: skip
        quats, world_scales = rotation_and_scales(factor)
        return Gaussians(
            means=s.means,
            quats=quats,
            scales=world_scales,
            opacities=opacities,
            sh=harmonics.transpose(1, 2),
            frame=torch.eye(3, dtype=s.means.dtype, device=s.means.device).expand(len(s), 3, 3),
            codes=codes,
        )
