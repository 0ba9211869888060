"""What scoring reads: a predictions JSONL, and the references of one benchmark's annotations.

Predictions: one JSON object per line with `question_id` and a prediction field (our answers
JSONL, or any model's file, e.g. LLaVA-3D's `text`). References: question_id -> answers (and
the question and type for MSQA), projected from the records of the benchmark's one reader
(`pipeline.artifacts.qa`). Keys are compared as strings (SQA3D's ids are integers).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from pipeline.artifacts.qa import read_msqa, read_scanqa, read_sqa3d_annotations
from pipeline.core.errors import InputError
from pipeline.core.text import decode_utf8, parse_json
from pipeline.metrics.llm_match import column_of

# Every question's references are capped as predictions are (`score.MAX_PREDICTION_CHARS`):
# each matcher and n-gram scorer loops over them, and 5 million answers to one question never
# returned. A benchmark answer is a few words (ScanQA val: 8 answers at most, 162 characters).
MAX_REFERENCES = 100
MAX_REFERENCE_CHARS = 1000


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


def _json_line(raw: bytes, where: str) -> tuple[Any, str]:
    """The JSON value of one line and "", or None and what is wrong with the line."""
    try:
        return parse_json(decode_utf8(raw, where), where), ""
    except InputError as err:
        return None, err.problem


def read_predictions(
    path: Path, field: str = "prediction", skip_bad_lines: bool = False
) -> Predictions:
    """Read a predictions JSONL; a line that is not a JSON object (or not UTF-8) is an error
    naming its number, or, with `skip_bad_lines`, is counted in `bad_lines`. Blank lines are
    ignored."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "predictions file not found")
    by_id: dict[str, str] = {}
    line_of: dict[str, int] = {}
    bad: list[int] = []
    with path.open("rb") as lines:
        for number, raw in enumerate(lines, start=1):
            if not raw.strip():
                continue
            where = f"{path}:{number}"
            record, problem = _json_line(raw, where)
            if not isinstance(record, dict):
                if skip_bad_lines:
                    bad.append(number)
                    continue
                problem = problem or "not a JSON object"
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


def _scored(qid: str | int, answers: tuple[str, ...], where: str) -> str:
    """The string key of a question that can be scored: one with at least one answer, and
    at most MAX_REFERENCES of at most MAX_REFERENCE_CHARS each."""
    if not answers:
        raise InputError(where, "no answers to score against (ScanQA's test split is scored "
                                "on EvalAI only)")  # fmt: skip
    if len(answers) > MAX_REFERENCES:
        raise InputError(where, f"{len(answers)} answers (at most {MAX_REFERENCES})")
    longest = max(len(a) for a in answers)
    if longest > MAX_REFERENCE_CHARS:
        raise InputError(
            where, f"an answer of {longest} characters (at most {MAX_REFERENCE_CHARS})"
        )
    return str(qid)


def scanqa_references(path: Path) -> dict[str, Reference]:
    """ScanQA (`ScanQA_v1.0_<split>.json`): every question's answers and text."""
    return {
        _scored(q.question_id, q.answers, f"{path}[{i}]"): Reference(q.answers, q.question)
        for i, q in enumerate(_nonempty(read_scanqa(path), path))
    }


def sqa3d_references(path: Path) -> dict[str, Reference]:
    """SQA3D's annotation file (`v1_balanced_sqa_annotations_<split>_scannetv2.json`)."""
    answers = read_sqa3d_annotations(path)
    return {
        _scored(qid, texts, f"{path}[{i}]"): Reference(texts)
        for i, (qid, texts) in enumerate(_nonempty(list(answers.items()), path))
    }


def msqa_references(path: Path) -> dict[str, Reference]:
    """MSQA (`msqa_<source>_<split>.json`): answers, question and type (LLM-Match's columns)."""
    refs = {}
    for i, q in enumerate(_nonempty(read_msqa(path), path)):
        where = f"{path}[{i}]"
        if column_of(q.type) is None:
            raise InputError(where, f"type {q.type!r} is none of MSQA's nine categories")
        refs[_scored(q.question_id, q.answers, where)] = Reference(q.answers, q.question, q.type)
    return refs


def _nonempty(records: list, path: Path) -> list:
    if not records:
        raise InputError(path, "no questions")
    return records


READERS = {"scanqa": scanqa_references, "sqa3d": sqa3d_references, "msqa": msqa_references}
