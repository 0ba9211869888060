"""Fixtures for the VLM tests: one tiny LLaVA-OneVision per session, small scenes sampled."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from scannet_factory import make_scene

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


SAMPLE_PARAMS = "scenes: {}\nsample_frames:\n  count: 2\n  pool: 0\n"


def sample_scenes(root: Path, scenes: dict[str, int]) -> Path:
    """Export-layout scenes under `root/scenes` (`scenes`: id -> frames, frame i grey 10 i),
    indexed into `root/scans.json` and sampled into `root/views` by the real commands;
    returns the views folder (rerun it after changing a scene: both commands resume)."""
    from typer.testing import CliRunner

    from pipeline.cli import app

    for scene, n_frames in scenes.items():
        folder = root / "scenes" / scene
        if folder.exists():
            shutil.rmtree(folder)
        make_scene(folder, n_frames)
    params = root / "sample.yaml"
    params.write_text(SAMPLE_PARAMS)
    for args in (
        ["index-scans", "--scenes-root", str(root / "scenes"), "--out", str(root / "scans.json")],
        ["sample-frames", "--scans", str(root / "scans.json"), "--out", str(root / "views")],
    ):
        result = CliRunner().invoke(app, [*args, "--params", str(params)])
        assert result.exit_code == 0, result.output
    return root / "views"


@pytest.fixture
def views_dir(tmp_path: Path) -> Path:
    """Two scenes of 5 and 3 frames (64 x 48 colour), sampled; the manifest beside them."""
    return sample_scenes(tmp_path / "data", {"scene0000_00": 5, "scene0001_00": 3})
