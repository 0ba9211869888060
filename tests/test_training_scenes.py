"""Training on the training scenes only, and evaluate's guard against scoring a trained scene.

Hand-made scene lists (a ScanNet split file and a ScanQA-format question file), model
folders with and without `train_scenes.txt`, and train-splat's scene selection on two views
stores.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.artifacts.scene_lists import read_scene_list
from pipeline.artifacts.trained_scenes import (
    read_trained_scenes,
    trained_evaluated,
    write_trained_scenes,
)
from pipeline.core.errors import InputError
from pipeline.core.marker import MARKER
from pipeline.freesplat.data import open_scenes


def test_a_split_file_and_a_scanqa_file_are_scene_lists(tmp_path: Path):
    split = tmp_path / "scannetv2_train.txt"
    split.write_text("scene0001_00\nscene0000_00\n# a comment\nscene0001_00\n")
    assert read_scene_list(split) == ["scene0000_00", "scene0001_00"]
    questions = tmp_path / "ScanQA_v1.0_train.json"
    record = {"question": "What is on the table?", "answers": ["a cup"], "object_ids": [3],
              "object_names": ["cup"], "question_id": "train-scene0005_00-0"}  # fmt: skip
    other = record | {"scene_id": "scene0002_00", "question_id": "train-scene0002_00-0"}
    questions.write_text(json.dumps([record | {"scene_id": "scene0005_00"}, other]))
    assert read_scene_list(questions) == ["scene0002_00", "scene0005_00"]


def model(folder: Path, scenes: list[str] | None) -> Path:
    folder.mkdir()
    if scenes is not None:
        write_trained_scenes(folder, scenes)
    return folder


def test_the_guard_refuses_a_trained_scene_names_it_and_counts(tmp_path: Path):
    splat = model(tmp_path / "splat", ["scene0000_00", "scene0426_00"])
    lora = tmp_path / "lora"
    lora.mkdir()
    (lora / MARKER).write_text('{"enabled": false}\n')
    models = {"3D model": splat, "LoRA": lora}
    assert read_trained_scenes(lora) == set()
    assert trained_evaluated({"scene0011_00"}, models, allow=False) == 0
    with pytest.raises(InputError) as err:
        trained_evaluated({"scene0426_00", "scene0011_00"}, models, allow=False)
    assert str(err.value) == (f"{splat}: the 3D model was trained on 1 of the evaluated scenes "
                              "(scene0426_00); score.allow_trained_scenes: true scores them "
                              "anyway")  # fmt: skip
    assert trained_evaluated({"scene0426_00", "scene0000_00"}, models, allow=True) == 2


def test_an_adopted_model_records_no_scenes_so_the_count_is_unknown(tmp_path: Path):
    released = model(tmp_path / "splat", None)
    assert read_trained_scenes(released) is None
    assert trained_evaluated({"scene0426_00"}, {"3D model": released}, allow=False) is None


def test_open_scenes_takes_only_the_listed_scenes(tmp_path: Path):
    from freesplat.wall import write_scene

    for name in ("wall0000_00", "wall0001_00"):
        write_scene(tmp_path, name, frames=4, code_dim=8)
    listing = tmp_path / "list.txt"
    scenes = open_scenes(tmp_path / "views", tmp_path / "targets", ["wall0001_00"], listing)
    assert [s.scene_id for s in scenes] == ["wall0001_00"]
    with pytest.raises(InputError) as err:
        open_scenes(tmp_path / "views", tmp_path / "targets", ["wall0009_00"], listing)
    assert str(err.value).startswith(f"{listing}: 1 listed scene(s) have no views store")
