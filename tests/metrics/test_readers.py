"""Predictions JSONL and annotation reading: line-numbered errors, --skip-bad-lines, joins."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.core.errors import InputError
from pipeline.metrics.readers import (
    msqa_references,
    read_predictions,
    scanqa_references,
    sqa3d_references,
)
from pipeline.metrics.score import score


def write_jsonl(path: Path, records: list) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def test_the_corrupt_line_of_the_llava3d_file_is_reported_with_its_number(fixtures: Path):
    path = fixtures / "llava3d_7b_scanqa_val_predictions.jsonl"
    with pytest.raises(InputError) as err:
        read_predictions(path, "text")
    assert str(err.value).startswith(f"{path}:149: not valid JSON")
    assert "--skip-bad-lines" in str(err.value)


def test_skip_bad_lines_counts_and_keeps_the_rest(fixtures: Path):
    preds = read_predictions(fixtures / "llava3d_7b_scanqa_val_predictions.jsonl", "text", True)
    assert preds.bad_lines == [149]
    assert len(preds.by_id) == 1864
    assert preds.by_id["val-scene0011-0"] == "Brown."
    assert preds.line_of["val-scene0011-0"] == 1


def test_record_problems_name_their_line(tmp_path: Path):
    path = write_jsonl(tmp_path / "p.jsonl", [{"question_id": "q1", "text": "a"}])
    with pytest.raises(InputError, match=r"p\.jsonl:1: no 'prediction' field"):
        read_predictions(path)
    write_jsonl(
        path,
        [{"question_id": "q1", "prediction": "a"}, [1], {"question_id": "q1", "prediction": "b"}],
    )
    with pytest.raises(InputError, match=r"p\.jsonl:2: not a JSON object"):
        read_predictions(path)
    with pytest.raises(InputError, match=r"p\.jsonl:3: question_id q1 again \(first at line 1\)"):
        read_predictions(path, skip_bad_lines=True)
    write_jsonl(path, [{"question_id": 1.5, "prediction": "a"}])
    with pytest.raises(InputError, match=r"p\.jsonl:1: question_id must be"):
        read_predictions(path)


def test_a_question_id_missing_from_the_annotations_is_an_error(tmp_path: Path):
    annotations = tmp_path / "scanqa.json"
    record = {"question_id": "val-0", "scene_id": "s", "question": "?", "answers": ["brown"]}
    annotations.write_text(json.dumps([record]))
    preds = write_jsonl(
        tmp_path / "p.jsonl",
        [
            {"question_id": "val-0", "prediction": "brown"},
            {"question_id": "val-9", "prediction": "x"},
        ],
    )
    with pytest.raises(InputError, match=r"p\.jsonl:2: question_id val-9 is not in .*scanqa\.json"):
        score("scanqa", preds, annotations)


def test_scanqa_and_sqa3d_annotations(fixtures: Path, tmp_path: Path):
    scanqa = scanqa_references(fixtures / "scanqa_v1.0_val.json")
    assert len(scanqa) == 4675
    assert scanqa["val-scene0011-0"].answers == ("dark brown", "brown")
    sqa = sqa3d_references(fixtures / "sqa3d_v1_balanced_sqa_annotations_test_scannetv2.json")
    assert len(sqa) == 3519
    assert sqa["220602000002"].answers == ("piano",)

    test_split = tmp_path / "test.json"
    test = {"question_id": "test-scene0000-0", "scene_id": "scene0000_00", "question": "Where?"}
    test_split.write_text(json.dumps([test]))
    with pytest.raises(InputError, match=r"test\.json\[0\]: no answers to score against"):
        scanqa_references(test_split)
    questions = tmp_path / "questions.json"
    questions.write_text(json.dumps({"info": {}, "questions": []}))
    with pytest.raises(InputError, match="SQA3D's question file"):
        sqa3d_references(questions)


def test_msqa_records_are_keyed_by_index_and_need_a_known_type(tmp_path: Path):
    path = tmp_path / "msqa.json"
    record = {
        "index": 7,
        "scan_id": "scene0000_00",
        "situation": "I sit on the bed.",
        "question": "How many chairs?",
        "answers": ["two"],
        "type": "counting",
    }
    path.write_text(json.dumps([record]))
    assert msqa_references(path)["7"].type == "counting"
    path.write_text(json.dumps([{**record, "type": "weather"}]))
    with pytest.raises(InputError, match=r"msqa\.json\[0\]: type 'weather' is none of"):
        msqa_references(path)
    path.write_text(json.dumps([record, {**record, "question": "Again?"}]))
    with pytest.raises(InputError, match=r"msqa\.json\[1\]: question_id 7 again"):
        msqa_references(path)
