"""The `train-ae` stage on synthetic low-rank token stores (encode-targets, which runs the VLM
itself: tests/vlm/test_encode_targets.py)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from released_weights import autoencoder_keys, rule_state
from safetensors.torch import load_file
from scipy.special import erf

from pipeline.artifacts.tokens import create_tokens, open_token_stores
from pipeline.autoencoder.model import load_autoencoder
from pipeline.core.errors import InputError
from pipeline.stages.train_ae import TrainAEParams
from pipeline.stages.train_ae import run as train_ae

D, RANK, FRAMES = 64, 8, 4
ATTRS = {"model": "synthetic", "revision": None, "vision_feature_layer": -1, "grid": [27, 27]}
# 3 training scenes x 4 frames x 729 tokens = 34 steps of 256 per epoch
PARAMS = TrainAEParams(
    encoder_dims=[256, 128, 64, 32],
    decoder_dims=[64, 128, 256],
    lr=3e-3,
    epochs=6,
    frames_per_scene=0,
    heldout_fraction=0.25,
    seed=0,
)


def low_rank_stores(root: Path, scenes: int, frames: int = FRAMES, dim: int = D) -> Path:
    """Scenes whose tokens are z @ W (z in R^8, one W for all) plus noise of 5 %."""
    rng = np.random.default_rng(0)
    basis = rng.standard_normal((RANK, dim)) / np.sqrt(RANK)
    for scene in range(scenes):
        tokens = rng.standard_normal((frames, 729, RANK)) @ basis
        tokens += 0.05 * rng.standard_normal(tokens.shape)
        ids = np.arange(frames, dtype=np.int64) * 7 + scene
        array = create_tokens(
            root / f"scene{scene:04d}_00.zarr", frames, 729, dim, ids, ATTRS, "zstd", 1
        )
        array[...] = tokens.astype(np.float16)
    return root


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """These models are tiny: one intra-op thread is faster, and immune to a busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ae")
    low_rank_stores(root / "tokens", scenes=4)
    train_ae(PARAMS, root / "tokens", root / "ae", live_dir=root / "live", device="cpu")
    return root


def test_heldout_cosine_on_low_rank_data(trained: Path):
    metrics = json.loads((trained / "ae" / "metrics.json").read_text())
    assert metrics["heldout_by"] == "scenes" and len(metrics["heldout_scenes"]) == 1
    assert len(metrics["train_scenes"]) == 3
    assert metrics["heldout_cosine"] > 0.95, metrics
    assert metrics["heldout_relative_mse"] < 0.1, metrics
    curve = (trained / "live" / "plots" / "metrics" / "train" / "loss.tsv").read_text()
    assert len(curve.splitlines()) == PARAMS.epochs + 1  # header + one row per epoch


def test_two_runs_with_one_seed_are_identical(tmp_path: Path):
    low_rank_stores(tmp_path / "tokens", scenes=2, frames=2)
    params = dataclasses.replace(PARAMS, epochs=2)
    for run in ("a", "b"):
        train_ae(params, tmp_path / "tokens", tmp_path / run, live_dir=tmp_path / f"live_{run}")
    assert digest(tmp_path / "a") == digest(tmp_path / "b")
    assert digest(tmp_path / "live_a") == digest(tmp_path / "live_b")
    train_ae(dataclasses.replace(params, seed=1), tmp_path / "tokens", tmp_path / "c")
    assert (
        digest(tmp_path / "c")["model.safetensors"] != digest(tmp_path / "a")["model.safetensors"]
    )


def test_split_file_and_single_scene_holds_out_frames(tmp_path: Path):
    low_rank_stores(tmp_path / "tokens", scenes=3, frames=3)
    split = tmp_path / "train.txt"
    split.write_text("scene0001_00\n")
    params = dataclasses.replace(PARAMS, epochs=1)
    metrics = train_ae(params, tmp_path / "tokens", tmp_path / "ae", split_file=split)
    assert metrics["heldout_by"] == "frames"
    assert metrics["heldout_scenes"] == metrics["train_scenes"] == ["scene0001_00"]
    assert metrics["heldout_tokens"] == 729 and metrics["train_tokens_per_epoch"] == 2 * 729


