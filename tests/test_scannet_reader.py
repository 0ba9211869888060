"""Bad-input cases of the ScanNet reader, through the `sample-frames` command.

Each must print one line naming the file and the problem, exit non-zero, and leave no output.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scannet_factory import look_pose, make_scene, write_pose
from typer.testing import CliRunner

from pipeline.artifacts.scannet import open_scene
from pipeline.cli import app


def run_sample_frames(scenes: Path, out: Path, count: int = 6):
    params = scenes.parent / "params.yaml"
    params.write_text(
        f"sample_frames:\n  count: {count}\n  splat_height: 8\n  splat_width: 8\n"
        "scenes: {}\n"
    )
    args = [
        "sample-frames",
        "--scenes-root",
        str(scenes),
        "--out",
        str(out),
        "--params",
        str(params),
    ]
    return CliRunner().invoke(app, args)


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    return make_scene(tmp_path / "scenes" / "scene0001_00")


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _break_rotation(path: Path) -> None:
    pose = look_pose(1)
    pose[:3, :3] *= 1.1
    write_pose(path, pose)


def _wrong_size(path: Path) -> None:
    Image.new("RGB", (32, 48)).save(path)


def _wrong_depth_size(path: Path) -> None:
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(path)


def _bad_intrinsics(path: Path) -> None:
    path.write_text("50 0 500 0\n0 50 24 0\n0 0 1 0\n0 0 0 1\n")


BAD_INPUTS = {
    "missing color folder": (
        lambda s: __import__("shutil").rmtree(s / "color"),
        "color",
        "missing folder",
    ),
    "missing pose file": (lambda s: (s / "pose" / "2.txt").unlink(), "2.txt", "missing pose"),
    "missing intrinsics": (
        lambda s: (s / "intrinsic" / "intrinsic_color.txt").unlink(),
        "intrinsic_color.txt",
        "missing intrinsics",
    ),
    "unreadable image": (
        lambda s: (s / "color" / "1.jpg").write_bytes(b"not a jpeg"),
        "1.jpg",
        "not a readable image",
    ),
    "truncated image": (lambda s: _truncate(s / "color" / "1.jpg"), "1.jpg", "truncated"),
    "pose not 16 numbers": (
        lambda s: (s / "pose" / "1.txt").write_text("1 0 0\n0 1 0\n"),
        "1.txt",
        "16 numbers",
    ),
    "pose with text": (
        lambda s: (s / "pose" / "1.txt").write_text("a " * 16),
        "1.txt",
        "not a number",
    ),
    "rotation not orthonormal": (
        lambda s: _break_rotation(s / "pose" / "1.txt"),
        "1.txt",
        "not orthonormal",
    ),
    "intrinsics outside the image": (
        lambda s: _bad_intrinsics(s / "intrinsic" / "intrinsic_color.txt"),
        "intrinsic_color.txt",
        "outside",
    ),
    "mixed colour sizes": (lambda s: _wrong_size(s / "color" / "4.jpg"), "4.jpg", "mixed sizes"),
    "mixed depth sizes": (
        lambda s: _wrong_depth_size(s / "depth" / "3.png"),
        "3.png",
        "mixed sizes",
    ),
    "missing depth file": (lambda s: (s / "depth" / "0.png").unlink(), "0.png", "missing depth"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_error_and_leaves_nothing(scene: Path, tmp_path: Path, case: str):
    damage, file_name, problem = BAD_INPUTS[case]
    damage(scene)
    out = tmp_path / "views"
    result = run_sample_frames(scene.parent, out)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert file_name in lines[0] and problem in lines[0], lines[0]
    assert not out.exists()


def test_nonfinite_poses_are_dropped_and_counted(scene: Path, tmp_path: Path):
    for i in (1, 4):
        pose = look_pose(i)
        pose[0, 0] = -np.inf if i == 1 else np.nan
        write_pose(scene / "pose" / f"{i}.txt", pose)
    index = open_scene(scene)
    assert index.dropped_nonfinite == 2
    assert index.frame_ids.tolist() == [0, 2, 3, 5]
    result = run_sample_frames(scene.parent, tmp_path / "views", count=4)
    assert result.exit_code == 0, result.output
    assert "dropped 2 frames with a non-finite pose" in result.stderr


def test_too_few_usable_frames_is_an_error(scene: Path, tmp_path: Path):
    for i in range(4):
        write_pose(scene / "pose" / f"{i}.txt", np.full((4, 4), -np.inf))
    out = tmp_path / "views"
    result = run_sample_frames(scene.parent, out, count=3)
    assert result.exit_code == 2
    line = result.stderr.strip()
    assert "pose" in line and "only 2 frames with a finite pose (4 dropped)" in line
    assert not out.exists()


def test_a_bad_scene_leaves_finished_scenes_and_no_temporaries(tmp_path: Path):
    scenes = tmp_path / "scenes"
    make_scene(scenes / "scene0001_00")
    bad = make_scene(scenes / "scene0002_00")
    _truncate(bad / "color" / "5.jpg")
    out = tmp_path / "views"
    result = run_sample_frames(scenes, out, count=6)
    assert result.exit_code == 2
    assert sorted(p.name for p in out.iterdir()) == ["scene0001_00.zarr"]


def test_reader_reads_pixels_depth_and_intrinsics(scene: Path):
    index = open_scene(scene)
    assert index.color_size == (64, 48) and index.depth_size == (32, 24)
    np.testing.assert_allclose(index.K_color, [[50, 0, 32], [0, 50, 24], [0, 0, 1]])
    np.testing.assert_allclose(index.c2w[3], look_pose(3), atol=1e-6)
