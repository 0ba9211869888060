"""A small synth run shared by the tests, and readers for the ScanNet layout it writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.stages.synth import SynthParams, run

SMALL = dict(n_train_scenes=2, n_val_scenes=1, frames_per_scene=8, color_width=128,
             color_height=96, depth_width=64, depth_height=48, questions_per_scene=40,
             situations_per_scene=3)


def _synth_run(root: Path, **overrides: object) -> Path:
    params = SynthParams(**{**SMALL, **overrides})
    run(params, root / "scenes", root / "qa", root / "splits")
    return root


@pytest.fixture(scope="session")
def synth_run():
    """`synth_run(root, **overrides)`: the small run (with overrides) written under `root`."""
    return _synth_run


@pytest.fixture(scope="session")
def small_params() -> SynthParams:
    return SynthParams(**SMALL)


@pytest.fixture(scope="session")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _synth_run(tmp_path_factory.mktemp("synth"))


def _read_matrix(path: Path) -> np.ndarray:
    return np.loadtxt(path).reshape(4, 4)


def _read_image(path: Path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image)


def _read_frame(scene_dir: Path, i: int) -> dict:
    """Frame `i` as a ScanNet reader sees it: RGB, depth in metres, c2w, both 3x3 intrinsics."""
    return {
        "rgb": _read_image(scene_dir / "color" / f"{i}.jpg"),
        "depth": _read_image(scene_dir / "depth" / f"{i}.png").astype(np.float64) / 1000.0,
        "c2w": _read_matrix(scene_dir / "pose" / f"{i}.txt"),
        "K_color": _read_matrix(scene_dir / "intrinsic" / "intrinsic_color.txt")[:3, :3],
        "K_depth": _read_matrix(scene_dir / "intrinsic" / "intrinsic_depth.txt")[:3, :3],
    }


@pytest.fixture(scope="session")
def read_frame():
    """`read_frame(scene_dir, i)`: one frame read back from the files."""
    return _read_frame


@pytest.fixture(scope="session")
def read_json():
    return lambda path: json.loads(Path(path).read_text())
