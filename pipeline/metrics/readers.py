"""What scoring reads: a predictions JSONL and the answers of one benchmark's annotation file.

Predictions: one JSON object per line with `question_id` and a prediction field (our answers
JSONL, or any model's file, e.g. LLaVA-3D's `text`). Annotations: question_id -> answers (and
the question and type for MSQA). Keys are compared as strings (SQA3D's ids are integers).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from pipeline.errors import InputError
from pipeline.metrics.llm_match import column_of
from pipeline.qa_readers import load_json


@dataclasses.dataclass(frozen=True)
class Predictions:
    """question_id -> prediction in file order, the line each came from, lines skipped."""

    path: Path
    by_id: dict[str, str]
    line_of: dict[str, int]
    bad_lines: list[int]


@dataclasses.dataclass(frozen=True)
class Reference:
    """The ground truth of one question: its answers in file order (+ question, type)."""

    answers: tuple[str, ...]
    question: str = ""
    type: str = ""


def _question_id(value: Any, where: str) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise InputError(where, f"question_id must be a string or an integer, not {value!r}")
    return str(value)


def read_predictions(
    path: Path, field: str = "prediction", skip_bad_lines: bool = False
) -> Predictions:
    """Read a predictions JSONL; a line that is not a JSON object is an error naming its number,
    or, with `skip_bad_lines`, is counted in `bad_lines`. Blank lines are ignored."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "predictions file not found")
    by_id: dict[str, str] = {}
    line_of: dict[str, int] = {}
    bad: list[int] = []
    with path.open(encoding="utf-8") as lines:
        for number, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            where = f"{path}:{number}"
            try:
                record = json.loads(line)
            except json.JSONDecodeError as err:
                record, problem = None, f"not valid JSON ({err.msg}, column {err.colno})"
            else:
                problem = "not a JSON object"
            if not isinstance(record, dict):
                if skip_bad_lines:
                    bad.append(number)
                    continue
                raise InputError(where, f"{problem}; --skip-bad-lines skips such lines")
            if "question_id" not in record:
                raise InputError(where, "no question_id")
            if field not in record:
                raise InputError(where, f"no {field!r} field (choose it with --prediction-field)")
            qid = _question_id(record["question_id"], where)
            if not isinstance(record[field], str):
                raise InputError(where, f"{field!r} must be a string")
            if qid in by_id:
                raise InputError(where, f"question_id {qid} again (first at line {line_of[qid]})")
            by_id[qid] = record[field]
            line_of[qid] = number
    if not by_id:
        raise InputError(path, "no predictions")
    return Predictions(path, by_id, line_of, bad)


def _answers(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(a, str) for a in value):
        raise InputError(where, "answers must be a non-empty list of strings")
    return tuple(value)


def _records(data: Any, path: Path, what: str) -> list[dict[str, Any]]:
    if not isinstance(data, list) or not all(isinstance(r, dict) for r in data):
        raise InputError(path, f"expected {what}: a JSON list of question records")
    return data


def _index(refs: list[tuple[str, Reference]], path: Path) -> dict[str, Reference]:
    table: dict[str, Reference] = {}
    for qid, ref in refs:
        if qid in table:
            raise InputError(path, f"question_id {qid} appears twice")
        table[qid] = ref
    if not table:
        raise InputError(path, "no questions")
    return table


def read_scanqa(path: Path) -> dict[str, Reference]:
    """ScanQA (`ScanQA_v1.0_<split>.json`): a list of {question_id, answers, question, ...}."""
    refs = []
    for i, record in enumerate(_records(load_json(path), path, "a ScanQA file")):
        where = f"{path} [record {i}]"
        if "answers" not in record:
            raise InputError(where, "no answers (ScanQA test splits are scored on EvalAI only)")
        qid = _question_id(record.get("question_id"), where)
        refs.append(
            (qid, Reference(_answers(record["answers"], where), record.get("question", "")))
        )
    return _index(refs, path)


def read_sqa3d(path: Path) -> dict[str, Reference]:
    """SQA3D's annotation file (`v1_balanced_sqa_annotations_<split>_scannetv2.json`)."""
    data = load_json(path)
    if isinstance(data, dict) and "questions" in data and "annotations" not in data:
        raise InputError(
            path,
            "this is SQA3D's question file; --annotations takes the "
            "annotation file (v1_balanced_sqa_annotations_*)",
        )
    if not isinstance(data, dict) or not isinstance(data.get("annotations"), list):
        raise InputError(path, "expected SQA3D's annotation file: an object with 'annotations'")
    refs = []
    for i, record in enumerate(data["annotations"]):
        where = f"{path} [annotation {i}]"
        answers = record.get("answers") if isinstance(record, dict) else None
        if not isinstance(answers, list) or not all(isinstance(a, dict) for a in answers):
            raise InputError(where, "answers must be a list of {answer, ...} objects")
        texts = _answers([a.get("answer") for a in answers], where)
        refs.append((_question_id(record.get("question_id"), where), Reference(texts)))
    return _index(refs, path)


def read_msqa(path: Path) -> dict[str, Reference]:
    """MSQA (`msqa_<source>_<split>.json`): a list of {index, question, answers, type, ...}.

    Keyed by `question_id` where a record has one, else by its `index`.
    """
    refs = []
    for i, record in enumerate(_records(load_json(path), path, "an MSQA file")):
        where = f"{path} [record {i}]"
        qid = _question_id(record.get("question_id", record.get("index")), where)
        question, qtype = record.get("question"), record.get("type")
        if not isinstance(question, str) or not isinstance(qtype, str):
            raise InputError(where, "question and type must be strings")
        if column_of(qtype) is None:
            raise InputError(where, f"type {qtype!r} is none of MSQA's nine categories")
        refs.append((qid, Reference(_answers(record.get("answers"), where), question, qtype)))
    return _index(refs, path)


READERS = {"scanqa": read_scanqa, "sqa3d": read_sqa3d, "msqa": read_msqa}
