"""The `train-splat` stage: the feed-forward FreeSplat model with a language head.

Each step draws one scene, its context views (uniform over the sequence from a random start,
wrapping round) and target views (random, with replacement) from the scene's whole frame
pool (`view_sampler: released`, as the released code) or from its context views only
(`fixed`), builds the Gaussians from the context, renders the targets and takes an Adam step
on MSE + LPIPS + code MSE + (1 - cosine), with a one-cycle cosine schedule (Adam's beta1
fixed at 0.9 unless `cycle_momentum`) over `schedule_steps` (null: `steps`), stopping after
`steps`, and gradient clipping. The draw is a function of
(seed, step, rank), so a run resumed from a checkpoint repeats an uninterrupted one exactly.

Writes `<out>/model.safetensors` + `config.json`; checkpoints (model, Adam state, schedule)
every `checkpoint_every` steps under `<checkpoints>/`, the last `keep_checkpoints` kept;
metrics (training loss, PSNR and cosine at start and end, held-in evaluation with depth
abs-rel where the views have depth) as JSON; per-step curves through dvclive. Under torchrun
(WORLD_SIZE > 1) it trains with DDP, each rank drawing its own scene; rank 0 writes. With
`released` (the `released.splattalk_ckpt` params) it trains nothing: the released checkpoint
is converted (as `import-checkpoint` does), scored as at the end of training and written.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel

import splatcore
from pipeline import freesplat
from pipeline.artifacts.released import ImportCheckpointParams
from pipeline.artifacts.scene_lists import read_scene_list
from pipeline.artifacts.trained_scenes import write_trained_scenes
from pipeline.artifacts.user_data import keep_present
from pipeline.core import integrity
from pipeline.core.atomic import atomic_path
from pipeline.core.distributed import DEFAULT_TIMEOUT_S, mean_over_ranks, process_group
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import file_sha256, fingerprint, identity
from pipeline.core.ownership import distinct_outputs, json_with
from pipeline.core.params import check, fingerprint_values, from_mapping, param, seed_param
from pipeline.core.progress import StageTimer, console, track
from pipeline.core.torch_setup import seed_everything, set_torch_threads
from pipeline.freesplat.checkpoint import latest_state, load_checkpoint, save_checkpoint
from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.data import (
    CODE_BOXES,
    VIEW_SAMPLERS,
    Frames,
    SceneStore,
    context_indices,
    open_scenes,
    prefetched,
    read_batch,
    sample_batch,
)
from pipeline.freesplat.losses import BACKBONE_WEIGHTS, LossWeights, SplatLoss, abs_rel
from pipeline.freesplat.model import MODEL_FOLDER, SplatModel, build_model, save_model
from pipeline.freesplat.released_checkpoint import load_released_splat
from pipeline.freesplat.render import render

TRAIN_METRICS = json_with("3D training metrics", "world_size", "lpips_backbone")


class NonFiniteLoss(RuntimeError):
    """Training produced a NaN or infinite loss; the state before that step was saved."""


@dataclasses.dataclass
class TrainSplatParams:
    """`train_splat` section of params.yaml; the defaults are the paper's, but for the length:
    the released config's whole schedule (the paper profiles stop at 44,700 steps of it)."""

    steps: int = param(300_001, ge=1)  # where training stops (released max_steps)
    # The one-cycle schedule's length; null = `steps`. Paper: 300001, stopped at `steps` 44700
    # (the released checkpoint is step 44,700 of the released 300,001-step schedule).
    schedule_steps: int | None = param(None, ge=1, quiet_default=True)
    context_views: int = param(100, ge=1)
    target_views: int = param(100, ge=1)
    # draw from the pool (as released) | context
    view_sampler: str = param("released", choices=VIEW_SAMPLERS, released="released")
    lr: float = param(1e-4, gt=0)
    pct_start: float = param(0.001, gt=0, le=1)  # one-cycle warm-up fraction
    cycle_momentum: bool = param(False, released=False)  # OneCycleLR cycles Adam's beta1
    grad_clip: float = param(0.01, gt=0)  # max gradient norm, as released
    lpips_net: str = param("vgg", choices=tuple(BACKBONE_WEIGHTS))  # real weights if in TORCH_HOME
    loss: LossWeights = dataclasses.field(default_factory=LossWeights)
    model: FreeSplatConfig = dataclasses.field(default_factory=FreeSplatConfig)
    checkpoint_every: int = param(100, ge=1)
    keep_checkpoints: int = param(3, ge=1)
    eval_targets: int = param(4, ge=0)  # rendered views per scene in the final evaluation
    threads: int = param(0, ge=0)  # torch intra-op threads, 0 = torch's default; demo: 1
    seed: int = seed_param()
    # The scenes to train on: a ScanNet split file (.txt) or a ScanQA question file (.json);
    # null = every views store that has targets. The DAG needs it set (it is a dependency).
    scene_list: str | None = None
    # the code targets: over the RGB's field of view (crop) | the full 27 x 27 grid stretched
    # over the crop, so targets and renders disagree at the sides (full, as released)
    code_targets: str = param("crop", choices=CODE_BOXES, released="full", quiet_default=True)

    def __post_init__(self) -> None:
        """Nested sections given as mappings in Python (params files are built by
        `from_mapping`, which checks them)."""
        for name, kind in (("loss", LossWeights), ("model", FreeSplatConfig)):
            if isinstance(getattr(self, name), dict):
                values = getattr(self, name)
                setattr(self, name, from_mapping(kind, values, "train_splat params", f"{name}."))

    @property
    def schedule_length(self) -> int:
        """Steps of the one-cycle schedule: `schedule_steps`, or `steps` when that is null."""
        return self.steps if self.schedule_steps is None else self.schedule_steps

    def relations(self) -> list[tuple[bool, str]]:
        length = "steps" if self.schedule_steps is None else "schedule_steps"
        warmup = self.pct_start * (self.schedule_length + 1)
        return [
            (warmup > 1, f"pct_start * ({length} + 1) must exceed 1, not {warmup:g}"),
            (self.schedule_length >= self.steps,
             f"schedule_steps must be >= steps ({self.steps}), not {self.schedule_steps}"),
        ]  # fmt: skip


