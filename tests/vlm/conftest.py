"""Fixtures for the VLM tests: one tiny LLaVA-OneVision per session, small views stores."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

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


def write_views(
    path: Path, n_frames: int, seed: int, size: int = 384, rgb_vlm_dtype: str = "uint8"
) -> Path:
    """A views store following docs/design.md's contract exactly (zarr v3 group)."""
    rng = np.random.default_rng(seed)
    group = zarr.open_group(path, mode="w", zarr_format=3)
    frame_ids = np.arange(0, 10 * n_frames, 10, dtype=np.int64) + seed
    c2w = np.repeat(np.eye(4)[None], n_frames, axis=0)
    c2w[:, 0, 3] = np.linspace(0, 1, n_frames)
    K = np.repeat(np.array([[30.0, 0, 16], [0, 30, 16], [0, 0, 1]])[None], n_frames, axis=0)
    rgb_vlm = rng.integers(0, 256, (n_frames, size, size, 3)).astype(rgb_vlm_dtype)
    rgb = rng.integers(0, 256, (n_frames, 32, 32, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4, (n_frames, 32, 32)).astype(np.float32)
    arrays = {
        "frame_ids": frame_ids,
        "c2w": c2w,
        "rgb_vlm": rgb_vlm,
        "rgb": rgb,
        "K": K,
        "depth": depth,
        "context": np.arange(n_frames, dtype=np.int64),
    }
    for name, data in arrays.items():
        chunks = (1, *data.shape[1:]) if data.ndim > 2 else data.shape
        group.create_array(name, shape=data.shape, dtype=data.dtype, chunks=chunks)[...] = data
    group.attrs.update(
        {"scene_id": path.stem, "source_size": [640, 480], "crop": [0.125, 0.0, 0.875, 1.0]}
    )
    return path


@pytest.fixture
def make_views():
    """`write_views(path, n_frames, seed, size=384, rgb_vlm_dtype="uint8")`."""
    return write_views


@pytest.fixture
def views_dir(tmp_path: Path) -> Path:
    """Two scenes of 5 and 3 frames at 384x384."""
    root = tmp_path / "views"
    root.mkdir()
    write_views(root / "scene0000_00.zarr", 5, seed=1)
    write_views(root / "scene0001_00.zarr", 3, seed=2)
    return root
