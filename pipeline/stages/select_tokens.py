"""The `select-tokens` stage: per scene, which K Gaussians (or 2D tokens) the LLM sees.

`data/selected/<scene>.parquet` (docs/design.md): `gaussian_id` int64 (row of
`data/gaussians/<scene>.parquet`; for `frames`, frame index x 729 + token index into
`data/tokens/<scene>.zarr`), `rank` int32 (position in the order handed to the LLM; rows
are stored in rank order), `score` float32 (the sampler's, `pipeline.selection.samplers`); file
metadata `sampler`, `n_blocks` (= K / 729, the blocks actually selected: at most the
param), `k` (= K rows), `order`, `scene_id`, `fingerprint`.

The sampler is the top-level params key `sampler` (so that `dvc exp run -S sampler=fps`
works); the rest is the `select_tokens` section. Each file is written atomically; a scene
whose finished file has the same fingerprint (inputs, autoencoder for entropy, sampler,
params) is skipped.
"""

from __future__ import annotations

import dataclasses
import zlib
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.gaussians import read_metadata, read_parquet
from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.selected import FRAMES, SamplerParam, selection_table
from pipeline.artifacts.tables import write_table
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK, open_tokens
from pipeline.autoencoder.model import WEIGHTS, load_autoencoder
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.distributed import resolve_device
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import file_sha256, fingerprint, identity, is_done
from pipeline.core.ownership import STAMPED_FILE
from pipeline.core.params import check
from pipeline.core.progress import StageTimer, track
from pipeline.selection import samplers
from pipeline.selection.params import SelectTokensParams

VERSION = 2  # 2: ties in the entropy ranking broken by row index (samplers.ranked)
def input_identity(path: Path, code_dim: int | None) -> str:
    """What a scene's selection depends on in its input: a token store's identity, or a
    Gaussians file's `fingerprint` metadata (its SHA-256 where it has none). `code_dim`,
    when given, is the C the autoencoder decodes, checked against the file's."""
    if path.suffix == ".zarr":
        return identity(path)
    metadata = read_metadata(path)
    if code_dim is not None and metadata.get("code_dim") != str(code_dim):
        raise InputError(
            path, f"codes have C = {metadata.get('code_dim')}, the autoencoder decodes {code_dim}"
        )
    return identity(path)


def select_gaussians(
    params: SelectTokensParams,
    sampler: str,
    path: Path,
    rng: np.random.Generator,
    decode: samplers.Decoder | None,
    device: torch.device | None = None,
) -> samplers.Selection:
    """Run a 3D sampler on one Gaussians file (entropy ranked on `device`), then put the
    selection in `params.order`."""
    data = read_parquet(path, ["means", "codes"] if sampler == "entropy" else ["means"])
    means = data["means"]
    bad = int((~np.isfinite(means).all(axis=1)).sum())
    if bad:
        raise InputError(path, f"{bad} Gaussians have a non-finite centre")
    if sampler == "entropy":
        if decode is None:
            raise ValueError("the entropy sampler needs a decoder")
        selection = samplers.entropy(
            data["codes"], decode, params.n_blocks, path, params.chunk,
            params.entropy_precision, device,
        )  # fmt: skip
    elif sampler == "fps":
        selection = samplers.fps(means, params.n_blocks, rng, path, params.fps_height)
    elif sampler == "random":
        selection = samplers.random(len(means), params.n_blocks, rng, path)
    else:
        selection = samplers.density(
            means, params.n_blocks, rng, path, params.neighbours, params.density_order
        )
    return samplers.spatial_order(selection, means) if params.order == "spatial" else selection


def select_frames(params: SelectTokensParams, store_path: Path) -> samplers.Selection:
    """The 2D baseline on one token store; its (frame, token) order is already spatial."""
    store = open_tokens(store_path)
    if store.tokens.shape[1] != TOKENS_PER_BLOCK:
        raise InputError(
            store_path, f"{store.tokens.shape[1]} tokens a frame, not {TOKENS_PER_BLOCK}"
        )
    return samplers.frames(
        store.tokens.shape[0], params.n_blocks, store_path, params.frames_pick, params.seed
    )


def run(
    params: SelectTokensParams,
    sampler: str,
    gaussians_dir: Path,
    tokens_dir: Path,
    ae_dir: Path,
    out: Path,
    device: str = "auto",
    only_scene: str | None = None,
    prune: bool = False,
) -> list[Path]:
    """Write `<out>/<scene>.parquet` for every scene: Gaussians files under `gaussians_dir`,
    or token stores under `tokens_dir` for `frames`. `ae_dir` is read for `entropy` only.
    Selections of scenes absent from the inputs are kept, and counted, unless `prune`."""
    check(params, "select_tokens params")
    check(SamplerParam(sampler), "the sampler argument")
    timer = StageTimer("select-tokens", "scenes")
    if sampler == FRAMES:
        inputs = scene_paths(tokens_dir, ".zarr", "token store", only_scene)
    else:
        inputs = scene_paths(gaussians_dir, ".parquet", "Gaussians file", only_scene)
    decode, weights, code_dim, torch_device = None, None, None, None
    if sampler == "entropy":
        torch_device = resolve_device(device)
        model = load_autoencoder(ae_dir, torch_device)
        weights, code_dim = file_sha256(Path(ae_dir) / WEIGHTS), model.config.code_dim

        def decode(codes: torch.Tensor) -> torch.Tensor:
            return model.decode(codes.to(torch_device))

    written = []
    with output_root(out):
        if only_scene is None:  # `out` persists across DVC runs
            prune_stale([Path(out)], set(inputs), (".parquet",), "selections", prune)
        for scene, path in track(list(inputs.items()), f"selecting tokens ({sampler})"):
            target = Path(out) / f"{scene}.parquet"
            identity = input_identity(path, code_dim)
            expected = fingerprint(VERSION, sampler, dataclasses.asdict(params), identity, weights)
            if is_done(target, expected):
                continue
            if sampler == FRAMES:
                selection = select_frames(params, path)
            else:
                rng = np.random.default_rng([params.seed, zlib.crc32(scene.encode())])
                selection = select_gaussians(params, sampler, path, rng, decode, torch_device)
            k = len(selection[0])
            metadata = {
                "sampler": sampler,
                "n_blocks": str(k // TOKENS_PER_BLOCK),  # <image> placeholders
                "k": str(k),
                "order": params.order,
                "scene_id": scene,
                "fingerprint": expected,
            }
            with atomic_path(target, STAMPED_FILE) as tmp:
                write_table(tmp, selection_table(*selection, metadata))
            written.append(target)
    skipped = len(inputs) - len(written)
    timer.summary(len(inputs), f"{len(written)} written, {skipped} already done")
    return written
