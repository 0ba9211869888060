"""Which scenes a real run processes (ScanNet split files) and answers (the processed ones)."""

from __future__ import annotations

from pathlib import Path

import pytest
from scannet_factory import make_scene
from typer.testing import CliRunner

from pipeline.artifacts.qa import Question
from pipeline.artifacts.scan_manifest import read_manifest
from pipeline.artifacts.user_data import SceneSelection, selected_scenes
from pipeline.cli import app
from pipeline.core.errors import InputError
from pipeline.stages.answer import present_questions

runner = CliRunner()


@pytest.fixture
def user(tmp_path: Path) -> Path:
    """scans/ with scene0000_00 and scene0011_00; splits listing also scene0011_01 (absent)."""
    for scene in ("scene0000_00", "scene0011_00", "scene9999_00"):
        make_scene(tmp_path / "scans" / scene, n_frames=4)
    splits = tmp_path / "splits"
    splits.mkdir()
    (splits / "scannetv2_train.txt").write_text("scene0000_00\n")
    (splits / "scannetv2_val.txt").write_text("scene0011_00\nscene0011_01\n")
    return tmp_path


def test_split_files_choose_the_scenes_and_a_missing_one_is_named(user: Path):
    selection = SceneSelection(splits=["train", "val"], missing="error")
    with pytest.raises(InputError) as err:
        selected_scenes(selection, user / "scans", user / "splits")
    assert str(err.value) == (
        f"{user}/scans/scene0011_01: scene listed in {user}/splits/scannetv2_val.txt not found "
        "(scenes.missing: skip leaves such scenes out)"
    )
    skip = SceneSelection(splits=["train", "val"], missing="skip")
    found, absent = selected_scenes(skip, user / "scans", user / "splits")
    assert list(found) == ["scene0000_00", "scene0011_00"] and absent == ["scene0011_01"]
    train, _ = selected_scenes(SceneSelection(splits=["train"]), user / "scans", user / "splits")
    assert list(train) == ["scene0000_00"]
    every, _ = selected_scenes(SceneSelection(splits=[]), user / "scans", user / "splits")
    assert list(every) == ["scene0000_00", "scene0011_00", "scene9999_00"]


def test_index_scans_skips_and_counts_absent_scenes(user: Path):
    params = user / "params.yaml"
    params.write_text("sample_frames:\n  count: 2\nscenes:\n  missing: skip\n")
    roots = ["--scenes-root", str(user / "scans"), "--splits-root", str(user / "splits")]
    args = ["index-scans", *roots, "--params", str(params)]
    result = runner.invoke(app, [*args, "--out", str(user / "scans.json")])
    assert result.exit_code == 0, result.output
    assert "skipped 1 listed scene(s) not in" in result.output and "scene0011_01" in result.output
    assert read_manifest(user / "scans.json").scene_ids == ["scene0000_00", "scene0011_00"]
    sample = ["sample-frames", "--scans", str(user / "scans.json"), "--params", str(params)]
    assert runner.invoke(app, [*sample, "--out", str(user / "views")]).exit_code == 0
    assert sorted(p.name for p in (user / "views").iterdir()) == [
        "scene0000_00.zarr", "scene0011_00.zarr",
    ]  # fmt: skip
    params.write_text("sample_frames:\n  count: 2\nscenes: {}\n")
    failed = runner.invoke(app, [*args, "--out", str(user / "scans2.json")])
    assert failed.exit_code == 2 and "scene0011_01: scene listed in" in failed.output
    assert not (user / "scans2.json").exists()


def test_answering_covers_the_questions_of_processed_scenes_only(tmp_path: Path, capsys):
    (tmp_path / "a.parquet").write_bytes(b"")
    asked = [Question(1, "a", "q1"), Question(2, "b", "q2"), Question(3, "a", "q3")]
    kept = present_questions("scanqa", asked, tmp_path)
    assert [q.question_id for q in kept] == [1, 3]
    assert "answer: scanqa: 1 of 3 questions left out, their 1 scene(s)" in capsys.readouterr().err
    with pytest.raises(InputError, match="no scene of the sqa3d questions"):
        present_questions("sqa3d", [Question(2, "b", "q2")], tmp_path)
