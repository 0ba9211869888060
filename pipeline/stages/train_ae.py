"""The `train-ae` stage: one autoencoder over the tokens of every training scene.

AdamW, MSE + (1 - cosine) with the cosine per token (`loss: ours`) or, as the released code,
per channel down the batch (`released`), the best epoch by held-out loss kept, as the paper's
released code (docs/autoencoder.md). Held-out scenes are chosen by seed from the training
list; with a single scene, held-out frames of it stand in (metrics.json says so).
Writes `model.safetensors` + `config.json` and `metrics.json` (held-out cosine and
relative MSE, a `dvc metrics` file); the loss curve goes through dvclive. Under
`torchrun` (WORLD_SIZE > 1) it trains with DDP, each rank reading its own share of the
frames; only rank 0 writes. With `released` (the `released.autoencoder_pth` params) it
trains nothing: the released `best_ckpt.pth` is converted (as `import-checkpoint` does),
scored on the same held-out tokens and written in the same files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import zlib
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel

from pipeline.artifacts.splits import read_split
from pipeline.artifacts.tokens import TokenStore, open_token_stores, scene_id, token_source
from pipeline.artifacts.user_data import keep_present
from pipeline.autoencoder.batches import TokenLoader, count_tokens
from pipeline.autoencoder.model import (
    CONFIG,
    CONFIG_FILE,
    LOSSES,
    WEIGHTS,
    Autoencoder,
    AutoencoderConfig,
    save_autoencoder,
)
from pipeline.autoencoder.released import load_released_autoencoder
from pipeline.core.atomic import atomic_path
from pipeline.core.distributed import DEFAULT_TIMEOUT_S, process_group, sum_over_ranks
from pipeline.core.errors import InputError
from pipeline.core.ownership import SAFETENSORS, distinct_outputs, json_with
from pipeline.core.params import check, param, seed_param
from pipeline.core.progress import StageTimer, console, track
from pipeline.core.torch_setup import seed_everything, set_torch_threads

AE_METRICS = json_with("autoencoder metrics", "heldout_by")


def check_ae_outputs(out: Path) -> None:
    """A one-line error unless `out` may take train-ae's files: a folder (new or not) whose
    weights, config and metrics files, where present, are train-ae's."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "is a file, not a folder for the autoencoder; it is left as it is")
    for name, kind in ((WEIGHTS, SAFETENSORS), (CONFIG, CONFIG_FILE), (METRICS, AE_METRICS)):
        kind.check(out / name)

METRICS = "metrics.json"


@dataclasses.dataclass
class TrainAEParams:
    """`train_ae` section of params.yaml; the defaults are the paper's, but for `loss` (the
    paper profiles: released)."""

    encoder_dims: list[int] = param(factory=lambda: [2048, 1024, 512, 256], ge=1, min_len=1)
    decoder_dims: list[int] = param(factory=lambda: [512, 1024, 2048], ge=1)
    lr: float = param(1e-4, gt=0)
    weight_decay: float = param(0.01, ge=0)  # torch's AdamW default, kept by the released code
    # ours: cosine per token | released: per channel down the batch, as the released train.py
    loss: str = param("ours", choices=tuple(LOSSES), released="released")
    batch_size: int = param(256, ge=2)  # per rank; BatchNorm needs two
    epochs: int = param(100, ge=1)
    frames_per_scene: int = param(20, ge=0)  # random frames per scene (released: 20); 0 = all
    heldout_fraction: float = param(0.1, gt=0, lt=1)  # of the training scenes (released: 90/10)
    buffer_frames: int = param(8, ge=1)  # frames whose tokens are shuffled together
    eval_batch_size: int = param(4096, ge=1)
    read_workers: int = param(2, ge=1)  # zarr reader threads
    threads: int = param(0, ge=0)  # torch intra-op threads, 0 = torch's default
    seed: int = seed_param()


