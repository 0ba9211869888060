"""Fixtures for the QA tests: a small synth run, a tiny VLM on its text, synthetic artifacts."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch
from safetensors.torch import load_file, save_file

from pipeline.artifacts.gaussians import GaussianTable, write_parquet
from pipeline.artifacts.tables import write_table
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig, save_autoencoder
from pipeline.stages import make_tiny_vlm as tiny_vlm
from pipeline.stages.synth import SynthParams
from pipeline.stages.synth import run as synth_run
from pipeline.vlm.prompting import SceneInputs

D = 64  # the tiny VLM's hidden size
C = 16  # code size of the synthetic Gaussians
N_GAUSSIANS = 1500
HEAD_SCALE = 25  # lm_head logits: from at most ~1.3 (std 0.02 at D = 64) to decisive
ATTENTION_SCALE = 12  # q and k: attention-score std from ~0.03 to ~4, peaked as a trained LLM's
SMALL = dict(
    n_train_scenes=2,
    n_val_scenes=1,
    frames_per_scene=2,
    color_width=64,
    color_height=48,
    depth_width=32,
    depth_height=24,
    questions_per_scene=8,
    situations_per_scene=2,
)


@pytest.fixture(scope="session")
def qa_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The QA files of a small synth run (3 scenes: 2 train, 1 val)."""
    root = tmp_path_factory.mktemp("synth")
    synth_run(SynthParams(**SMALL), root / "scenes", root / "qa", root / "splits")
    return root / "qa"


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory, qa_dir: Path) -> Path:
    """A tiny LLaVA-OneVision (D = 64) whose tokenizer was trained on the synth QA text."""
    out = tmp_path_factory.mktemp("models") / "tiny-llava-ov"
    return tiny_vlm.run(tiny_vlm.TinyVLMParams(), qa_dir, out)


@pytest.fixture(scope="session")
def sharp_tiny_dir(tmp_path_factory: pytest.TempPathFactory, tiny_dir: Path) -> Path:
    """The tiny random model with a trained model's sharpness: larger head and q/k weights.

    With std-0.02 weights, attention is uniform over the ~800 positions (729 of them visual)
    and the head's logits cannot separate answers, so an adapter learns the scene and the
    question type (10 of 16 train answers) but not the question's object word. Scaling keeps
    the weights random; only their sharpness changes.
    """
    out = tmp_path_factory.mktemp("models") / "sharp-tiny-llava-ov"
    shutil.copytree(tiny_dir, out)
    weights = load_file(out / "model.safetensors")
    for name in weights:
        if name == "language_model.lm_head.weight":
            weights[name] *= HEAD_SCALE
        elif name.endswith(("self_attn.q_proj.weight", "self_attn.k_proj.weight")):
            weights[name] *= ATTENTION_SCALE
    save_file(weights, out / "model.safetensors", metadata={"format": "pt"})
    return out


def write_selected(path: Path, ids: np.ndarray, sampler: str, n_blocks: int) -> Path:
    """A selected-tokens file as docs/design.md: gaussian_id, rank, score + sampler/n_blocks/k."""
    table = pa.table(
        {
            "gaussian_id": pa.array(ids, pa.int64()),
            "rank": pa.array(np.arange(len(ids)), pa.int32()),
            "score": pa.array(np.linspace(1, 0, len(ids)), pa.float32()),
        }
    ).replace_schema_metadata(
        {"sampler": sampler, "n_blocks": str(n_blocks), "k": str(len(ids))}
    )
    write_table(path, table)
    return path


def random_gaussians(n: int, seed: int, code_dim: int = C) -> GaussianTable:
    """`n` Gaussians in a 5 x 5 x 3 m room with random unit codes; code[:, 0] = row / n."""
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(n, 4))
    codes = rng.normal(size=(n, code_dim))
    codes /= np.linalg.norm(codes, axis=1, keepdims=True)
    codes[:, 0] = np.arange(n) / n
    return GaussianTable(
        means=rng.uniform([0, 0, 0], [5, 5, 3], size=(n, 3)),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(0.01, 0.1, size=(n, 3)),
        opacities=rng.uniform(0.05, 1, size=n),
        colors=rng.uniform(0, 1, size=(n, 3)),
        codes=codes,
    )


@dataclasses.dataclass
class Artifacts:
    root: Path
    selected: Path
    gaussians: Path
    ae: Path
    tokens: Path
    n_blocks: int

    @property
    def inputs(self) -> SceneInputs:
        return SceneInputs(self.selected, self.gaussians, self.ae, self.tokens)


def make_artifacts(root: Path, scenes: list[str], n_blocks: int = 1) -> Artifacts:
    """Gaussians, selected rows (a random n_blocks x 729 of them) and an autoencoder."""
    art = Artifacts(
        root, root / "selected", root / "gaussians", root / "ae", root / "tokens", n_blocks
    )
    for i, scene in enumerate(scenes):
        write_parquet(
            art.gaussians / f"{scene}.parquet", random_gaussians(N_GAUSSIANS, i), scene, "x"
        )
        ids = np.random.default_rng(100 + i).permutation(N_GAUSSIANS)[: n_blocks * TOKENS_PER_BLOCK]
        write_selected(art.selected / f"{scene}.parquet", ids, "entropy", n_blocks)
    torch.manual_seed(0)
    ae = Autoencoder(AutoencoderConfig(in_dim=D, encoder_dims=(32, C), decoder_dims=(32,)))
    save_autoencoder(ae.eval(), art.ae)
    return art


@pytest.fixture(scope="session")
def scenes(qa_dir: Path) -> list[str]:
    return sorted(p.stem for p in (qa_dir.parent / "scenes").iterdir())


@pytest.fixture(scope="session")
def artifacts(tmp_path_factory: pytest.TempPathFactory, scenes: list[str]) -> Artifacts:
    """One-block artifacts for every synth scene (read-only: tests copy before changing)."""
    return make_artifacts(tmp_path_factory.mktemp("artifacts"), scenes)


@pytest.fixture(scope="session")
def selected_writer():
    """`write_selected(path, ids, sampler, n_blocks)`."""
    return write_selected


@pytest.fixture(scope="session")
def artifacts_maker():
    """`make_artifacts(root, scenes, n_blocks=1)`."""
    return make_artifacts
