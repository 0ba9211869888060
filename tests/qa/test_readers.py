"""The QA readers on the real benchmark files and on the demo's synthetic ones."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.artifacts.qa import label_text, read_dataset, read_msqa, read_scanqa, read_sqa3d
from pipeline.core.errors import InputError

FIXTURES = Path(__file__).parent.parent / "fixtures"


def test_scanqa_val_real() -> None:
    questions = read_scanqa(FIXTURES / "scanqa_v1.0_val.json")
    assert len(questions) == 4675
    assert len({q.scene_id for q in questions}) == 71
    first = questions[0]
    assert first.question_id == "val-scene0011-0" and first.scene_id == "scene0011_00"
    assert first.text == first.question and first.answers == ("dark brown", "brown")


def test_sqa3d_test_real_joins_and_puts_the_situation_first() -> None:
    questions = read_sqa3d(
        FIXTURES / "sqa3d_v1_balanced_questions_test_scannetv2.json",
        FIXTURES / "sqa3d_v1_balanced_sqa_annotations_test_scannetv2.json",
    )
    assert len(questions) == 3519
    assert len({q.scene_id for q in questions}) == 67
    assert all(len(q.answers) == 1 and q.situation for q in questions)
    q = questions[0]
    assert q.text == f"{q.situation} {q.question}"
    assert isinstance(q.question_id, int)


def test_msqa_example_placeholders_become_labels() -> None:
    questions = read_msqa(FIXTURES / "msqa_example_situations.json")
    assert len(questions) == 13
    assert all("-IMG>" not in q.text for q in questions)
    assert questions[0].text.startswith("There is a chair made of plastic")
    assert label_text("the <trash_can-3-IMG> by the <door-7-IMG>") == "the trash can by the door"


def test_synth_files_read(qa_dir: Path) -> None:
    for dataset in ("scanqa", "sqa3d", "msqa"):
        questions = read_dataset(dataset, qa_dir, "train")
        assert questions and all(q.answers for q in questions)
    msqa = read_dataset("msqa", qa_dir, "train")
    assert all(q.type and "<" not in q.text for q in msqa)


@pytest.mark.parametrize(
    ("records", "message"),
    [
        (
            [
                {"question_id": "a", "scene_id": "s", "question": "q", "answers": []},
                {"scene_id": "s"},
            ],
            "[1]: 'question_id' is missing",
        ),
        (
            [{"question_id": "a", "scene_id": "s", "question": "q", "answers": [3]}],
            "[0]: 'answers' must be a list of strings",
        ),
        (["not an object"], "[0]: expected a JSON object"),
    ],
)
def test_malformed_scanqa_record_is_one_line_with_its_index(
    tmp_path: Path, records: list, message: str
) -> None:
    path = tmp_path / "scanqa_val.json"
    path.write_text(json.dumps(records))
    with pytest.raises(InputError) as err:
        read_scanqa(path)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_sqa3d_question_without_annotation(tmp_path: Path) -> None:
    q = {"questions": [{"question_id": 7, "scene_id": "s", "question": "q?", "situation": "x"}]}
    a = {"annotations": [{"question_id": 8, "answers": [{"answer": "one"}]}]}
    (tmp_path / "q.json").write_text(json.dumps(q))
    (tmp_path / "a.json").write_text(json.dumps(a))
    with pytest.raises(InputError, match=r"q.json\[0\]: question_id 7 has no record"):
        read_sqa3d(tmp_path / "q.json", tmp_path / "a.json")


def test_unknown_dataset(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown dataset"):
        read_dataset("openeqa", tmp_path, "val")
