"""The `encode-targets` stage: every frame of every scene's tokens -> codes on the unit sphere.

`data/targets/<scene>.zarr` holds `codes` float16 [F, 27, 27, C] (chunked by frame) and
`frame_ids` int64 [F], in the token store's order: the pseudo ground truth of the 3D
language field. Frames are encoded a batch at a time (memory stays at a few frames);
each store is written atomically, and a scene whose finished store has the same
fingerprint (tokens, autoencoder weights, params) is skipped.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
import zarr

from pipeline.artifacts.tokens import (
    TokenStore,
    frame_grid,
    open_token_stores,
    read_frames,
    scene_id,
    token_source,
)
from pipeline.artifacts.zarr_groups import create_array
from pipeline.autoencoder.model import WEIGHTS, Autoencoder, load_autoencoder
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.distributed import Shard, device_for_rank
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import file_sha256, fingerprint, identity, is_done, stamp_store
from pipeline.core.ownership import STORE
from pipeline.core.params import check, param
from pipeline.core.progress import StageTimer, track

STORE_VERSION = 1


@dataclasses.dataclass
class EncodeTargetsParams:
    """`encode_targets` section of params.yaml."""

    batch_frames: int = param(16, ge=1)  # frames encoded per forward pass (16 x 729 tokens)


@torch.no_grad()
def encode_store(model: Autoencoder, store: TokenStore, path: Path, batch_frames: int) -> None:
    """Write the codes of every frame of `store` as a targets group at `path`."""
    device = next(model.parameters()).device
    rows, cols = frame_grid(store)
    group = zarr.open_group(path, mode="w", zarr_format=3)
    shape = (store.tokens.shape[0], rows, cols, model.config.code_dim)
    codes = create_array(group, "codes", shape, "float16", (1, *shape[1:]))
    for start in range(0, store.tokens.shape[0], batch_frames):
        stop = min(start + batch_frames, store.tokens.shape[0])
        tokens = torch.from_numpy(read_frames(store, slice(start, stop))).to(device).float()
        batch = model.encode(tokens.reshape(-1, store.dim)).half().cpu().numpy()
        codes[start:stop] = batch.reshape(stop - start, *shape[1:])
    frame_ids = create_array(group, "frame_ids", store.frame_ids.shape, "int64")
    frame_ids[...] = store.frame_ids


def run(
    params: EncodeTargetsParams,
    tokens_dir: Path,
    ae_dir: Path,
    out: Path,
    device: str = "auto",
    prune: bool = False,
) -> list[Path]:
    """Write `<out>/<scene>.zarr` for every token store under `tokens_dir`; returns the written.

    Under `torchrun` rank r of W takes every W-th scene. Stores in `out` of scenes with no
    token store are kept, and counted, unless `prune`.
    """
    check(params, "encode_targets params")
    shard = Shard.from_env()
    timer = StageTimer(f"encode-targets[{shard.rank}/{shard.world}]", "frames")
    model = load_autoencoder(ae_dir, device_for_rank(device))
    weights = file_sha256(Path(ae_dir) / WEIGHTS)
    all_stores = open_token_stores(Path(tokens_dir))
    stores = all_stores[shard.rank :: shard.world]
    for store in stores:
        if store.dim != model.config.in_dim:
            raise InputError(
                store.path, f"D={store.dim}, but the autoencoder expects D={model.config.in_dim}"
            )
        if model.token_source and token_source(store) != model.token_source:
            raise InputError(
                store.path,
                f"tokens from {token_source(store)}, but the autoencoder was trained on "
                f"{model.token_source}",
            )
    written, frames = [], 0
    with output_root(out):
        if shard.rank == 0:  # `out` persists across DVC runs: scenes whose tokens are gone
            keep = {scene_id(s) for s in all_stores}
            prune_stale([Path(out)], keep, (".zarr",), "targets", prune)
        for store in track(stores, "encoding targets"):
            target = Path(out) / store.path.name
            expected = fingerprint(
                STORE_VERSION, dataclasses.asdict(params), weights, identity(store.path)
            )
            if is_done(target, expected):
                continue
            with atomic_path(target, STORE) as tmp:
                encode_store(model, store, tmp, params.batch_frames)
                zarr.open_group(tmp, mode="r+").attrs.update(
                    {
                        "version": STORE_VERSION,
                        "autoencoder": weights,
                        "code_dim": model.config.code_dim,
                        "grid": list(frame_grid(store)),
                    }
                )
                stamp_store(tmp, expected)
            written.append(target)
            frames += store.tokens.shape[0]
    skipped = len(stores) - len(written)
    timer.summary(frames, f"{len(written)} scenes written, {skipped} already done")
    return written