@dataclasses.dataclass
class Split:
    """(store index, frame index) pairs for training and for held-out evaluation."""

    train: np.ndarray  # int64 [n, 2]
    heldout: np.ndarray  # int64 [m, 2]
    heldout_by: str  # "scenes", or "frames" when there is a single training scene
    heldout_scenes: list[str]


def _frame_order(store: TokenStore, seed: int) -> np.ndarray:
    """A seeded permutation of a scene's frames, independent of which other scenes exist."""
    rng = np.random.default_rng([seed, zlib.crc32(scene_id(store).encode())])
    return rng.permutation(store.tokens.shape[0])


def _pairs(index: int, frames: np.ndarray, limit: int) -> np.ndarray:
    """(index, frame) rows for the first `limit` of `frames` (all when `limit` is 0), sorted."""
    chosen = np.sort(frames[:limit] if limit else frames)
    return np.stack([np.full_like(chosen, index), chosen], axis=1)


def split_tokens(stores: list[TokenStore], params: TrainAEParams) -> Split:
    """Hold out scenes by seed (at least one, at least one left to train); one scene: frames."""
    limit = params.frames_per_scene
    if len(stores) == 1:
        order = _frame_order(stores[0], params.seed)
        if len(order) < 2:
            raise InputError(stores[0].path, "a single training scene needs at least 2 frames")
        n_held = min(len(order) - 1, max(1, round(params.heldout_fraction * len(order))))
        return Split(
            train=_pairs(0, order[n_held:], limit),
            heldout=_pairs(0, order[:n_held], limit),
            heldout_by="frames",
            heldout_scenes=[scene_id(stores[0])],
        )
    n_held = min(len(stores) - 1, max(1, round(params.heldout_fraction * len(stores))))
    held = set(np.random.default_rng(params.seed).permutation(len(stores))[:n_held].tolist())
    parts: dict[bool, list[np.ndarray]] = {True: [], False: []}
    for i, store in enumerate(stores):
        parts[i in held].append(_pairs(i, _frame_order(store, params.seed), limit))
    return Split(
        train=np.concatenate(parts[False]),
        heldout=np.concatenate(parts[True]),
        heldout_by="scenes",
        heldout_scenes=[scene_id(stores[i]) for i in sorted(held)],
    )


def train_epoch(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    loader: TokenLoader,
    epoch: int,
    device: torch.device,
    loss_name: str = "ours",
) -> float:
    """One pass over this rank's training frames with loss `loss_name` (`LOSSES`); the
    token-weighted mean of the batch losses over all ranks."""
    model.train()
    loss_sum, count = torch.zeros((), dtype=torch.float64, device=device), 0
    for batch in loader.batches(epoch):
        if len(batch) < 2:  # BatchNorm cannot train on a single token
            continue
        tokens = batch.to(device, non_blocking=True).float()
        _, recon = model(tokens)
        loss = LOSSES[loss_name](recon, tokens)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        loss_sum += loss.detach().double() * len(tokens)  # no .item(): no sync per step
        count += len(tokens)
    totals = sum_over_ranks(
        torch.stack([loss_sum, torch.tensor(count, dtype=torch.float64, device=device)])
    )
    return float(totals[0] / totals[1])