def code_identity() -> list[tuple[str, str]]:
    """The model's and the rasterizer's source files with their contents' SHA-256: a checkpoint
    of other code is not resumed (it could also be one of a finished run, so nothing trains)."""
    roots = [Path(__file__), Path(freesplat.__file__).parent, Path(splatcore.__file__).parent]
    files = sorted(f for root in roots for f in ([root] if root.is_file() else root.glob("*.py")))
    return [(f.name, file_sha256(f)) for f in files]


def training_scenes(
    params: TrainSplatParams, views_dir: Path, targets_dir: Path, skip_missing: bool
) -> list[SceneStore]:
    """The scenes of `params.scene_list` (all with a views store when it is null), opened,
    with one line saying how many and a hash of their ids."""
    only, listing = None, None
    if params.scene_list is not None:
        listing = Path(params.scene_list)
        only = read_scene_list(listing)
        if skip_missing:
            only = keep_present(only, views_dir, listing, "train-splat")
    scenes = [dataclasses.replace(s, code_box=params.code_targets)
              for s in open_scenes(views_dir, targets_dir, only, where=listing)]  # fmt: skip
    console.print(f"train-splat: training on {len(scenes)} scene(s) of "
                  f"{listing or views_dir} (ids sha256 {scene_ids_sha256(scenes)[:12]})",
                  highlight=False)  # fmt: skip
    return scenes


def scene_ids_sha256(scenes: list[SceneStore]) -> str:
    """SHA-256 of the sorted scene ids, one a line: which scenes a model was trained on."""
    ids = "".join(f"{scene_id}\n" for scene_id in sorted(s.scene_id for s in scenes))
    return hashlib.sha256(ids.encode()).hexdigest()


def check_intact(scenes: list[SceneStore]) -> None:
    """A one-line error naming the first views or targets store whose chunk bytes fail their
    checksums: the stamps a checkpoint's fingerprint records say what the stores were made
    from, not that their bytes are still those, so a resume (which may read none of them
    again) verifies them first."""
    for path in (p for s in scenes for p in (s.views_path, s.targets_path)):
        problem = integrity.zarr_problem(path, verify=True)
        if problem is not None:
            raise InputError(path, f"damaged: {problem}; rerun the stage that wrote it")


