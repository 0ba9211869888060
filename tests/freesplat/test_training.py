"""The train-splat stage: overfitting one scene, exact resume, the non-finite stop, DDP, the
schedule (stopping at `steps` of a `schedule_steps` one-cycle)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from freesplat.wall import tiny_params, write_scene
from profile_sections import load_sections
from released_weights import lightning_checkpoint, rule_state, small_encoder_keys
from safetensors.torch import load_file

from pipeline.artifacts.released import ImportCheckpointParams
from pipeline.core.errors import InputError
from pipeline.freesplat.checkpoint import checkpoints
from pipeline.stages import train_splat
from pipeline.stages.train_splat import make_optimizer

PAPER = Path(__file__).resolve().parents[2] / "profiles" / "paper.yaml"


def train(tmp: Path, scene: tuple[Path, Path], params, name: str = "run") -> dict:
    views, targets = scene
    return train_splat.run(
        params, views, targets, tmp / name / "model", tmp / name / "ckpt",
        tmp / name / "metrics.json", tmp / name / "live", device="cpu",
    )  # fmt: skip


@pytest.mark.slow
def test_a_tiny_model_overfits_one_scene(tmp_path):
    threads = torch.get_num_threads()
    try:  # one thread: the torch rasterizer runs several times faster than on two here
        metrics = train(tmp_path, write_scene(tmp_path), tiny_params(steps=60, threads=1))
    finally:
        torch.set_num_threads(threads)
    # Measured (1 thread): PSNR 16.1 -> 21.4 dB, cosine -0.03 -> 0.93, loss 1.2 -> 0.2.
    # Means over the first and last tenth of the steps (6 each).
    assert metrics["train_psnr_end"] > metrics["train_psnr_start"] + 3.0, metrics
    assert metrics["train_psnr_end"] > 19.0, metrics
    assert metrics["train_cosine_start"] < 0.3, metrics
    assert metrics["train_cosine_end"] > 0.85, metrics
    assert metrics["train_loss_end"] < 0.3 * metrics["train_loss_start"], metrics
    assert (tmp_path / "run" / "model" / "model.safetensors").is_file()
    assert (tmp_path / "run" / "live" / "plots" / "metrics" / "train" / "loss.tsv").is_file()
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["steps"] == 60


class Interrupt(Exception):
    pass


def test_resume_equals_an_uninterrupted_run(tmp_path, monkeypatch):
    # One thread: multithreaded CPU reductions may differ in the last bit from run to run.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        check_resume(tmp_path, monkeypatch)
    finally:
        torch.set_num_threads(threads)


def check_resume(tmp_path: Path, monkeypatch) -> None:
    scene = write_scene(tmp_path, frames=4)
    params = tiny_params(steps=4, checkpoint_every=2, lr=1e-3, pct_start=0.3)
    train(tmp_path, scene, params, "straight")

    draw = train_splat.sample_batch

    def interrupted(*args, **kwargs):
        if args[4] == 3:  # the step argument: die during step 3, after the checkpoint of 2
            raise Interrupt
        return draw(*args, **kwargs)

    monkeypatch.setattr(train_splat, "sample_batch", interrupted)
    with pytest.raises(Interrupt):
        train(tmp_path, scene, params, "resumed")
    assert [p.name for p in checkpoints(tmp_path / "resumed" / "ckpt")] == ["step-00000002"]
    monkeypatch.setattr(train_splat, "sample_batch", draw)
    metrics = train(tmp_path, scene, params, "resumed")
    assert metrics["resumed_from"] == 2
    straight = load_file(str(tmp_path / "straight" / "model" / "model.safetensors"))
    resumed = load_file(str(tmp_path / "resumed" / "model" / "model.safetensors"))
    assert straight.keys() == resumed.keys()
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)
    curve = Path("live", "plots", "metrics", "train", "loss.tsv")
    straight_curve = (tmp_path / "straight" / curve).read_text()
    assert straight_curve == (tmp_path / "resumed" / curve).read_text()
    assert len(checkpoints(tmp_path / "resumed" / "ckpt")) == 2  # keep_checkpoints


def test_a_non_finite_loss_stops_after_saving(tmp_path, monkeypatch):
    scene = write_scene(tmp_path, frames=4)
    real = train_splat.step_loss

    def poisoned(model, loss_fn, context, targets):
        loss, terms = real(model, loss_fn, context, targets)
        return loss * float("nan"), terms

    monkeypatch.setattr(train_splat, "step_loss", poisoned)
    with pytest.raises(train_splat.NonFiniteLoss, match="non-finite loss at step 0"):
        train(tmp_path, scene, tiny_params(steps=3, pct_start=0.3))
    assert [p.name for p in checkpoints(tmp_path / "run" / "ckpt")] == ["step-00000000"]
    assert not (tmp_path / "run" / "model").exists()


@pytest.mark.slow
def test_two_process_ddp_gives_the_gradients_of_one_process(tmp_path):
    write_scene(tmp_path, frames=4)
    worker = Path(__file__).with_name("ddp_worker.py")
    path = os.pathsep.join(
        filter(None, [str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH")])
    )
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, str(worker), str(tmp_path), "single"], check=True, env=env)
    subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         str(worker), str(tmp_path), "ddp"],
        check=True, env=env, timeout=300,
    )  # fmt: skip
    single = load_file(str(tmp_path / "grads-single.safetensors"))
    for rank in (0, 1):
        ddp = load_file(str(tmp_path / f"grads-ddp-{rank}.safetensors"))
        assert single.keys() == ddp.keys()
        for name in single:
            assert torch.allclose(single[name], ddp[name], rtol=1e-4, atol=1e-7), name


def test_train_splat_adopts_a_released_checkpoint(tmp_path):
    """released set: nothing trains, the released tensors are written under our names (the
    evaluation's BatchNorm statistic updates not kept), metrics say so; a checkpoint whose
    feature slot is not the targets' code width is one line, nothing written."""
    scene = write_scene(tmp_path, frames=4, code_dim=8)
    shapes = ImportCheckpointParams(num_views=2, depth_multiplier=0.06)
    params = tiny_params(context_views=2, eval_targets=1)
    states = {c: rule_state(small_encoder_keys(2, c)) for c in (8, 16)}
    for code_dim, state in states.items():
        torch.save(lightning_checkpoint(state), tmp_path / f"c{code_dim}.ckpt")
    released = (tmp_path / "c8.ckpt", shapes)
    metrics = train_splat.run(params, *scene, tmp_path / "model", tmp_path / "ckpt",
                              tmp_path / "metrics.json", tmp_path / "live", device="cpu",
                              released=released)  # fmt: skip
    assert metrics["steps"] == 0 and metrics["released"] == str(tmp_path / "c8.ckpt")
    assert {"eval_psnr", "eval_cosine"} <= metrics.keys() and not (tmp_path / "ckpt").exists()
    written = load_file(tmp_path / "model" / "model.safetensors")
    assert len(written) == len(states[8]) - 15  # docs/released.md: 15 keys dropped
    for key, value in written.items():
        assert torch.equal(value, states[8][f"encoder.{key}"]), key
    assert (tmp_path / "live" / "plots" / "metrics" / "eval" / "psnr.tsv").is_file()
    with pytest.raises(InputError, match="its codes are 16-d, the targets' 8-d"):
        train_splat.run(params, *scene, tmp_path / "m16", tmp_path / "ckpt16",
                        released=(tmp_path / "c16.ckpt", shapes), device="cpu")  # fmt: skip
    assert not (tmp_path / "m16").exists()


def one_cycle(
    max_lr: float, total_steps: int, pct_start: float
) -> torch.optim.lr_scheduler.OneCycleLR:
    """torch's OneCycleLR as the released `configure_optimizers` makes it (cosine, no momentum
    cycling), with torch's defaults it relies on spelled out: div factors 25 and 1e4, two phases."""
    optimizer = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=max_lr)
    return torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=max_lr, total_steps=total_steps, pct_start=pct_start,
        anneal_strategy="cos", cycle_momentum=False, div_factor=25.0, final_div_factor=1e4,
        three_phase=False,
    )  # fmt: skip


