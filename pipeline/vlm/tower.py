"""Dense pretraining of the tiny vision tower: each of its 27 x 27 patch features learns to
tell which object kind and which colour cover the patch (soft targets: the ray-cast share
of each). SigLIP comes to LLaVA-OneVision pretrained on web images; a random tiny tower
cannot tell a chair's patch from a cabinet's (a probe on random features scored below the
majority class), so ours is pretrained on the synthetic frames' own patch labels before the
projector and the LLM train on top of it. The heads are dropped afterwards: the pipeline
reads the tower's features, as it reads SigLIP's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from pipeline.synth.catalog import KINDS, PALETTE
from pipeline.synth.scene_graph import Scene
from pipeline.vlm.model import VLM
from pipeline.vlm.pretrain import warmup_cosine

LABELS = [kind.label for kind in KINDS]
COLOURS = list(PALETTE)


@dataclasses.dataclass(frozen=True)
class TowerRecipe:
    steps: int
    batch_size: int
    lr: float
    warmup_steps: int = 20


def patch_targets(scenes: Sequence[Scene], coverage: Sequence[np.ndarray]
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per frame and patch, the share of each kind (+ room last) [n, 729, kinds + 1] and of
    each colour (+ room) [n, 729, colours + 1]; rows sum to 1."""
    kinds, colours = [], []
    for scene, cov in zip(scenes, coverage, strict=True):
        room = np.clip(1 - cov.sum(1, keepdims=True), 0, 1)
        k = np.zeros((len(cov), len(LABELS) + 1), np.float32)
        c = np.zeros((len(cov), len(COLOURS) + 1), np.float32)
        for i, obj in enumerate(scene.objects):
            k[:, LABELS.index(obj.label)] += cov[:, i]
            c[:, COLOURS.index(obj.color)] += cov[:, i]
        k[:, -1:] += room
        c[:, -1:] += room
        kinds.append(k)
        colours.append(c)
    return torch.from_numpy(np.stack(kinds)), torch.from_numpy(np.stack(colours))


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return -(target * logits.log_softmax(-1)).sum(-1).mean()


def train_tower(vlm: VLM, rgb: np.ndarray, kinds: torch.Tensor, colours: torch.Tensor,
                recipe: TowerRecipe, seed: int,
                progress: Callable[[int, float], None] | None = None
                ) -> tuple[list[float], nn.ModuleList]:
    """AdamW on the whole vision tower plus two linear heads (kind, colour) over the patch
    features at `vision_feature_layer`; frames `rgb` uint8 [n, S, S, 3]. Leaves the tower
    frozen (requires_grad off) and in eval mode; returns the per-step losses and the heads."""
    tower = vlm.model.model.vision_tower
    hidden = vlm.model.config.vision_config.hidden_size
    gen = torch.Generator().manual_seed(seed)
    heads = nn.ModuleList([nn.Linear(hidden, kinds.shape[-1]),
                           nn.Linear(hidden, colours.shape[-1])])
    params = [*tower.parameters(), *heads.parameters()]
    for p in tower.parameters():
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=recipe.lr, weight_decay=0.0)
    sched = warmup_cosine(opt, recipe.warmup_steps, recipe.steps)
    tower.train()
    losses = []
    for step in range(recipe.steps):
        rows = torch.randint(len(rgb), (recipe.batch_size,), generator=gen)
        feats = vlm.vision_hidden(rgb[rows.numpy()])
        loss = (soft_cross_entropy(heads[0](feats), kinds[rows])
                + soft_cross_entropy(heads[1](feats), colours[rows]))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        losses.append(loss.item())
        if progress is not None:
            progress(step, losses[-1])
    tower.requires_grad_(False)
    tower.eval()
    return losses, heads.eval()


@torch.no_grad()
def patch_accuracy(vlm: VLM, heads: nn.ModuleList, rgb: np.ndarray, kinds: torch.Tensor,
                   colours: torch.Tensor, batch: int = 16, purity: float = 0.9
                   ) -> dict[str, float]:
    """Kind and colour accuracy of the heads on the patches one object covers to at least
    `purity` (the room excluded), and the majority kind's share of them."""
    hits: dict[str, list[torch.Tensor]] = {"kind": [], "colour": [], "truth": []}
    for start in range(0, len(rgb), batch):
        feats = vlm.vision_features(rgb[start:start + batch])
        k, c = kinds[start:start + batch], colours[start:start + batch]
        pure = (k[..., :-1].max(-1).values >= purity)
        truth = k.argmax(-1)[pure]
        hits["kind"].append(heads[0](feats).argmax(-1)[pure] == truth)
        hits["colour"].append(heads[1](feats).argmax(-1)[pure] == c.argmax(-1)[pure])
        hits["truth"].append(truth)
    truth = torch.cat(hits["truth"])
    majority = float(torch.bincount(truth).max()) / max(len(truth), 1)
    return {"kind": round(float(torch.cat(hits["kind"]).float().mean()), 4),
            "colour": round(float(torch.cat(hits["colour"]).float().mean()), 4),
            "kind_majority": round(majority, 4), "patches": len(truth)}
