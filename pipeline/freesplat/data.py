"""Training scenes: a views store joined with its targets store, read on demand, and the
per-step view samplers.

A `SceneStore` keeps in memory only what is small (frame count, context rows, K, c2w, the
scene id and open zarr handles); `frames` reads the rows a step or the evaluation asks for
(RGB, codes, depth) from the stores, each chunk checked against its CRC32C, resamples the
codes over the crop and moves just those frames to the device (docs/freesplat.md, "Memory").

`fixed` draws a step's views from the store's context rows (the `count` frames of
sample-frames); `released` draws them, as the released SplatTalk training does, from the
store's whole frame pool (docs/freesplat.md, "Views per step").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch
import zarr
from torch import Tensor

from pipeline.artifacts.views import open_views
from pipeline.artifacts.zarr_groups import open_store, read
from pipeline.core.errors import InputError


@dataclasses.dataclass
class Frames:
    """Some frames of one scene as tensors on one device: what a step or the evaluation reads."""

    rgb: Tensor  # [n, 3, h, w] float in [0, 1]
    K: Tensor  # [n, 3, 3] pixel intrinsics of rgb
    c2w: Tensor  # [n, 4, 4]
    codes: Tensor | None  # [n, h, w, C] float32: the 27x27 codes resampled over rgb's crop
    depth: Tensor | None  # [n, h, w] metres (0: no reading), for evaluation and the depth loss

    def to(self, device: torch.device | str) -> Frames:
        moved = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return Frames(**{k: None if v is None else v.to(device) for k, v in moved.items()})


CODE_BOXES = ("crop", "full")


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


@dataclasses.dataclass
class SceneStore:
    """One scene's views and targets stores: the small arrays in memory, images on demand."""

    scene_id: str
    views_path: Path
    targets_path: Path
    K: Tensor  # [F, 3, 3] float32
    c2w: Tensor  # [F, 4, 4] float32
    context: np.ndarray  # [V] ascending rows of the context views (the views store's)
    crop: tuple[float, float, float, float]
    rgb: zarr.Array  # [F, h, w, 3] uint8, a chunk a frame
    codes: zarr.Array  # [F, g, g, C] float16, a chunk a frame
    depth: zarr.Array | None  # [F, h, w] float32
    # The box the 27 x 27 codes are resampled over for the targets: `crop`, the RGB's field
    # of view (ours), or `full`, the whole frame stretched over the crop (as released)
    code_box: str = "crop"

    @property
    def n_frames(self) -> int:
        return self.K.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        return tuple(self.rgb.shape[1:3])

    @property
    def code_dim(self) -> int:
        return self.codes.shape[-1]

    def frames(
        self, rows: np.ndarray, device: torch.device | str = "cpu", codes: bool = True,
        depth: bool = False,
    ) -> Frames:  # fmt: skip
        """Frames `rows` (any order, repeats allowed) read from the stores onto `device`;
        codes (cropped) and depth only when asked for. A damaged chunk is an `InputError`."""
        unique, inverse = np.unique(np.asarray(rows, dtype=np.int64), return_inverse=True)
        index = torch.from_numpy(inverse)

        def load(array: zarr.Array, store: Path) -> Tensor:
            return torch.from_numpy(read(array, (unique,), store=store, orthogonal=True))

        rgb = load(self.rgb, self.views_path).permute(0, 3, 1, 2).float() / 255
        code_maps = None
        if codes:
            raw = load(self.codes, self.targets_path).float()
            box = self.crop if self.code_box == "crop" else (0.0, 0.0, 1.0, 1.0)
            code_maps = crop_codes(raw, box, self.size)[index].to(device)
        want_depth = depth and self.depth is not None
        rows_t = torch.from_numpy(unique)[index]
        return Frames(
            rgb=rgb[index].to(device),
            K=self.K[rows_t].to(device),
            c2w=self.c2w[rows_t].to(device),
            codes=code_maps,
            depth=load(self.depth, self.views_path)[index].to(device) if want_depth else None,
        )


def open_scene(views_path: Path, targets_path: Path) -> SceneStore:
    """Open a views store and its targets store, checking that their frames agree (frame_ids
    and the codes' shape; no image is read)."""
    views_path, targets_path = Path(views_path), Path(targets_path)
    group = open_views(views_path)
    members = dict(group.arrays())
    frame_ids = read(members["frame_ids"], store=views_path)
    _, targets = open_store(targets_path, "targets store", ("codes", "frame_ids"))
    if not np.array_equal(read(targets["frame_ids"], store=targets_path), frame_ids):
        raise InputError(targets_path, f"frame_ids differ from those of {views_path}")
    codes = targets["codes"]
    if codes.ndim != 4 or codes.shape[0] != len(frame_ids):
        raise InputError(targets_path / "codes", f"expected [F, g, g, C], found {codes.shape}")
    return SceneStore(
        scene_id=str(group.attrs["scene_id"]),
        views_path=views_path,
        targets_path=targets_path,
        K=torch.from_numpy(read(members["K"], store=views_path)).float(),
        c2w=torch.from_numpy(read(members["c2w"], store=views_path)).float(),
        context=read(members["context"], store=views_path),
        crop=tuple(group.attrs["crop"]),
        rgb=members["rgb"],
        codes=codes,
        depth=members.get("depth"),
    )


def open_scenes(
    views_dir: Path, targets_dir: Path, only: list[str] | None = None, where: Path | None = None
) -> list[SceneStore]:
    """Every `<scene>.zarr` under `views_dir` (or only the scenes `only` lists, read from the
    scene list `where`), each with its targets store, sorted by name."""
    paths = sorted(Path(views_dir).glob("*.zarr"))
    if only is not None:
        absent = sorted(set(only) - {p.stem for p in paths})
        if absent:
            shown = ", ".join(absent[:3]) + (" ..." if len(absent) > 3 else "")
            raise InputError(where or views_dir, f"{len(absent)} listed scene(s) have no views "
                             f"store in {views_dir}: {shown}")  # fmt: skip
        paths = [p for p in paths if p.stem in set(only)]
    if not paths:
        raise InputError(views_dir, "no <scene>.zarr views stores here")
    missing = [p.name for p in paths if not (Path(targets_dir) / p.name).exists()]
    if missing:
        raise InputError(targets_dir, f"no targets store for {', '.join(missing)}")
    return [open_scene(p, Path(targets_dir) / p.name) for p in paths]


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


def read_batch(scenes: list[SceneStore], batch: Batch, depth: bool = False
               ) -> tuple[Frames, Frames]:
    """The frames of one step on the CPU: its context views (no codes: the model does not
    read them) and its target views; with `depth` (the depth loss) the depth of both."""
    scene = scenes[batch.scene]
    return (scene.frames(batch.context, codes=False, depth=depth),
            scene.frames(batch.targets, depth=depth))


T = TypeVar("T")


def prefetched(read: Callable[[int], T], steps: range) -> Iterator[tuple[int, T]]:
    """(step, read(step)) for each step in order, the next step's read running in a background
    thread while the caller works on this one; an error of read(k) is raised at step k."""
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="prefetch") as pool:
        ahead = pool.submit(read, steps[0]) if steps else None
        for i, step in enumerate(steps):
            current = ahead
            ahead = pool.submit(read, steps[i + 1]) if i + 1 < len(steps) else None
            yield step, current.result()