def learning_rates(scheduler: torch.optim.lr_scheduler.LRScheduler, steps: int) -> list[float]:
    """The learning rate of each of the first `steps` steps, then the one after the last."""
    scheduler.optimizer.step()  # no gradients, so nothing moves; torch wants it before a step
    rates = []
    for _ in range(steps):
        rates.append(scheduler.get_last_lr()[0])
        scheduler.step()
    return [*rates, scheduler.get_last_lr()[0]]


def test_the_paper_profile_stops_at_44700_of_the_released_300001_step_schedule():
    params = load_sections(PAPER)["train_splat"]
    assert (params.steps, params.schedule_steps, params.lr) == (44_700, 300_001, 1e-4)
    _, ours = make_optimizer(torch.nn.Linear(2, 2), params)
    released = one_cycle(1e-4, 300_001 + 1, 0.001)  # the released code: trainer.max_steps + 1
    rates = learning_rates(ours, params.steps)
    assert rates == learning_rates(released, params.steps)
    # By hand: the peak is at step 0.001 * 300002 - 1, then a half cosine from 1e-4 down to
    # 1e-4 / 25 / 1e4 at step 300001.
    peak, last, low = 0.001 * 300_002 - 1, 300_001, 1e-4 / 25 / 1e4
    for step in (300, 1_000, 44_699, 44_700):
        pct = (step - peak) / (last - peak)
        assert rates[step] == pytest.approx(low + (1e-4 - low) * (1 + math.cos(math.pi * pct)) / 2)
    assert rates[0] == pytest.approx(1e-4 / 25) and max(rates) == pytest.approx(1e-4)
    assert rates[-1] == pytest.approx(0.9468e-4, abs=1e-8)  # still near the peak when it stops