SCRIPT = """
import sys
from pathlib import Path
from pipeline.stages.train_ae import TrainAEParams, run
params = TrainAEParams(encoder_dims=[32, 16], decoder_dims=[16], epochs=2, frames_per_scene=0)
run(params, Path(sys.argv[1]), Path(sys.argv[2]), device="cpu")
"""


@pytest.mark.slow
def test_ddp_under_torchrun_on_cpu(tmp_path: Path):
    low_rank_stores(tmp_path / "tokens", scenes=3, frames=3)
    (tmp_path / "ddp.py").write_text(SCRIPT)
    script, tokens, out = (str(tmp_path / name) for name in ("ddp.py", "tokens", "ae"))
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", script]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([*command, tokens, out], check=True, env=env, capture_output=True, timeout=120)
    metrics = json.loads((tmp_path / "ae" / "metrics.json").read_text())
    assert metrics["train_tokens_per_epoch"] == 6 * 729 and metrics["heldout_tokens"] == 3 * 729
    assert load_autoencoder(tmp_path / "ae").config.in_dim == D


def gelu(x: np.ndarray) -> np.ndarray:
    return 0.5 * x * (1 + erf(x / np.sqrt(2)))


def released_forward(state: dict[str, torch.Tensor], x: np.ndarray) -> np.ndarray:
    """The released autoencoder (Linear, then BatchNorm in eval + GELU before each further
    Linear; codes divided by their norm; Linear, GELU between; `module.` keys) in float64
    numpy, from its state dict alone."""
    w = {k.removeprefix("module."): v.double().numpy() for k, v in state.items()}
    h, n = x.astype(np.float64), 0
    while f"encoder.{3 * n}.weight" in w:
        h = h @ w[f"encoder.{3 * n}.weight"].T + w[f"encoder.{3 * n}.bias"]
        bn = f"encoder.{3 * n + 1}."
        if bn + "weight" in w:
            h = (h - w[bn + "running_mean"]) / np.sqrt(w[bn + "running_var"] + 1e-5)
            h = gelu(h * w[bn + "weight"] + w[bn + "bias"])
        n += 1
    h, n = h / np.linalg.norm(h, axis=-1, keepdims=True), 0
    while f"decoder.{2 * n}.weight" in w:
        h = h @ w[f"decoder.{2 * n}.weight"].T + w[f"decoder.{2 * n}.bias"]
        n += 1
        h = gelu(h) if f"decoder.{2 * n}.weight" in w else h
    return h


def test_train_ae_adopts_a_released_autoencoder_and_scores_it(tmp_path: Path):
    tokens = low_rank_stores(tmp_path / "tokens", scenes=3, frames=2)
    state = rule_state(autoencoder_keys(D, [48, 32, 16], [32, 48]))
    torch.save(state, tmp_path / "best_ckpt.pth")
    metrics = train_ae(PARAMS, tokens, tmp_path / "ae", live_dir=tmp_path / "live",
                       released=tmp_path / "best_ckpt.pth")  # fmt: skip
    written = load_file(tmp_path / "ae" / "model.safetensors")
    assert written.keys() == {k.removeprefix("module.") for k in state}
    assert all(torch.equal(written[k.removeprefix("module.")], v) for k, v in state.items())
    assert metrics["epochs"] == 0 and json.loads((tmp_path / "ae" / "metrics.json").read_text())
    x = np.concatenate([s.tokens[:].reshape(-1, D) for s in
                        open_token_stores(tokens, metrics["heldout_scenes"])])  # fmt: skip
    recon = released_forward(state, x)
    cosine = (recon * x).sum(-1) / np.linalg.norm(recon, axis=-1) / np.linalg.norm(x, axis=-1)
    assert metrics["heldout_cosine"] == pytest.approx(cosine.mean(), abs=1e-5)
    assert metrics["heldout_tokens"] == len(x)
    assert not (tmp_path / "live" / "plots" / "metrics" / "train").exists()  # nothing trained
    wrong = tmp_path / "wrong.pth"
    torch.save(rule_state(autoencoder_keys(32, [16], [24])), wrong)
    with pytest.raises(InputError, match="takes 32-d tokens, the token stores hold 64-d"):
        train_ae(PARAMS, tokens, tmp_path / "ae2", released=wrong)
    assert not (tmp_path / "ae2").exists()