@torch.no_grad()
def evaluate(
    model: Autoencoder, loader: TokenLoader, device: torch.device, loss_name: str = "ours"
) -> dict[str, float]:
    """Held-out loss, mean per-token cosine, and relative MSE = sum |x' - x|^2 / sum |x|^2.
    The loss is `loss_name`'s: `ours` the mean over tokens of the per-token loss, `released`
    the mean over batches of each batch's loss, as the released code scores its test set."""
    model.eval()
    per_token = loss_name == "ours"
    sums = torch.zeros(6, dtype=torch.float64, device=device)  # loss, cos, sq err, sq, n, batches
    for batch in loader.batches():
        tokens = batch.to(device, non_blocking=True).float()
        recon = model.decode(model.encode(tokens))
        cosine = torch.nn.functional.cosine_similarity(recon, tokens, dim=-1)
        sq_err = (recon - tokens).square()
        if per_token:
            loss = (sq_err.mean(dim=-1) + 1.0 - cosine).sum()  # its mean is the training loss
        else:
            loss = LOSSES[loss_name](recon, tokens)
        sums += torch.stack(
            [
                loss,
                cosine.sum(),
                sq_err.sum(),
                tokens.square().sum(),
                tokens.new_tensor(len(tokens)),
                tokens.new_tensor(1),
            ]
        ).double()
    loss_sum, cosine_sum, sq_err_sum, sq_sum, n, batches = sum_over_ranks(sums).tolist()
    return {
        "loss": loss_sum / (n if per_token else batches),
        "cosine": cosine_sum / n,
        "relative_mse": sq_err_sum / max(sq_sum, 1e-30),
    }


def _live(live_dir: Path | None):
    """A dvclive logger writing into `live_dir` (no dvc.yaml of its own, no experiment)."""
    if live_dir is None:
        return contextlib.nullcontext()
    from dvclive import Live

    return Live(str(live_dir), save_dvc_exp=False, dvcyaml=None, report=None)