def run_fingerprint(params: TrainSplatParams, scenes: list[SceneStore]) -> str:
    """What a checkpoint must match to be resumed: params that change training, the data (each
    store's stamp, or its content hash when unstamped) and the code. `schedule_steps` counts
    only when set, so a null one keeps the fingerprints (and checkpoints) made before it."""
    values = fingerprint_values(params)
    for name in ("checkpoint_every", "keep_checkpoints", "eval_targets", "threads"):
        values.pop(name)
    data = [(s.scene_id, s.n_frames, s.code_dim, s.context.tolist(), identity(s.views_path),
             identity(s.targets_path)) for s in scenes]  # fmt: skip
    return fingerprint(values, data, code_identity())


def step_loss(
    model: torch.nn.Module, loss_fn: SplatLoss, context: Frames, targets: Frames
) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one step: Gaussians from the context views, rendered at the targets."""
    gaussians, depth = model(context.rgb, context.K, context.c2w)
    out = render(gaussians, targets.c2w, targets.K, tuple(context.rgb.shape[-2:]))
    depths = None  # the depth term: the context views' predicted and the targets' rendered depth
    if context.depth is not None and targets.depth is not None:
        depths = torch.cat([depth, out.depth]), torch.cat([context.depth, targets.depth])
    return loss_fn(out.rgb, targets.rgb.permute(0, 2, 3, 1), out.codes, targets.codes,
                   *(depths or ()))


@torch.no_grad()
def evaluate(
    model: SplatModel,
    loss_fn: SplatLoss,
    scenes: list[SceneStore],
    params: TrainSplatParams,
    device: torch.device | str = "cpu",
) -> dict[str, float]:
    """Per scene: `context_views` of the store's context rows (uniform from the first),
    `eval_targets` rendered views uniform over all its frames from the middle one, and depth
    abs-rel of the context views against the stored depth (where there is some); means over
    scenes."""
    model.eval()
    sums: dict[str, list[float]] = {"psnr": [], "cosine": [], "abs_rel": []}
    for scene in scenes:
        frames = scene.n_frames
        rows = scene.context[context_indices(len(scene.context), params.context_views, 0)]
        ctx = scene.frames(rows, device, codes=False, depth=True)
        gaussians, depth = model(ctx.rgb, ctx.K, ctx.c2w)
        if ctx.depth is not None:
            sums["abs_rel"].append(abs_rel(depth, ctx.depth))
        if params.eval_targets:
            tgt = scene.frames(context_indices(frames, params.eval_targets, frames // 2), device)
            out = render(gaussians, tgt.c2w, tgt.K, scene.size)
            _, terms = loss_fn(out.rgb, tgt.rgb.permute(0, 2, 3, 1), out.codes, tgt.codes)
            sums["psnr"].append(terms["psnr"])
            sums["cosine"].append(terms["cosine"])
    model.train()
    return {k: round(float(np.mean(v)), 4) for k, v in sums.items() if v}


def _live(live_dir: Path | None, start: int):
    """dvclive logger into `live_dir`: fresh at step 0, else resumed at `start` (later rows cut)."""
    if live_dir is None:
        return contextlib.nullcontext()
    from dvclive import Live

    if start:
        for tsv in (Path(live_dir) / "plots" / "metrics").rglob("*.tsv"):
            lines = tsv.read_text().splitlines()
            col = lines[0].split("\t").index("step")
            kept = [lines[0]] + [r for r in lines[1:] if int(r.split("\t")[col]) < start]
            tsv.write_text("\n".join(kept) + "\n")
    live = Live(str(live_dir), save_dvc_exp=False, dvcyaml=None, report=None, resume=start > 0)
    live.step = start
    return live


def _summary(history: list[dict[str, float]]) -> dict[str, float]:
    """Means of the first and last tenth of the logged steps: start -> end of training."""
    n = max(1, len(history) // 10)
    out = {}
    for key in ("loss", "psnr", "cosine"):
        out[f"train_{key}_start"] = round(float(np.mean([h[key] for h in history[:n]])), 4)
        out[f"train_{key}_end"] = round(float(np.mean([h[key] for h in history[-n:]])), 4)
    return out


def make_optimizer(
    model: torch.nn.Module, params: TrainSplatParams
) -> tuple[torch.optim.Adam, torch.optim.lr_scheduler.OneCycleLR]:
    """Adam at `lr` with a one-cycle cosine schedule over schedule_length + 1 (as released:
    max_steps + 1) with torch's div factors (25, 1e4, as released); Adam's beta1 cycles only
    with `cycle_momentum` (torch's default, which the released code turns off)."""
    optimizer = torch.optim.Adam(model.parameters(), lr=params.lr)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, params.lr, total_steps=params.schedule_length + 1, pct_start=params.pct_start,
        anneal_strategy="cos", cycle_momentum=params.cycle_momentum,
    )  # fmt: skip
    return optimizer, scheduler


