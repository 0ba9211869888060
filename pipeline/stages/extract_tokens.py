"""The `extract-tokens` stage: `data/views/<scene>.zarr` -> `data/tokens/<scene>.zarr`.

Per frame, exactly the 729 x D tokens LLaVA-OneVision feeds its LLM for one base tile of
the frame's `rgb_vlm` image (see `pipeline.vlm.VLM.image_tokens`), stored float16 and
chunked by frame. Batched; the store of the previous batch is written on a background
thread while the next one is computed. Per scene the output is atomic and resumable (a
finished store with the same fingerprint is skipped) and, under `torchrun`, scenes are
sharded by rank: rank r of W takes scenes[r::W].
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import zarr

from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.tokens import CODECS, STORE_VERSION, create_tokens
from pipeline.artifacts.views import open_views
from pipeline.artifacts.zarr_groups import read
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.distributed import Shard, device_for_rank
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import fingerprint, identity, is_done, stamp_store
from pipeline.core.ownership import STORE
from pipeline.core.params import check, param
from pipeline.core.progress import StageTimer, track
from pipeline.vlm.checkpoints import DTYPES, check_checkpoint, model_identity, resolve_dtype
from pipeline.vlm.model import VLM


@dataclasses.dataclass
class ExtractTokensParams:
    """The `extract_tokens` section of params.yaml."""

    model: str = "data/models/tiny-llava-ov"  # a local directory or a hub id
    revision: str | None = None  # hub revision (pin a commit sha for exact resume)
    # auto: bf16 on CUDA, float32 on CPU (the released extraction: float16)
    dtype: str = param("auto", choices=DTYPES, released="float16")
    batch_size: int = param(16, ge=1)  # frames per forward pass
    codec: str = param("zstd", choices=CODECS)  # none | zstd | blosc-zstd | blosc-lz4
    level: int = param(1, ge=0, le=22)  # Zstd(1) keeps ~1.08x at near-uncompressed speed

    def relations(self) -> list[tuple[bool, str]]:
        ok = not self.codec.startswith("blosc") or self.level <= 9
        return [(ok, f"level must be <= 9 with {self.codec}, not {self.level}")]


def _batches(rgb_vlm: zarr.Array, batch_size: int, store: Path) -> Iterator[tuple[int, np.ndarray]]:
    """(start, uint8 [b, S, S, 3]) batches of the views `store`, each read on a thread while
    the last is used."""
    n = rgb_vlm.shape[0]
    starts = list(range(0, n, batch_size))
    with ThreadPoolExecutor(max_workers=1) as reader:
        pending = reader.submit(read, rgb_vlm, slice(0, batch_size), store) if starts else None
        for k, start in enumerate(starts):
            batch = pending.result()  # type: ignore[union-attr]
            if k + 1 < len(starts):
                nxt = starts[k + 1]
                pending = reader.submit(read, rgb_vlm, slice(nxt, nxt + batch_size), store)
            yield start, batch


def extract_scene(
    model: VLM,
    views: zarr.Group,
    store: Path,
    attrs: dict,
    params: ExtractTokensParams,
    views_path: Path,
) -> tuple[int, int]:
    """Write the token store of one scene at `store` (a temporary path) from the views store
    `views` (opened from `views_path`); (frames, non-finite). The caller stamps it."""
    rgb_vlm = views["rgb_vlm"]
    frame_ids = read(views["frame_ids"], store=views_path)
    tokens = create_tokens(
        store,
        len(frame_ids),
        model.tokens_per_image,
        model.hidden_size,
        frame_ids,
        attrs,
        params.codec,
        params.level,
    )
    nonfinite = 0
    with ThreadPoolExecutor(max_workers=1) as writer:
        written: Future | None = None
        for start, rgb in _batches(rgb_vlm, params.batch_size, views_path):
            pixels = torch.from_numpy(rgb)
            if model.device.type == "cuda":
                pixels = pixels.pin_memory()
            out = model.image_tokens(pixels).to(torch.float16).cpu().numpy()
            nonfinite += int(out.size - np.isfinite(out).sum())
            if written is not None:
                written.result()
            written = writer.submit(tokens.__setitem__, slice(start, start + len(out)), out)
        if written is not None:
            written.result()
    return len(frame_ids), nonfinite


def run(
    params: ExtractTokensParams,
    views_dir: Path,
    out: Path,
    device: str = "auto",
    only_scene: str | None = None,
    shard: Shard | None = None,
    prune: bool = False,
) -> list[Path]:
    """Token stores `<out>/<scene>.zarr` for this rank's scenes; returns the ones written.

    Stores in `out` of scenes absent from `views_dir` are kept, and counted, unless `prune`."""
    check(params, "extract_tokens params")
    shard = shard or Shard.from_env()
    views_dir, out = Path(views_dir), Path(out)
    stores = list(scene_paths(views_dir, ".zarr", "views store", only_scene).values())
    mine = stores[shard.rank :: shard.world]
    check_checkpoint(params.model, params.revision)
    torch_device = device_for_rank(device)
    dtype = resolve_dtype(params.dtype, torch_device)
    model_id = model_identity(params.model, params.revision)
    timer = StageTimer(f"extract-tokens[{shard.rank}/{shard.world}]", "frames")
    model: VLM | None = None
    written, skipped, frames, nonfinite = [], 0, 0, 0
    with output_root(out):
        if shard.rank == 0 and only_scene is None:
            prune_stale([out], {s.stem for s in stores}, (".zarr",), "token stores", prune)
        for views_path in track(mine, "extracting tokens"):
            scene = views_path.stem
            views = open_views(views_path)
            target = out / f"{scene}.zarr"
            expected = fingerprint(
                STORE_VERSION,
                f"views:{identity(views_path)}",
                model_id,
                params.revision,
                str(dtype),
                params.codec,
                params.level,
            )
            if is_done(target, expected):
                skipped += 1
                continue
            if model is None:
                model = VLM.load(params.model, params.revision, torch_device, params.dtype)
            size = tuple(views["rgb_vlm"].shape[1:3])
            if size != (model.image_size, model.image_size):
                raise InputError(
                    views_path / "rgb_vlm",
                    f"frames are {size[0]}x{size[1]} but the model's vision "
                    f"tower takes {model.image_size}x{model.image_size}",
                )
            attrs = {
                "model": params.model,
                "revision": params.revision,
                "vision_feature_layer": model.vision_feature_layer,
                "vision_feature_select_strategy": model.select_strategy,
                "grid": list(model.grid),
                "hidden_size": model.hidden_size,
                "compute_dtype": str(dtype).removeprefix("torch."),
                "scene_id": str(views.attrs.get("scene_id", scene)),
            }
            with atomic_path(target, STORE) as tmp:
                n, bad = extract_scene(model, views, tmp, attrs, params, views_path)
                stamp_store(tmp, expected)
            frames += n
            nonfinite += bad
            written.append(target)
    extra = f"{len(written)} scenes written, {skipped} already done"
    if nonfinite:
        extra += f", {nonfinite} non-finite token values (float16 overflow)"
    timer.summary(frames, extra)
    return written
