"""Two released-mode behaviours, hand-worked: code targets stretched over the crop, and the
export's fusion order from a random context view, wrapping round."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
from freesplat.wall import write_scene

from pipeline.artifacts.views import read_views
from pipeline.freesplat.data import crop_codes, open_scenes
from pipeline.stages.export_gaussians import ExportGaussiansParams, first_view


def column_codes(g: int) -> torch.Tensor:
    """[1, g, g, 1] codes whose value is the cell's column index."""
    return torch.arange(g, dtype=torch.float32).repeat(g, 1)[None, :, :, None]


def bilinear_columns(g: int, w: int, x0: float, x1: float) -> np.ndarray:
    """Where each of `w` pixel centres over [x0, x1] of the frame samples the columns:
    grid position u g - 1/2 (align_corners false), clamped at the border."""
    u = x0 + (np.arange(w) + 0.5) / w * (x1 - x0)
    return np.clip(u * g - 0.5, 0, g - 1)


def test_code_targets_over_the_crop_or_the_whole_frame():
    g, w = 27, 32
    crop = (0.125, 0.0, 0.875, 1.0)  # a 4:3 frame's central square, as the splat image is
    for box in (crop, (0.0, 0.0, 1.0, 1.0)):
        sampled = crop_codes(column_codes(g), box, (w, w))[0, 0, :, 0].numpy()
        np.testing.assert_allclose(sampled, bilinear_columns(g, w, box[0], box[2]), atol=1e-5)


def test_a_scene_with_full_code_targets_samples_the_whole_grid(tmp_path: Path):
    write_scene(tmp_path, "wall0000_00", frames=4, code_dim=8)
    (scene,) = open_scenes(tmp_path / "views", tmp_path / "targets")
    rows = np.array([0, 2])
    raw = torch.from_numpy(np.asarray(scene.codes[rows])).float()
    full = dataclasses.replace(scene, code_box="full").frames(rows).codes
    torch.testing.assert_close(full, crop_codes(raw, (0.0, 0.0, 1.0, 1.0), scene.size))
    cropped = scene.frames(rows).codes
    torch.testing.assert_close(cropped, crop_codes(raw, scene.crop, scene.size))
    assert not torch.equal(full, cropped)


def test_released_fusion_starts_at_a_seeded_view_and_wraps_round(tmp_path: Path):
    context = np.array([2, 5, 9, 11])
    write_scene(tmp_path, "wall0000_00", frames=12, code_dim=8, context=context)
    views = read_views(tmp_path / "views" / "wall0000_00.zarr")
    assert first_view(ExportGaussiansParams(), "wall0000_00", 4) == 0
    released = ExportGaussiansParams(view_order="released")
    starts = {first_view(released, f"scene{i:04d}_00", 4) for i in range(40)}
    assert starts == {0, 1, 2, 3}  # uniform over the views, fixed per scene
    assert first_view(released, "scene0007_00", 4) == first_view(released, "scene0007_00", 4)
    np.testing.assert_array_equal(views.context_views(2).frame_ids, views.frame_ids[[9, 11, 2, 5]])
    np.testing.assert_array_equal(views.context_views(0).frame_ids, views.frame_ids[context])
