"""Reproducibility, the ScanNet file layout, the split lists, and bad-parameter errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.core.errors import InputError
from pipeline.stages.synth import SynthParams, run


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_byte_identical_files(small_run: Path, tmp_path: Path, synth_run) -> None:
    again = _hashes(synth_run(tmp_path / "again"))
    assert again == _hashes(small_run)
    other = _hashes(synth_run(tmp_path / "other", seed=1))
    assert other.keys() == again.keys() and other != again


def test_layout_matches_a_scannet_export(small_run: Path, small_params: SynthParams) -> None:
    scenes = sorted(p.name for p in (small_run / "scenes").iterdir())
    assert scenes == ["synth0000_00", "synth0001_00", "synth0002_00"]
    n, p = small_params.frames_per_scene, small_params
    for name in scenes:
        scene = small_run / "scenes" / name
        for sub, ext in (("color", "jpg"), ("depth", "png"), ("pose", "txt")):
            assert sorted(p.name for p in (scene / sub).iterdir()) == sorted(
                f"{i}.{ext}" for i in range(n))
        assert sorted(p.name for p in (scene / "intrinsic").iterdir()) == [
            "extrinsic_color.txt", "extrinsic_depth.txt", "intrinsic_color.txt",
            "intrinsic_depth.txt"]
        with Image.open(scene / "color" / "0.jpg") as color:
            assert (color.format, color.mode) == ("JPEG", "RGB")
            assert color.size == (p.color_width, p.color_height)
        with Image.open(scene / "depth" / "0.png") as depth:
            assert (depth.format, depth.mode) == ("PNG", "I;16")
            assert depth.size == (p.depth_width, p.depth_height)
        pose = np.loadtxt(scene / "pose" / "0.txt")
        assert pose.shape == (4, 4) and np.allclose(pose[3], [0, 0, 0, 1])
        assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-5)
        k_color = np.loadtxt(scene / "intrinsic" / "intrinsic_color.txt")
        k_depth = np.loadtxt(scene / "intrinsic" / "intrinsic_depth.txt")
        # Scaled versions of each other (continuous pixel coordinates, centres at +0.5).
        scale = p.color_width / p.depth_width
        assert np.allclose(k_color[:2, :2], scale * k_depth[:2, :2])
        assert np.allclose(k_color[:2, 2], scale * k_depth[:2, 2])
        assert np.array_equal(k_color[2:], [[0, 0, 1, 0], [0, 0, 0, 1]])


def test_split_files_list_the_scenes(small_run: Path) -> None:
    splits = small_run / "splits"
    assert (splits / "scannetv2_train.txt").read_text() == "synth0000_00\nsynth0001_00\n"
    assert (splits / "scannetv2_val.txt").read_text() == "synth0002_00\n"


@pytest.mark.parametrize("bad", [{"objects_min": 5, "objects_max": 3}, {"seed": -1},
                                 {"camera_height_max": 2.7}, {"frames_per_scene": 0}])
def test_bad_params_raise_input_error_and_write_nothing(tmp_path: Path, bad: dict) -> None:
    with pytest.raises(InputError, match="synth"):
        run(SynthParams(**bad), tmp_path / "scenes", tmp_path / "qa", tmp_path / "splits")
    assert not any(tmp_path.iterdir())