def test_training_stops_at_steps_of_a_longer_schedule(tmp_path):
    threads = torch.get_num_threads()
    params = tiny_params(steps=3, schedule_steps=40, pct_start=0.1, checkpoint_every=2, threads=1)
    try:
        metrics = train(tmp_path, write_scene(tmp_path, frames=4), params)
    finally:
        torch.set_num_threads(threads)
    assert (metrics["steps"], metrics["schedule_steps"]) == (3, 40)
    ckpt = tmp_path / "run" / "ckpt"
    assert [p.name for p in checkpoints(ckpt)] == ["step-00000002", "step-00000003"]
    scheduler = json.loads((ckpt / "step-00000003" / "state.json").read_text())["scheduler"]
    assert (scheduler["total_steps"], scheduler["last_epoch"]) == (41, 3)
    lr = tmp_path / "run" / "live" / "plots" / "metrics" / "train" / "lr.tsv"
    logged = [float(row.split("\t")[-1]) for row in lr.read_text().splitlines()[1:]]
    # train/lr is logged after each step's scheduler step: the rate of the next step
    assert logged == pytest.approx(learning_rates(one_cycle(params.lr, 41, 0.1), 3)[1:])


def test_the_fingerprint_has_schedule_steps_only_when_it_is_set(monkeypatch):
    seen: list[dict] = []
    monkeypatch.setattr(train_splat, "fingerprint", lambda values, *_: seen.append(values))
    for schedule_steps in (None, 300):
        train_splat.run_fingerprint(tiny_params(schedule_steps=schedule_steps), [])
    unset, set_ = seen
    assert "schedule_steps" not in unset and set_.pop("schedule_steps") == 300
    assert set_ == unset