def adopt_released(
    path: Path,
    shapes: ImportCheckpointParams,
    scenes: list[SceneStore],
    params: TrainSplatParams,
    out: Path,
    metrics_path: Path | None,
    live_dir: Path | None,
    device: str,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> dict[str, Any]:
    """The released 3D model at `path` in place of a trained one: scored as the end of training
    scores (one dvclive step), written as train-splat writes; `steps`, `schedule_steps` and
    `model` unused."""
    model = load_released_splat(path, **dataclasses.asdict(shapes))
    code_dim = scenes[0].code_dim
    if model.cfg.code_dim != code_dim:
        raise InputError(path, f"its codes are {model.cfg.code_dim}-d, the targets' {code_dim}-d "
                               "(released.autoencoder_pth must be its autoencoder)")  # fmt: skip
    state = copy.deepcopy(model.state_dict())  # the released backbone's BatchNorm updates its stats
    with process_group(device, timeout_s) as (rank, world, target):
        loss_fn = SplatLoss(params.loss, params.lpips_net, model.cfg.mode).to(target)
        final = evaluate(model.to(target), loss_fn, scenes, params, target)
        metrics: dict[str, Any] = {
            "steps": 0,
            "released": str(path),
            **{f"eval_{k}": v for k, v in final.items()},
            "lpips_backbone": "real" if loss_fn.lpips_real else "random (pnet_rand)",
            "world_size": world,
        }
        if rank == 0:
            with _live(live_dir, 0) as live:
                if live is not None:
                    for name, value in final.items():
                        live.log_metric(f"eval/{name}", value)
                    live.next_step()
            model.load_state_dict(state)
            with atomic_path(out, MODEL_FOLDER) as tmp:
                save_model(model.eval(), tmp)
            if metrics_path is not None:
                with atomic_path(Path(metrics_path), TRAIN_METRICS) as tmp:
                    tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    console.print(f"train-splat: adopted {path} (eval PSNR {final.get('psnr')}, cosine "
                  f"{final.get('cosine')}), nothing trained", highlight=False)  # fmt: skip
    return metrics


def run(
    params: TrainSplatParams,
    views_dir: Path,
    targets_dir: Path,
    out: Path,
    checkpoints_dir: Path,
    metrics_path: Path | None = None,
    live_dir: Path | None = None,
    device: str = "auto",
    released: tuple[Path, ImportCheckpointParams] | None = None,
    skip_missing: bool = False,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> dict[str, Any]:
    """Train on the scenes of `params.scene_list` (every scene under `views_dir`, when null;
    with `skip_missing`, listed scenes without a views store are left out and counted), or
    adopt `released` (the checkpoint and its import params; `adopt_released`); returns the
    metrics. The model folder records the scenes trained on (`train_scenes.txt`). Under
    torchrun the ranks' collectives time out after `timeout_s`."""
    check(params, "train_splat params")
    distinct_outputs(out, checkpoints_dir, metrics_path, live_dir)
    MODEL_FOLDER.check(Path(out))  # before training: a path that is not ours fails at once
    if metrics_path is not None:
        TRAIN_METRICS.check(Path(metrics_path))
    set_torch_threads(params.threads)
    scenes = training_scenes(params, Path(views_dir), Path(targets_dir), skip_missing)
    if params.loss.depth > 0:
        for s in scenes:
            if s.depth is None:
                raise InputError(s.views_path, "train_splat.loss.depth > 0 needs the views' "
                                 "depth, and this store has none")
    code_dims = {s.code_dim for s in scenes}
    if len(code_dims) != 1:
        raise InputError(targets_dir, f"targets disagree on the code size: {sorted(code_dims)}")
    if released is not None:
        return adopt_released(*released, scenes, params, Path(out), metrics_path, live_dir,
                              device, timeout_s)  # fmt: skip
    cfg = dataclasses.replace(params.model, code_dim=code_dims.pop())
    run_id = run_fingerprint(params, scenes)
    checkpoints_dir = Path(checkpoints_dir)
    timer = StageTimer("train-splat", "steps")
    with process_group(device, timeout_s) as (rank, world, target):
        seed_everything(params.seed)
        loss_fn = SplatLoss(params.loss, params.lpips_net, cfg.mode).to(target)
        model = build_model(cfg).to(target)
        # The released decoder builds heads its forward never runs (kept for strict loading)
        unused = cfg.mode == "released"
        trained = (
            DistributedDataParallel(model, find_unused_parameters=unused) if world > 1 else model
        )
        optimizer, scheduler = make_optimizer(model, params)
        found = latest_state(checkpoints_dir, run_id)
        if found:
            check_intact(scenes)
        start = load_checkpoint(*found, model, optimizer, scheduler) if found else 0
        if start:
            console.print(f"train-splat: resuming after step {start} from {found[0]}")
        depth_only = dataclasses.replace(params, eval_targets=0)
        abs_rel_start = evaluate(model, loss_fn, scenes, depth_only, target)
        history: list[dict[str, float]] = []
        pools = [(s.n_frames, s.context) for s in scenes]

        def save(done: int) -> Path:
            return save_checkpoint(checkpoints_dir, done, model, optimizer, scheduler, run_id,
                                   params.keep_checkpoints)  # fmt: skip

        def draw(step: int) -> tuple[Frames, Frames]:
            batch = sample_batch(pools, params.context_views, params.target_views, params.seed,
                                 step, rank, params.view_sampler)  # fmt: skip
            return read_batch(scenes, batch, depth=params.loss.depth > 0)

        steps = range(start, params.steps)
        with _live(live_dir if rank == 0 else None, start) as live:
            for step, views in track(prefetched(draw, steps), "training the splat model",
                                     len(steps)):  # fmt: skip
                context, targets = (v.to(target) for v in views)
                loss, terms = step_loss(trained, loss_fn, context, targets)
                terms = mean_over_ranks({"loss": float(loss.detach()), **terms}, target)
                if not np.isfinite(terms["loss"]):
                    where = save(step) if rank == 0 else checkpoints_dir
                    raise NonFiniteLoss(
                        f"train-splat: non-finite loss at step {step} ({terms}); training "
                        f"stopped, the state before this step is saved in {where}"
                    )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), params.grad_clip)
                optimizer.step()
                scheduler.step()
                history.append(terms)
                if live is not None:
                    for name, value in terms.items():
                        live.log_metric(f"train/{name}", value)
                    live.log_metric("train/lr", scheduler.get_last_lr()[0])
                    live.next_step()
                if rank == 0 and ((step + 1) % params.checkpoint_every == 0 or
                                  step + 1 == params.steps):  # fmt: skip
                    save(step + 1)
        final = evaluate(model, loss_fn, scenes, params, target)
        metrics: dict[str, Any] = {
            "steps": params.steps,
            **({"schedule_steps": params.schedule_steps} if params.schedule_steps else {}),
            "resumed_from": start,
            **(_summary(history) if history else {}),
            **{f"eval_{k}": v for k, v in final.items()},
            **({"eval_abs_rel_start": abs_rel_start["abs_rel"]} if abs_rel_start else {}),
            "lpips_backbone": "real" if loss_fn.lpips_real else "random (pnet_rand)",
            "world_size": world,
            "train_scenes": len(scenes),
            "train_scenes_sha256": scene_ids_sha256(scenes),
        }
        if rank == 0:
            with atomic_path(Path(out), MODEL_FOLDER) as tmp:
                save_model(model, tmp)
                write_trained_scenes(tmp, [s.scene_id for s in scenes])
            if metrics_path is not None:
                with atomic_path(Path(metrics_path), TRAIN_METRICS) as tmp:
                    tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    timer.summary(len(history), f"eval PSNR {final.get('psnr')}, cosine {final.get('cosine')}, "
                                f"depth abs-rel {final.get('abs_rel')}")  # fmt: skip
    return metrics
