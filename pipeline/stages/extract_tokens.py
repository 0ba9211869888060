"""The `extract-tokens` stage: the token sample, `data/tokens/<scene>.zarr`.

Raw tokens are written only for the frames that need them: the autoencoder trains on them
(`train_ae.frames_per_scene` of them per scene) and the `frames` sampler (the 2D baseline)
shows them to the LLM. That is `frames` of the views store's pool, spaced uniformly (at
ScanNet's size and D = 3,584 a frame's tokens are 4.8 MB, so every frame would be 12 TB);
train-splat reads codes, which encode-targets makes from every pool frame in one pass.

Per frame, exactly the 729 x D tokens LLaVA-OneVision feeds its LLM for one base tile of
the whole frame, decoded from the scan (`pipeline.artifacts.vlm_frames`) and stored
float16, chunked by frame. Batched; each batch is written on a background thread while
the next one is computed. Per scene the output is atomic and resumable (a finished store
with the same fingerprint is skipped) and, under `torchrun`, scenes are sharded by rank:
rank r of W takes scenes[r::W].
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import zarr

from pipeline.artifacts.scan_manifest import ScanManifest, read_manifest
from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.tokens import STORE_VERSION, create_tokens
from pipeline.artifacts.views import open_views
from pipeline.artifacts.vlm_frames import frame_batches, scan_of
from pipeline.artifacts.zarr_groups import read
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.distributed import Shard, device_for_rank
from pipeline.core.fingerprint import fingerprint, identity, is_done, stamp_store
from pipeline.core.ownership import STORE
from pipeline.core.params import check
from pipeline.core.progress import StageTimer, track
from pipeline.selection.samplers import spaced
from pipeline.vlm.checkpoints import check_checkpoint, model_identity, resolve_dtype
from pipeline.vlm.extraction import ExtractTokensParams
from pipeline.vlm.model import VLM


def token_frames(views: zarr.Group, views_path: Path, count: int) -> np.ndarray:
    """The frame ids of a views store whose tokens are stored: `count` of its pool, spaced."""
    frame_ids = read(views["frame_ids"], store=views_path)
    return frame_ids[spaced(len(frame_ids), count)]


def extract_scene(
    model: VLM,
    manifest: ScanManifest,
    views: zarr.Group,
    store: Path,
    attrs: dict,
    params: ExtractTokensParams,
    views_path: Path,
) -> tuple[int, int]:
    """Write the token store of one scene at `store` (a temporary path) for the token
    frames of the views store `views` (opened from `views_path`), decoded from its scan in
    `manifest`; (frames, non-finite). The caller stamps it."""
    scene = scan_of(manifest, views, views_path)
    frame_ids = token_frames(views, views_path, params.frames)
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
    batches = frame_batches(
        scene, frame_ids, model.image_size, params.batch_size, params.decode_workers
    )
    with ThreadPoolExecutor(max_workers=1) as writer:
        written: Future | None = None
        for start, rgb in batches:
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
    scans: Path,
    out: Path,
    device: str = "auto",
    only_scene: str | None = None,
    shard: Shard | None = None,
    prune: bool = False,
) -> list[Path]:
    """Token stores `<out>/<scene>.zarr` for this rank's scenes of `views_dir`, their frames
    decoded from the scans of the manifest `scans`; returns the ones written.

    Stores in `out` of scenes absent from `views_dir` are kept, and counted, unless `prune`."""
    check(params, "extract_tokens params")
    shard = shard or Shard.from_env()
    views_dir, out = Path(views_dir), Path(out)
    stores = list(scene_paths(views_dir, ".zarr", "views store", only_scene).values())
    mine = stores[shard.rank :: shard.world]
    check_checkpoint(params.model, params.revision)
    manifest = read_manifest(scans)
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
                params.frames,
            )
            if is_done(target, expected):
                skipped += 1
                continue
            if model is None:
                model = VLM.load(params.model, params.revision, torch_device, params.dtype)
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
                n, bad = extract_scene(model, manifest, views, tmp, attrs, params, views_path)
                stamp_store(tmp, expected)
            frames += n
            nonfinite += bad
            written.append(target)
    extra = f"{len(written)} scenes written, {skipped} already done"
    if nonfinite:
        extra += f", {nonfinite} non-finite token values (float16 overflow)"
    timer.summary(frames, extra)
    return written
