"""The `encode-targets` stage: every pool frame -> codes on the unit sphere, in one pass.

`data/targets/<scene>.zarr` holds `codes` float16 [F, 27, 27, C] (chunked by frame) and
`frame_ids` int64 [F], in the views store's order: the pseudo ground truth of the 3D
language field, which is all train-splat reads of the VLM. Per batch of frames, decoded
from the scan (`pipeline.artifacts.vlm_frames`), it runs the vision tower, the projector
(the tokens, rounded to float16 as the token store holds them) and the autoencoder's
encoder, and keeps only the codes: at ScanNet's size a frame's codes are 0.37 MB where its
tokens are 4.8 MB, and no raw token of the pool is ever written. The codes of a frame in
the token sample are those encode(tokens) gives for its stored tokens.

Each store is written atomically; a scene whose finished store has the same fingerprint
(views store, VLM, autoencoder weights, params) is skipped. Under `torchrun` rank r of W
takes every W-th scene.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
import zarr

from pipeline.artifacts.scan_manifest import read_manifest
from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.views import open_views
from pipeline.artifacts.vlm_frames import frame_batches, scan_of
from pipeline.artifacts.zarr_groups import create_array, create_frames, read
from pipeline.autoencoder.model import WEIGHTS, Autoencoder, load_autoencoder
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.distributed import Shard, device_for_rank
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import file_sha256, fingerprint, identity, is_done, stamp_store
from pipeline.core.ownership import STORE
from pipeline.core.params import check, param
from pipeline.core.progress import StageTimer, track
from pipeline.vlm.checkpoints import check_checkpoint, model_identity, resolve_dtype
from pipeline.vlm.model import VLM

STORE_VERSION = 2


@dataclasses.dataclass
class EncodeTargetsParams:
    """`encode_targets` section of params.yaml (the VLM is `extract_tokens`' model)."""

    batch_frames: int = param(16, ge=1)  # frames per forward pass (16 x 729 tokens)
    decode_workers: int = param(4, ge=1)  # threads decoding the scan's frames (not in the output)


def check_sources(vlm: VLM, model: Autoencoder, model_name: str, where: Path) -> None:
    """The autoencoder must take this VLM's tokens: its D, and the VLM it was trained on."""
    if vlm.hidden_size != model.config.in_dim:
        raise InputError(
            where, f"the VLM gives D={vlm.hidden_size}, the autoencoder expects "
                   f"D={model.config.in_dim}",
        )  # fmt: skip
    source = {
        "model": model_name,
        "revision": vlm.revision,
        "vision_feature_layer": vlm.vision_feature_layer,
    }
    if model.token_source and source != model.token_source:
        raise InputError(
            where, f"the VLM is {source}, but the autoencoder was trained on tokens of "
                   f"{model.token_source}",
        )  # fmt: skip


@torch.no_grad()
def encode_scene(
    vlm: VLM,
    model: Autoencoder,
    batches: Iterable[tuple[int, np.ndarray]],
    n_frames: int,
    path: Path,
    frame_ids: np.ndarray,
) -> None:
    """Write the codes of `n_frames` frames, given as (start, uint8 pixels) `batches`, as a
    targets group at `path`."""
    group = zarr.open_group(path, mode="w", zarr_format=3)
    rows, cols = vlm.grid
    shape = (n_frames, rows, cols, model.config.code_dim)
    codes = create_frames(group, "codes", shape, "float16")
    device = next(model.parameters()).device
    for start, rgb in batches:
        tokens = vlm.image_tokens(torch.from_numpy(rgb)).to(torch.float16)
        flat = tokens.to(device).float().reshape(-1, vlm.hidden_size)
        batch = model.encode(flat).half().cpu().numpy()
        codes[start : start + len(rgb)] = batch.reshape(len(rgb), *shape[1:])
    create_array(group, "frame_ids", frame_ids.shape, "int64")[...] = frame_ids


def run(
    params: EncodeTargetsParams,
    views_dir: Path,
    scans: Path,
    model_name: str,
    revision: str | None,
    dtype: str,
    ae_dir: Path,
    out: Path,
    device: str = "auto",
    prune: bool = False,
) -> list[Path]:
    """Write `<out>/<scene>.zarr` for every views store under `views_dir`, decoding its frames
    from the scans of the manifest `scans` and running the VLM `model_name` (the token
    store's) and the autoencoder in `ae_dir`; returns the stores written.

    Under `torchrun` rank r of W takes every W-th scene. Stores in `out` of scenes with no
    views store are kept, and counted, unless `prune`.
    """
    check(params, "encode_targets params")
    shard = Shard.from_env()
    timer = StageTimer(f"encode-targets[{shard.rank}/{shard.world}]", "frames")
    torch_device = device_for_rank(device)
    check_checkpoint(model_name, revision)
    model = load_autoencoder(ae_dir, torch_device)
    weights = file_sha256(Path(ae_dir) / WEIGHTS)
    manifest = read_manifest(scans)
    all_views = list(scene_paths(Path(views_dir), ".zarr", "views store").values())
    mine = all_views[shard.rank :: shard.world]
    source = fingerprint(
        model_identity(model_name, revision), str(resolve_dtype(dtype, torch_device))
    )
    vlm: VLM | None = None
    written, frames = [], 0
    with output_root(out):
        if shard.rank == 0:  # `out` persists across DVC runs: scenes whose views are gone
            keep = {p.stem for p in all_views}
            prune_stale([Path(out)], keep, (".zarr",), "targets", prune)
        for views_path in track(mine, "encoding targets"):
            views = open_views(views_path)
            target = Path(out) / views_path.name
            expected = fingerprint(
                STORE_VERSION, params.batch_frames, weights, source, identity(views_path)
            )
            if is_done(target, expected):
                continue
            if vlm is None:
                vlm = VLM.load(model_name, revision, torch_device, dtype)
                check_sources(vlm, model, model_name, Path(ae_dir))
            scene = scan_of(manifest, views, views_path)
            frame_ids = read(views["frame_ids"], store=views_path)
            batches = frame_batches(
                scene, frame_ids, vlm.image_size, params.batch_frames, params.decode_workers
            )
            with atomic_path(target, STORE) as tmp:
                encode_scene(vlm, model, batches, len(frame_ids), tmp, frame_ids)
                zarr.open_group(tmp, mode="r+").attrs.update(
                    {
                        "version": STORE_VERSION,
                        "autoencoder": weights,
                        "code_dim": model.config.code_dim,
                        "grid": list(vlm.grid),
                    }
                )
                stamp_store(tmp, expected)
            written.append(target)
            frames += len(frame_ids)
    skipped = len(mine) - len(written)
    timer.summary(frames, f"{len(written)} scenes written, {skipped} already done")
    return written
