"""Training scenes: a views store joined with its targets store, and the per-step view samplers.

`fixed` draws a step's views from the store's context rows (the `count` frames of
sample-frames); `released` draws them, as the released SplatTalk training does, from the
store's whole frame pool (docs/freesplat.md, "Views per step").
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pipeline.artifacts.views import read_views
from pipeline.artifacts.zarr_groups import open_store, read
from pipeline.core.errors import InputError


@dataclasses.dataclass
class Scene:
    """One scene's frames as tensors: everything a training step or the evaluation reads."""

    scene_id: str
    rgb: Tensor  # [F, 3, h, w] float in [0, 1]
    K: Tensor  # [F, 3, 3] pixel intrinsics of rgb
    c2w: Tensor  # [F, 4, 4]
    codes: Tensor  # [F, h, w, C] float32: the 27x27 codes resampled over rgb's crop
    depth: Tensor | None  # [F, h, w] metres, for evaluation only
    context: np.ndarray  # [V] ascending rows of the context views (the views store's)

    def to(self, device: torch.device) -> Scene:
        moved = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return Scene(**{k: v.to(device) if isinstance(v, Tensor) else v for k, v in moved.items()})


def crop_codes(codes: Tensor, crop: tuple[float, float, float, float], size: tuple[int, int]):
    """codes [F, g, g, C] over the full frame -> [F, h, w, C] bilinear over `crop` [x0,y0,x1,y1].

    The splat image covers only the crop box of the frame, so each of its pixel centres is
    mapped into the full frame before sampling (the released code skips this step).
    """
    h, w = size
    x0, y0, x1, y1 = crop
    xs = x0 + (torch.arange(w, dtype=torch.float32) + 0.5) / w * (x1 - x0)
    ys = y0 + (torch.arange(h, dtype=torch.float32) + 0.5) / h * (y1 - y0)
    gy, gx = torch.meshgrid(2 * ys - 1, 2 * xs - 1, indexing="ij")
    grid = torch.stack([gx, gy], dim=-1).expand(codes.shape[0], h, w, 2)
    sampled = torch.nn.functional.grid_sample(
        codes.permute(0, 3, 1, 2).float(), grid, mode="bilinear", align_corners=False,
        padding_mode="border",
    )  # fmt: skip
    return sampled.permute(0, 2, 3, 1)


def load_scene(views_path: Path, targets_path: Path) -> Scene:
    """Read a views store and its targets store, checking that their frames agree."""
    views = read_views(views_path, vlm=False)
    _, members = open_store(targets_path, "targets store", ("codes", "frame_ids"))
    frame_ids = read(members["frame_ids"], store=targets_path)
    if not np.array_equal(frame_ids, views.frame_ids):
        raise InputError(targets_path, f"frame_ids differ from those of {views_path}")
    codes = members["codes"]
    if codes.ndim != 4 or codes.shape[0] != len(frame_ids):
        raise InputError(targets_path / "codes", f"expected [F, g, g, C], found {codes.shape}")
    size = views.rgb.shape[1:3]
    return Scene(
        scene_id=views.scene_id,
        rgb=torch.from_numpy(views.rgb).permute(0, 3, 1, 2).float() / 255,
        K=torch.from_numpy(views.K).float(),
        c2w=torch.from_numpy(views.c2w).float(),
        codes=crop_codes(
            torch.from_numpy(read(codes, store=targets_path).astype(np.float32)), views.crop, size
        ),
        depth=None if views.depth is None else torch.from_numpy(views.depth),
        context=views.context,
    )


def load_scenes(views_dir: Path, targets_dir: Path) -> list[Scene]:
    """Every `<scene>.zarr` under `views_dir` that has a targets store, sorted by name."""
    paths = sorted(Path(views_dir).glob("*.zarr"))
    if not paths:
        raise InputError(views_dir, "no <scene>.zarr views stores here")
    missing = [p.name for p in paths if not (Path(targets_dir) / p.name).exists()]
    if missing:
        raise InputError(targets_dir, f"no targets store for {', '.join(missing)}")
    return [load_scene(p, Path(targets_dir) / p.name) for p in paths]


VIEW_SAMPLERS = ("fixed", "released")


def context_indices(n_frames: int, n_context: int, start: int) -> np.ndarray:
    """min(n_context, n_frames) distinct frames uniform over the sequence from `start`,
    wrapping round: (start + floor(i n_frames / n)) mod n_frames, in exact arithmetic."""
    n = min(n_context, n_frames)
    return (start + np.floor(np.arange(n) * n_frames / n).astype(np.int64)) % n_frames


def released_context(n_frames: int, n_context: int, start: int) -> np.ndarray:
    """The released sampler's context views: `torch.linspace(start, start + n_frames,
    n_context + 1, dtype=int64)[:-1] % n_frames`, its arithmetic reproduced: a float64 step
    n_frames / n_context, points before the midpoint counted from `start` and the others back
    from the end, each truncated. More views than frames repeat frames, as released."""
    steps = n_context + 1
    step = n_frames / n_context
    i = np.arange(n_context)
    from_start = start + step * i
    from_end = (start + n_frames) - step * (steps - 1 - i)
    points = np.where(i < steps // 2, from_start, from_end)
    return np.trunc(points).astype(np.int64) % n_frames


@dataclasses.dataclass
class Batch:
    scene: int
    context: np.ndarray  # [V] frame rows, in fusion order
    targets: np.ndarray  # [T] frame rows, drawn with replacement


def sample_batch(
    pools: list[tuple[int, np.ndarray]],
    n_context: int,
    n_targets: int,
    seed: int,
    step: int,
    rank: int,
    sampler: str = "released",
) -> Batch:
    """The views of one training step; `pools[s]` = (frames in scene s's store, its context
    rows). A function of (seed, step, rank) only, so a resumed run draws exactly the batches
    an uninterrupted one would. The scene is uniform; then
    - `released`: `released_context` from a uniform start over all F frames, and targets
      uniform over all F frames (with replacement, contexts included), as released;
    - `fixed`: the same draw restricted to the V context rows: `context_indices` over them
      from a uniform start, targets uniform over them."""
    rng = np.random.default_rng([seed, step, rank])
    scene = int(rng.integers(len(pools)))
    frames, rows = pools[scene]
    if sampler == "released":
        context = released_context(frames, n_context, int(rng.integers(frames)))
        return Batch(scene, context, rng.integers(frames, size=n_targets))
    if sampler != "fixed":
        raise ValueError(f"view sampler must be one of {VIEW_SAMPLERS}, not {sampler!r}")
    n = len(rows)
    context = rows[context_indices(n, n_context, int(rng.integers(n)))]
    return Batch(scene, context, rows[rng.integers(n, size=n_targets)])
