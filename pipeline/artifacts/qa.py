"""The one reader of each benchmark file: ScanQA, SQA3D and MSQA in their released formats.

Each reader returns `Question` records in file order: the id as the file spells it, the
scene, the question and situation as the file spells them, the ground-truth answers (empty
where a split ships none, as ScanQA's test split) and the type where the dataset has one.
Answering asks `Question.text`; scoring (`pipeline.metrics.readers`) projects its references
from the same records. A malformed record, or a question id given twice, is a one-line
`InputError` naming the file and the record's index (`file[i]`).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.core.errors import InputError
from pipeline.core.text import read_json

# `<chair-22-IMG>` -> "chair": MSQA's object placeholders (label, instance id).
PLACEHOLDER = re.compile(r"<([^<>]+?)-(\d+)-IMG>")

# Each dataset's file(s) inside a QA folder, `{split}` filled in: the names the benchmarks
# ship (MSQA: its ScanNet part), which the demo's synth writes too.
DEFAULT_FILES: dict[str, tuple[str, ...]] = {
    "scanqa": ("ScanQA_v1.0_{split}.json",),
    "sqa3d": (
        "v1_balanced_questions_{split}_scannetv2.json",
        "v1_balanced_sqa_annotations_{split}_scannetv2.json",
    ),
    "msqa": ("msqa_scannet_{split}.json",),
}


@dataclasses.dataclass(frozen=True)
class Question:
    """One question record; `question` and `situation` as the file spells them."""

    question_id: str | int
    scene_id: str
    question: str
    answers: tuple[str, ...] = ()
    type: str = ""
    situation: str = ""

    @property
    def text(self) -> str:
        """What the model is asked: the situation, a space, the question; MSQA's object
        placeholders replaced by their labels."""
        asked = f"{self.situation} {self.question}" if self.situation else self.question
        return label_text(asked)


def label_text(text: str) -> str:
    """MSQA text with every `<label-id-IMG>` placeholder replaced by its label."""
    return PLACEHOLDER.sub(lambda m: m.group(1).replace("_", " "), text)


def load_json(path: Path) -> Any:
    """A benchmark JSON file; a missing, undecodable or malformed file is a one-line error
    naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    return read_json(path)


