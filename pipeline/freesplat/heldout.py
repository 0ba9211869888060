"""Geometry on held-out views: depth abs-rel and PSNR of a scene's non-context frames,
rendered from the Gaussians of its context views (the views store's `context` rows, the
views export-gaussians feeds the model), against the stored sensor depth and frames; and
the constant baselines (one depth, one colour) a model must beat."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pipeline.freesplat.data import SceneStore
from pipeline.freesplat.losses import abs_rel, psnr
from pipeline.freesplat.render import render

RENDER_BATCH = 8  # held-out views rendered per call


@dataclasses.dataclass(frozen=True)
class Baseline:
    """What a model that learnt nothing of a scene would guess: one depth, one colour."""

    depth: float  # metres, the median sensor depth of the training scenes
    rgb: tuple[float, float, float]  # their mean colour, [0, 1]

    @classmethod
    def of(cls, scenes: list[SceneStore]) -> Baseline:
        depths, colours = [], []
        for store in scenes:
            frames = store.frames(np.arange(store.n_frames), codes=False, depth=True)
            if frames.depth is None:
                raise ValueError(f"{store.views_path}: no depth to take a baseline from")
            depths.append(frames.depth[frames.depth > 0].numpy())
            colours.append(frames.rgb.mean(dim=(0, 2, 3)))
        rgb = torch.stack(colours).mean(0).tolist()
        return cls(float(np.median(np.concatenate(depths))), tuple(rgb))


def heldout_rows(store: SceneStore) -> np.ndarray:
    """The frames of the store that are not context views."""
    return np.setdiff1d(np.arange(store.n_frames), store.context)


@torch.no_grad()
def scene_geometry(model: torch.nn.Module, store: SceneStore, baseline: Baseline
                   ) -> dict[str, dict[str, float]]:
    """{"model" | "constant": {"abs_rel", "psnr"}} over the scene's held-out views."""
    ctx = store.frames(store.context, codes=False)
    gaussians, _ = model(ctx.rgb, ctx.K, ctx.c2w)
    rows = heldout_rows(store)
    depth_err, sq_err, const_depth, const_sq, n_views = [], [], [], [], 0
    for start in range(0, len(rows), RENDER_BATCH):
        tgt = store.frames(rows[start:start + RENDER_BATCH], codes=False, depth=True)
        out = render(gaussians, tgt.c2w, tgt.K, store.size)
        gt_rgb = tgt.rgb.permute(0, 2, 3, 1)
        n = len(gt_rgb)
        depth_err.append(abs_rel(out.depth, tgt.depth) * n)
        const_depth.append(abs_rel(torch.full_like(tgt.depth, baseline.depth), tgt.depth) * n)
        sq_err.append(float((out.rgb - gt_rgb).square().mean()) * n)
        const_sq.append(float((torch.tensor(baseline.rgb) - gt_rgb).square().mean()) * n)
        n_views += n
    return {
        "model": {"abs_rel": sum(depth_err) / n_views, "psnr": psnr(sum(sq_err) / n_views)},
        "constant": {"abs_rel": sum(const_depth) / n_views, "psnr": psnr(sum(const_sq) / n_views)},
    }