def adopt_released(
    path: Path,
    stores: list[TokenStore],
    split: Split,
    params: TrainAEParams,
    out: Path,
    live_dir: Path | None,
    device: str,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> dict[str, object]:
    """The released autoencoder at `path` in place of a trained one: scored on the held-out
    tokens as training scores its best epoch; metrics (one dvclive step) and model written
    like a trained one's."""
    model = load_released_autoencoder(path)
    if model.config.in_dim != stores[0].dim:
        raise InputError(path, f"takes {model.config.in_dim}-d tokens, the token stores hold "
                               f"{stores[0].dim}-d ones (set extract_tokens.model)")  # fmt: skip
    with process_group(device, timeout_s) as (rank, world, target):
        loader = TokenLoader(
            stores, split.heldout, params.eval_batch_size, shuffle=False, equal_shards=False,
            seed=params.seed, rank=rank, world_size=world, buffer_frames=params.buffer_frames,
            workers=params.read_workers,
        )  # fmt: skip
        scores = evaluate(model.to(target), loader, target, params.loss)
        metrics = {
            "heldout_cosine": round(scores["cosine"], 6),
            "heldout_relative_mse": round(scores["relative_mse"], 6),
            "heldout_loss": round(scores["loss"], 6),
            "epochs": 0,
            "released": str(path),
            "heldout_by": split.heldout_by,
            "heldout_scenes": split.heldout_scenes,
            "heldout_tokens": count_tokens(stores, split.heldout),
        }
        if rank == 0:
            with _live(live_dir) as live:
                if live is not None:
                    for name, value in scores.items():
                        live.log_metric(f"heldout/{name}", value)
                    live.next_step()
            save_autoencoder(model, out)
            with atomic_path(out / METRICS, AE_METRICS) as tmp:
                tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    console.print(f"train-ae: adopted {path} (held-out cosine {scores['cosine']:.4f}), "
                  "nothing trained", highlight=False)  # fmt: skip
    return metrics


def run(
    params: TrainAEParams,
    tokens_dir: Path,
    out: Path,
    split_file: Path | None = None,
    live_dir: Path | None = None,
    device: str = "auto",
    skip_missing: bool = False,
    released: Path | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> dict[str, object]:
    """Train on the stores under `tokens_dir` (only those in `split_file`, when given; with
    `skip_missing`, the listed scenes without a store are left out and counted); with
    `released`, adopt that checkpoint instead (`adopt_released`). Under torchrun the ranks'
    collectives time out after `timeout_s`.

    Writes `<out>/model.safetensors`, `<out>/config.json` and `<out>/metrics.json`; returns
    the metrics.
    """
    check(params, "train_ae params")
    distinct_outputs(out, live_dir)
    check_ae_outputs(Path(out))  # before training: a path that is not ours fails at once
    set_torch_threads(params.threads)
    timer = StageTimer("train-ae", "tokens")
    scene_ids = read_split(split_file) if split_file is not None else None
    if scene_ids is not None and skip_missing:
        scene_ids = keep_present(scene_ids, Path(tokens_dir), split_file, "train-ae")
    stores = open_token_stores(Path(tokens_dir), scene_ids, where=split_file)
    split = split_tokens(stores, params)
    if released is not None:
        return adopt_released(Path(released), stores, split, params, Path(out), live_dir, device,
                              timeout_s)  # fmt: skip
    config = AutoencoderConfig(
        in_dim=stores[0].dim,
        encoder_dims=tuple(params.encoder_dims),
        decoder_dims=tuple(params.decoder_dims),
    )
    with process_group(device, timeout_s) as (rank, world, target):
        if len(split.train) < world:
            raise InputError(tokens_dir, f"{len(split.train)} training frames for {world} ranks")
        seed_everything(params.seed)
        model = Autoencoder(config, token_source(stores[0])).to(target)
        trained = DistributedDataParallel(model) if world > 1 else model
        optimizer = torch.optim.AdamW(
            model.parameters(), lr=params.lr, weight_decay=params.weight_decay, foreach=True
        )
        loader_args = dict(
            seed=params.seed, rank=rank, world_size=world,
            buffer_frames=params.buffer_frames, workers=params.read_workers,
        )  # fmt: skip
        train_loader = TokenLoader(
            stores, split.train, params.batch_size, shuffle=True, equal_shards=True, **loader_args
        )
        heldout_loader = TokenLoader(
            stores, split.heldout, params.eval_batch_size, shuffle=False, equal_shards=False,
            **loader_args,
        )  # fmt: skip
        best: tuple[dict[str, float], int, dict[str, torch.Tensor]] | None = None
        with _live(live_dir if rank == 0 else None) as live:
            for epoch in track(range(params.epochs), "training the autoencoder"):
                train_loss = train_epoch(trained, optimizer, train_loader, epoch, target,
                                         params.loss)  # fmt: skip
                scores = evaluate(model, heldout_loader, target, params.loss)
                if best is None or scores["loss"] < best[0]["loss"]:
                    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                    best = (scores, epoch, state)
                if live is not None:
                    live.log_metric("train/loss", train_loss)
                    for name, value in scores.items():
                        live.log_metric(f"heldout/{name}", value)
                    live.next_step()
        assert best is not None  # epochs >= 1
        scores, best_epoch, state = best
        metrics = {
            "heldout_cosine": round(scores["cosine"], 6),
            "heldout_relative_mse": round(scores["relative_mse"], 6),
            "heldout_loss": round(scores["loss"], 6),
            "best_epoch": best_epoch,
            "epochs": params.epochs,
            "heldout_by": split.heldout_by,
            "heldout_scenes": split.heldout_scenes,
            "train_scenes": sorted({scene_id(stores[int(i)]) for i in split.train[:, 0]}),
            "train_tokens_per_epoch": train_loader.tokens_per_epoch() * world,
            "heldout_tokens": count_tokens(stores, split.heldout),
        }
        if rank == 0:
            model.load_state_dict(state)
            save_autoencoder(model, Path(out))
            with atomic_path(Path(out) / METRICS, AE_METRICS) as tmp:
                tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    seen = params.epochs * metrics["train_tokens_per_epoch"]
    timer.summary(
        seen,
        f"held-out ({split.heldout_by}) cosine {scores['cosine']:.4f}, relative MSE "
        f"{scores['relative_mse']:.4f} at epoch {best_epoch}",
    )
    if split.heldout_by == "frames":
        console.print("train-ae: one training scene, so held-out frames stand in for scenes")
    return metrics
