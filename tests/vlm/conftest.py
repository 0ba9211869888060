"""Fixtures for the VLM tests: one tiny LLaVA-OneVision per session, small scenes sampled."""

from __future__ import annotations

from pathlib import Path

import pytest
from sampled_scenes import sample_scenes

from pipeline.stages import make_tiny_vlm as tiny_vlm

CORPUS = """\
What color is the chair next to the table?
brown
How many pillows are on the bed?
two
Where is the lamp?
on the desk to the left of the bed
I am facing the window. What is behind me?
a wooden wardrobe
"""


@pytest.fixture(scope="session")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("corpus") / "qa.txt"
    path.write_text(CORPUS)
    return path


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory, corpus: Path) -> Path:
    """A tiny model saved with `make-tiny-vlm` (real 384/14 -> 27x27 grid, D = 64)."""
    out = tmp_path_factory.mktemp("models") / "tiny-llava-ov"
    return tiny_vlm.run(tiny_vlm.TinyVLMParams(), corpus, out)


@pytest.fixture
def views_dir(tmp_path: Path) -> Path:
    """Two scenes of 5 and 3 frames (64 x 48 colour), sampled; the manifest beside them."""
    return sample_scenes(tmp_path / "data", {"scene0000_00": 5, "scene0001_00": 3})
