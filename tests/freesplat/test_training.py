"""The train-splat stage: overfitting one scene, exact resume, the non-finite stop, DDP."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from freesplat.wall import tiny_params, write_scene
from safetensors.torch import load_file

from pipeline.freesplat.checkpoint import checkpoints
from pipeline.stages import train_splat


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
