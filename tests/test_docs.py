"""Every ```python block of README.md and docs/*.md runs, against tiny outputs built here;
every ```bash block parses and names only commands and options that exist, and the ones a
user runs on the demo run in the slow end-to-end test's clone (tests/test_pipeline_e2e.py).

Each Python block runs in a fresh namespace with the working directory a temporary folder
that holds the files the snippets name (`data/gaussians/synth0003_00.parquet`, ...),
written by the library's own writers. A block whose fence line says `no-run` (with its
reason: a GPU, the real data, an hour) is only compiled or parsed, and every name it
imports from `pipeline`, every `splattalk` command and option it uses, must exist.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import re
import shlex
import subprocess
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
FENCE = re.compile(r"^(\s*)```(python|bash)(.*)$")
NO_RUN = "no-run"
SCENE = "synth0003_00"  # a val scene of the demo
CONFIG = AutoencoderConfig(in_dim=16, encoder_dims=(32, 8), decoder_dims=(16,))
N = 2 * TOKENS_PER_BLOCK  # Gaussians in the scene


@dataclasses.dataclass(frozen=True)
class Block:
    """One fenced python or bash block: where it starts, its fence marker text, its code."""

    where: str
    marker: str
    code: str
    language: str = "python"


def fenced_blocks(text: str, name: str) -> list[Block]:
    """The ```python and ```bash blocks of Markdown `text` (from file `name`), indentation
    removed."""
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
        code, marker = "\n".join(body) + "\n", match.group(3).strip()
        blocks.append(Block(f"{name}:{start}", marker, code, match.group(2)))
    return blocks


def python_blocks(text: str, name: str) -> list[Block]:
    return [b for b in fenced_blocks(text, name) if b.language == "python"]


def shell_blocks(text: str, name: str) -> list[Block]:
    return [b for b in fenced_blocks(text, name) if b.language == "bash"]


def docs_blocks(select) -> list[Block]:
    return [b for p in DOCS for b in select(p.read_text(), str(p.relative_to(ROOT)))]


BLOCKS = docs_blocks(python_blocks)
SHELL_BLOCKS = docs_blocks(shell_blocks)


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


def splattalk_calls(code: str) -> list[list[str]]:
    """The words of every `splattalk ...` command line of a shell block (continuations
    joined, comments dropped)."""
    calls = []
    for line in code.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        while "splattalk" in words:
            words = words[words.index("splattalk") + 1 :]
            calls.append(words)
    return calls


def test_the_docs_have_shell_blocks_and_each_runnable_one_is_on_the_demo():
    assert len(SHELL_BLOCKS) >= 5
    for block in SHELL_BLOCKS:
        assert block.marker == "" or block.marker.startswith(f"{NO_RUN} "), block.where
    assert [b for b in SHELL_BLOCKS if not b.marker], "no shell block runs on the demo"


@pytest.mark.parametrize("block", SHELL_BLOCKS, ids=[b.where for b in SHELL_BLOCKS])
def test_every_shell_block_parses_and_names_real_commands(block: Block):
    import click
    import typer

    from pipeline.cli import app

    parsed = subprocess.run(["bash", "-n"], input=block.code, text=True, capture_output=True)
    assert parsed.returncode == 0, f"{block.where}: {parsed.stderr}"
    commands = typer.main.get_command(app).commands  # type: ignore[attr-defined]
    for words in splattalk_calls(block.code):
        assert words and words[0] in commands, f"{block.where}: splattalk {words[:1]}"
        command: click.Command = commands[words[0]]
        options = {o for p in command.params for o in (*p.opts, *p.secondary_opts)}
        for word in words[1:]:
            if word.startswith("--"):
                assert word.split("=")[0] in options, f"{block.where}: {words[0]} {word}"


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