def _field(record: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """`record[key]`, checked to be a `kind`; a one-line error naming the record otherwise."""
    if not isinstance(record, dict):
        raise InputError(where, f"expected a JSON object, found {type(record).__name__}")
    value = record.get(key)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise InputError(where, f"'{key}' is missing or not a {_kind_name(kind)}")
    return value


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(k.__name__ for k in kinds)


def _strings(value: Any, key: str, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise InputError(where, f"'{key}' must be a list of strings")
    return tuple(value)


def _list(data: Any, path: Path, what: str) -> list[Any]:
    if not isinstance(data, list):
        raise InputError(path, f"expected {what}: a JSON list of question records")
    return data


def _unique(questions: Sequence[Question], path: Path) -> list[Question]:
    """`questions`, checked for a question id given twice (answers are joined on it)."""
    seen: dict[str, int] = {}
    for i, q in enumerate(questions):
        key = str(q.question_id)
        if key in seen:
            raise InputError(f"{path}[{i}]", f"question_id {key} again (first at [{seen[key]}])")
        seen[key] = i
    return list(questions)


def read_scanqa(path: Path) -> list[Question]:
    """ScanQA v1.0: a list of {question_id, scene_id, question, answers, ...}.

    Test splits carry no answers; they read with `answers` empty.
    """
    questions = []
    for i, record in enumerate(_list(load_json(path), path, "a ScanQA file")):
        where = f"{path}[{i}]"
        questions.append(
            Question(
                question_id=_field(record, "question_id", (str, int), where),
                scene_id=_field(record, "scene_id", str, where),
                question=_field(record, "question", str, where),
                answers=_strings(record.get("answers", []), "answers", where),
            )
        )
    return _unique(questions, path)


def read_sqa3d_annotations(path: Path) -> dict[str | int, tuple[str, ...]]:
    """SQA3D's annotation file (`v1_balanced_sqa_annotations_<split>_scannetv2.json`):
    question_id -> its answers, in file order."""
    data = load_json(path)
    if isinstance(data, dict) and "questions" in data and "annotations" not in data:
        raise InputError(
            path,
            "this is SQA3D's question file, not its annotation file "
            "(v1_balanced_sqa_annotations_*)",
        )
    if not isinstance(data, dict) or not isinstance(data.get("annotations"), list):
        raise InputError(path, "expected SQA3D's annotation file: an object with 'annotations'")
    answers: dict[str | int, tuple[str, ...]] = {}
    for i, record in enumerate(data["annotations"]):
        where = f"{path}[{i}]"
        qid = _field(record, "question_id", (str, int), where)
        items = _field(record, "answers", list, where)
        if not all(isinstance(a, dict) and isinstance(a.get("answer"), str) for a in items):
            raise InputError(where, "'answers' must be a list of {answer, ...} objects")
        if qid in answers:
            raise InputError(where, f"question_id {qid} again")
        answers[qid] = tuple(a["answer"] for a in items)
    return answers


def read_sqa3d(questions_path: Path, annotations_path: Path) -> list[Question]:
    """SQA3D balanced v1: the question file joined with the annotation file on question_id."""
    answers = read_sqa3d_annotations(annotations_path)
    data = load_json(questions_path)
    if not isinstance(data, dict) or not isinstance(data.get("questions"), list):
        raise InputError(questions_path, "expected SQA3D's question file: a 'questions' list")
    questions = []
    for i, record in enumerate(data["questions"]):
        where = f"{questions_path}[{i}]"
        qid = _field(record, "question_id", (str, int), where)
        if qid not in answers:
            raise InputError(where, f"question_id {qid} has no record in {annotations_path}")
        questions.append(
            Question(
                question_id=qid,
                scene_id=_field(record, "scene_id", str, where),
                question=_field(record, "question", str, where),
                answers=answers[qid],
                situation=_field(record, "situation", str, where),
            )
        )
    return _unique(questions, questions_path)


def read_msqa(path: Path) -> list[Question]:
    """MSQA: MSR3D's list of {scan_id, situation, question, answers, type, index, ...}, keyed
    by `question_id` where a record has one, else by its `index`.

    Also reads the project page's example layout, {scene: {situation_k: [situation,
    [question, ...]]}}, which has no answers or types.
    """
    data = load_json(path)
    if isinstance(data, dict):
        return _read_msqa_examples(data, path)
    questions = []
    for i, record in enumerate(_list(data, path, "an MSQA file")):
        where = f"{path}[{i}]"
        qid = record.get("question_id", record.get("index")) if isinstance(record, dict) else None
        questions.append(
            Question(
                question_id=_field({"index": qid}, "index", (str, int), where),
                scene_id=_field(record, "scan_id", str, where),
                question=_field(record, "question", str, where),
                answers=_strings(record.get("answers", []), "answers", where),
                type=_field(record, "type", str, where),
                situation=_field(record, "situation", str, where),
            )
        )
    return _unique(questions, path)


def _read_msqa_examples(data: dict[str, Any], path: Path) -> list[Question]:
    questions = []
    for scene, situations in data.items():
        if not isinstance(situations, dict):
            raise InputError(f"{path}[{scene}]", "expected {situation_k: [situation, [q, ...]]}")
        for key, entry in situations.items():
            where = f"{path}[{scene}][{key}]"
            ok = isinstance(entry, list) and len(entry) == 2 and isinstance(entry[0], str)
            if not ok:
                raise InputError(where, "expected [situation, [question, ...]]")
            for j, text in enumerate(_strings(entry[1], "questions", where)):
                questions.append(
                    Question(
                        question_id=f"{scene}-{key}-{j}",
                        scene_id=scene,
                        question=text,
                        situation=entry[0],
                    )
                )
    return questions


def dataset_paths(
    dataset: str, qa_dir: Path, split: str, files: dict[str, list[str]] | None = None
) -> list[Path]:
    """The files of `dataset` for `split` in `qa_dir`; the last one holds the answers.

    `files` overrides `DEFAULT_FILES` per dataset (file name patterns with `{split}`).
    """
    patterns = (files or {}).get(dataset) or DEFAULT_FILES.get(dataset)
    if patterns is None:
        raise InputError(qa_dir, f"unknown dataset {dataset!r} (known: {sorted(DEFAULT_FILES)})")
    return [Path(qa_dir) / p.format(split=split) for p in patterns]


@dataclasses.dataclass(frozen=True)
class Benchmarks:
    """Which benchmark files a run reads: its datasets, split and per-dataset file patterns
    (the `answer` section's `datasets`, `split`, `files`)."""

    datasets: tuple[str, ...]
    split: str
    files: dict[str, list[str]] = dataclasses.field(default_factory=dict)

    def annotations(self, dataset: str, qa_dir: Path) -> Path:
        """The file of `dataset` that holds the answers (SQA3D's annotations file)."""
        return dataset_paths(dataset, qa_dir, self.split, self.files)[-1]


def read_dataset(
    dataset: str, qa_dir: Path, split: str, files: dict[str, list[str]] | None = None
) -> list[Question]:
    """The questions of `dataset` (scanqa | sqa3d | msqa) for `split` from the files in `qa_dir`."""
    paths = dataset_paths(dataset, qa_dir, split, files)
    if dataset == "sqa3d":
        if len(paths) != 2:
            raise InputError(qa_dir, "sqa3d needs two files: questions, then annotations")
        return read_sqa3d(*paths)
    return {"scanqa": read_scanqa, "msqa": read_msqa}[dataset](paths[0])


def answers_name(dataset: str, blind: bool) -> str:
    """The answers file stem: `<dataset>`, or `<dataset>.blind` for the blind baseline (the
    same VLM asked with no visual tokens)."""
    return f"{dataset}.blind" if blind else dataset
