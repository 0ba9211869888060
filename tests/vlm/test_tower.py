"""Dense patch pretraining of the vision tower: the soft targets, and that training teaches
the tower's features the colour of each patch (a linear head reads it on unseen frames)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.synth.catalog import PALETTE
from pipeline.synth.scene_graph import generate_scene
from pipeline.vlm import tower
from pipeline.vlm.model import VLM


def test_patch_targets_sum_kinds_and_colours_with_the_room_last():
    scene = generate_scene("t", np.random.default_rng(0), (4, 5), (2.6, 2.8), (3, 3), 0.0)
    cov = np.zeros((729, 3), np.float32)
    cov[0, 0] = 1.0  # patch 0: all object 0
    cov[1, 0], cov[1, 1] = 0.25, 0.5  # patch 1: a quarter object 0, half object 1, rest room
    kinds, colours = tower.patch_targets([scene], [cov])
    k0 = tower.LABELS.index(scene.objects[0].label)
    assert kinds[0, 0, k0] == 1.0 and kinds[0, 0].sum() == 1.0
    assert kinds[0, 2, -1] == 1.0  # an empty patch is all room
    torch.testing.assert_close(kinds.sum(-1), torch.ones(1, 729))
    torch.testing.assert_close(colours.sum(-1), torch.ones(1, 729))
    assert kinds[0, 1, -1] == pytest.approx(0.25)
    c1 = tower.COLOURS.index(scene.objects[1].color)
    assert colours[0, 1, c1] >= 0.5


def test_training_teaches_the_features_each_patch_colour(tiny_dir):
    """Frames of flat colour blocks (a 3 x 3 grid of colours per frame): after training,
    the colour head reads unseen frames' patches far above chance (1 / 12)."""
    vlm = VLM.load(str(tiny_dir))
    rng = np.random.default_rng(0)
    palette = np.array([PALETTE[c] for c in tower.COLOURS], np.uint8)

    def frames(n: int) -> tuple[np.ndarray, torch.Tensor]:
        idx = rng.integers(len(palette), size=(n, 3, 3))
        rgb = palette[idx].repeat(128, 1).repeat(128, 2)  # [n, 384, 384, 3]
        patch = idx.repeat(9, 1).repeat(9, 2).reshape(n, 729)
        colours = torch.nn.functional.one_hot(torch.from_numpy(patch), len(palette) + 1)
        return rgb, colours.float()

    rgb, colours = frames(48)
    kinds = torch.zeros(48, 729, len(tower.LABELS) + 1)
    kinds[..., -1] = 1
    recipe = tower.TowerRecipe(steps=60, batch_size=8, lr=3e-3)
    torch.manual_seed(0)
    losses, heads = tower.train_tower(vlm, rgb, kinds, colours, recipe, seed=0)
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    assert not any(p.requires_grad for p in vlm.model.model.vision_tower.parameters())
    test_rgb, test_colours = frames(8)
    with torch.no_grad():
        pred = heads[1](vlm.vision_features(test_rgb)).argmax(-1)
    accuracy = float((pred == test_colours.argmax(-1)).float().mean())
    assert accuracy > 0.6, accuracy
