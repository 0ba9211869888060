"""Cost-volume peak, source selection, fusion of identical views, frames and crops."""

from __future__ import annotations

import math

import numpy as np
import torch
from freesplat.wall import FOCAL, WALL_Z, camera, write_scene

from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.cost_volume import CostVolume, inverse_depth_planes, select_sources
from pipeline.freesplat.data import crop_codes, open_scene
from pipeline.freesplat.depth import DepthOutput
from pipeline.freesplat.fusion import TripletFusion, view_triplets
from pipeline.freesplat.geometry import (
    backproject,
    matrix_to_quaternion,
    project,
    quaternion_multiply,
)


def wall_features(c2w: torch.Tensor, K: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Features [V, 8, h, w] painted on the wall z = WALL_Z: random sinusoids of 5-15 rad/m."""
    depth = WALL_Z - c2w[:, 2, 3]  # cameras face +z, so the wall's depth is constant
    points = backproject(depth[:, None, None].expand(-1, h, w).contiguous(), K, c2w)
    gen = torch.Generator().manual_seed(0)
    freqs = torch.randn(8, 2, generator=gen)
    freqs = 5 + 10 * torch.rand(8, 1, generator=gen) * torch.nn.functional.normalize(freqs)
    phases = 6.3 * torch.rand(8, generator=gen)
    feats = torch.sin(points[..., :2] @ freqs.T + phases)  # [V, h*w, 8]
    return feats.reshape(-1, h, w, 8).permute(0, 3, 1, 2)


def test_cost_volume_peaks_at_the_wall_depth():
    cfg = FreeSplatConfig(num_planes=64, near=1.0, far=10.0)
    c2w = torch.eye(4).repeat(3, 1, 1)
    c2w[:, 0, 3] = torch.tensor([0.0, 0.3, -0.3])  # sideways: 3 px of disparity at the wall
    h = w = 32
    K = torch.tensor([[FOCAL, 0, w / 2], [0, FOCAL, h / 2], [0, 0, 1]]).expand(3, 3, 3)
    feats = wall_features(c2w, K, h, w)
    volume = CostVolume(cfg, 8).match(feats, K, c2w, select_sources(c2w, 16))
    dots = volume[0, ..., -1]  # reference view 0: [D, h, w]
    peak = dots[:, 4:-4, 4:-4].argmax(0)  # interior pixels, seen by both sources
    best = (inverse_depth_planes(cfg, feats) - WALL_Z).abs().argmin()
    assert (peak - best).abs().le(1).float().mean() > 0.95


def test_sources_are_the_nearest_views():
    c2w = torch.from_numpy(np.stack([camera(i) for i in range(6)])).float()
    sources = select_sources(c2w, 3)  # itself + 2 nearest -> 2 sources
    assert sources.shape == (6, 2)
    assert set(sources[0].tolist()) == {1, 2}
    assert set(sources[3].tolist()) == {2, 4}
    assert select_sources(c2w, 16).shape == (6, 5)  # fewer views than the window: all others


def depth_output(depth: torch.Tensor, latent: int) -> DepthOutput:
    v, h, w = depth.shape
    return DepthOutput(
        depth=depth,
        confidence=torch.full_like(depth, 0.5),
        density_logit=torch.zeros_like(depth),
        latent=torch.randn(v, latent, h, w),
    )


def test_fusing_two_identical_views_keeps_one_views_worth():
    cfg = FreeSplatConfig(latent_dim=8)
    h, w = 12, 16
    c2w = torch.from_numpy(np.stack([camera(2)] * 2)).float()
    K = torch.tensor([[FOCAL / 2, 0, w / 2], [0, FOCAL / 2, h / 2], [0, 0, 1]]).expand(2, 3, 3)
    depth = (2.0 + torch.rand(1, h, w)).expand(2, h, w).contiguous()
    out = depth_output(depth, 8)
    out.latent = out.latent[:1].expand(2, -1, -1, -1)
    colour = torch.rand(1, 3, h, w).expand(2, -1, -1, -1)
    views = view_triplets(out, torch.zeros(2, 8, h, w), K, c2w, colour)
    fused = TripletFusion(cfg)(views, K, c2w, (h, w))
    assert abs(len(fused) - h * w) <= 0.02 * h * w
    assert torch.allclose(fused.density, torch.ones(len(fused)), atol=1e-6)  # 0.5 + 0.5
    assert torch.allclose(fused.means.sort(0).values, views[0].means.sort(0).values, atol=1e-4)


def test_views_that_do_not_overlap_are_appended():
    cfg = FreeSplatConfig(latent_dim=8)
    h, w = 8, 8
    far_apart = np.stack([camera(0), camera(0)])
    far_apart[1, 0, 3] += 50.0
    c2w = torch.from_numpy(far_apart).float()
    K = torch.tensor([[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]]).expand(2, 3, 3)
    views = view_triplets(depth_output(torch.full((2, h, w), 3.0), 8),
                          torch.zeros(2, 8, h, w), K, c2w, torch.zeros(2, 3, h, w))  # fmt: skip
    assert len(TripletFusion(cfg)(views, K, c2w, (h, w))) == 2 * h * w


def test_backproject_then_project_returns_the_pixel_centres():
    c2w = torch.from_numpy(camera(3)[None]).float()
    K = torch.tensor([[[25.0, 0, 9.5], [0, 24.0, 7.0], [0, 0, 1]]])
    depth = 1 + torch.rand(1, 5, 7)
    pix, z = project(backproject(depth, K, c2w), K, torch.linalg.inv(c2w))
    v, u = torch.meshgrid(torch.arange(5) + 0.5, torch.arange(7) + 0.5, indexing="ij")
    assert torch.allclose(pix[0], torch.stack([u, v], -1).reshape(-1, 2), atol=1e-4)
    assert torch.allclose(z[0], depth.reshape(-1), atol=1e-5)


def rotate(q: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    """Rotate vec [3] by the wxyz quaternion q [4] (q v q*)."""
    conj = q * torch.tensor([1.0, -1, -1, -1])
    return quaternion_multiply(quaternion_multiply(q, torch.cat([vec.new_zeros(1), vec])),
                               conj)[1:]  # fmt: skip


def test_matrix_to_quaternion_rotates_like_the_matrix():
    torch.manual_seed(0)
    for angle in (0.1, 1.5, math.pi - 1e-3):
        axis = torch.nn.functional.normalize(torch.randn(3), dim=0)
        skew = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                             [-axis[1], axis[0], 0]])  # fmt: skip
        rot = torch.linalg.matrix_exp(angle * skew)
        q = matrix_to_quaternion(rot)
        vec = torch.randn(3)
        assert torch.allclose(rotate(q, vec), rot @ vec, atol=1e-5)


def test_codes_are_resampled_over_the_crop(tmp_path):
    # A code equal to the normalised frame x: after cropping, pixel centres map into the crop.
    codes = torch.linspace(0, 1, 27 * 2 + 1)[1::2].reshape(1, 1, 27, 1).expand(1, 27, 27, 1)
    out = crop_codes(codes, (0.25, 0.0, 0.75, 1.0), (4, 8))
    expected = 0.25 + (torch.arange(8) + 0.5) / 8 * 0.5
    assert torch.allclose(out[0, 0, :, 0], expected, atol=1e-5)
    views, targets = write_scene(tmp_path)
    scene = open_scene(views / "wall0000_00.zarr", targets / "wall0000_00.zarr")
    frames = scene.frames(np.arange(6), depth=True)
    assert frames.codes.shape == (6, 32, 32, 8) and frames.depth.shape == (6, 32, 32)
