"""Every ```python block of README.md and docs/*.md runs, against tiny outputs built here.

Each block runs in a fresh namespace with the working directory a temporary folder that
holds the files the snippets name (`data/gaussians/synth0003_00.parquet`, ...), written by
the library's own writers. A block whose fence line says `no-run` (with its reason) is
only compiled, and every name it imports from `pipeline` must exist.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import re
from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts.gaussians import GaussianTable, write_parquet
from pipeline.artifacts.selected import selection_table
from pipeline.artifacts.tables import write_table
from pipeline.artifacts.tokens import TOKENS_PER_BLOCK, create_tokens
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig, save_autoencoder

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(\s*)```python(.*)$")
NO_RUN = "no-run"
SCENE = "synth0003_00"  # a val scene of the demo
CONFIG = AutoencoderConfig(in_dim=16, encoder_dims=(32, 8), decoder_dims=(16,))
N = 2 * TOKENS_PER_BLOCK  # Gaussians in the scene


@dataclasses.dataclass(frozen=True)
class Block:
    """One fenced python block: where it starts, its fence marker text and its code."""

    where: str
    marker: str
    code: str


def python_blocks(text: str, name: str) -> list[Block]:
    """The ```python blocks of Markdown `text` (from file `name`), indentation removed."""
    blocks, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if match is None:
            i += 1
            continue
        indent, start, body = len(match.group(1)), i + 1, []
        i += 1
        while lines[i].strip() != "```":
            body.append(lines[i][indent:])
            i += 1
        blocks.append(Block(f"{name}:{start}", match.group(2).strip(), "\n".join(body) + "\n"))
    return blocks


BLOCKS = [b for p in DOCS for b in python_blocks(p.read_text(), str(p.relative_to(ROOT)))]


def write_outputs(root: Path) -> None:
    """A tiny demo layout under `root`: one scene's Gaussians, selection, token store and
    an autoencoder whose code size matches the Gaussians'."""
    rng = np.random.default_rng(0)
    quats = rng.standard_normal((N, 4))
    gaussians = GaussianTable(
        means=rng.uniform(-2, 2, (N, 3)),
        quats=quats / np.linalg.norm(quats, axis=1, keepdims=True),
        scales=rng.uniform(0.01, 0.1, (N, 3)),
        opacities=rng.uniform(0.1, 0.9, N),
        colors=rng.uniform(0, 1, (N, 3)),
        codes=rng.standard_normal((N, CONFIG.code_dim)),
    )
    write_parquet(root / f"data/gaussians/{SCENE}.parquet", gaussians, SCENE, "test-model")
    ids = rng.permutation(N)[:TOKENS_PER_BLOCK].astype(np.int64)
    scores = np.linspace(1, 0, TOKENS_PER_BLOCK, dtype=np.float32)
    metadata = {"sampler": "random", "n_blocks": "1", "k": str(len(ids)), "scene_id": SCENE}
    write_table(root / f"data/selected/{SCENE}.parquet", selection_table(ids, scores, metadata))
    save_autoencoder(Autoencoder(CONFIG), root / "data/ae")
    tokens = create_tokens(
        root / f"data/tokens/{SCENE}.zarr", 2, TOKENS_PER_BLOCK, CONFIG.in_dim,
        np.arange(2), {"grid": [27, 27]}, "none", 0,
    )  # fmt: skip
    tokens[...] = rng.standard_normal(tokens.shape).astype(np.float16)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("docs")
    write_outputs(root)
    return root


def pipeline_imports(code: str) -> list[tuple[str, str]]:
    """(module, name) of every `from pipeline... import name` in `code`."""
    return [
        (node.module, alias.name)
        for node in ast.walk(ast.parse(code))
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "pipeline"
        for alias in node.names
    ]


def test_the_docs_have_python_blocks():
    assert len(BLOCKS) >= 5
    for block in BLOCKS:  # a marker is `no-run` with its reason, nothing else
        assert block.marker == "" or block.marker.startswith(f"{NO_RUN} "), block.where


@pytest.mark.parametrize("block", BLOCKS, ids=[b.where for b in BLOCKS])
def test_every_pipeline_import_exists(block: Block):
    compile(block.code, block.where, "exec")
    for module, name in pipeline_imports(block.code):
        assert hasattr(importlib.import_module(module), name), f"{block.where}: {module}.{name}"


@pytest.mark.parametrize(
    "block", [b for b in BLOCKS if not b.marker], ids=[b.where for b in BLOCKS if not b.marker]
)
def test_every_runnable_block_runs(block: Block, outputs: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.chdir(outputs)
    exec(compile(block.code, block.where, "exec"), {"__name__": "__docs__"})


def test_blocks_are_found_with_their_markers_and_indentation():
    text = "x\n```python\nimport a\n```\n1. step\n   ```python no-run needs a GPU\n"
    text += "   b = 1\n   ```\n"
    assert python_blocks(text, "f.md") == [
        Block("f.md:2", "", "import a\n"),
        Block("f.md:6", "no-run needs a GPU", "b = 1\n"),
    ]
    assert pipeline_imports("from pipeline.autoencoder import decode_codes\nimport os") == [
        ("pipeline.autoencoder", "decode_codes")
    ]
