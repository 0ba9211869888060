"""MSR3D's LLM-Match: a judge model marks each answer 1-5 against the ground truth.

The judge is any callable prompt -> reply (`pipeline.metrics.judge.load_judge` builds one from
a model). It gets the fixed grading prompt `judge_prompt.txt` filled with the question, the
answer and the ground truth; the first integer 1-5 in its reply is the mark s, worth
(s - 1) x 25 (1 -> 0 ... 5 -> 100). A reply without one is a parse failure: it is left out of
the means (a score of 0 would be a mark the judge never gave) and counted in `parse_failures` and,
per column, in `unscored`. Scores are averaged per merged MSQA column and overall (count-weighted),
as MSR3D's tables; a mean over no scored item is None.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import re
from collections.abc import Callable, Sequence
from pathlib import Path

from pipeline.core.progress import track

PROMPT_PATH = Path(__file__).with_name("judge_prompt.txt")
PLACEHOLDERS = ("question", "answer", "ground_truth")

COLUMNS = ("Counting", "Existence", "Attributes", "Spatial", "Navigation", "Others")
# MSQA's nine categories -> the merged table columns; a type belongs to the first category that
# is a substring of its lower-cased text (MSR3D `evaluator/evaluate_msqa.py`).
CATEGORY_COLUMN = {
    "counting": "Counting",
    "existence": "Existence",
    "attribute": "Attributes",
    "description": "Attributes",
    "spatial relationship": "Spatial",
    "refer": "Spatial",
    "navigation": "Navigation",
    "affordance": "Others",
    "room type": "Others",
}
Judge = Callable[[str], str]


@dataclasses.dataclass(frozen=True)
class Item:
    """One answer to grade."""

    question: str
    answer: str
    ground_truth: str
    type: str


def column_of(qtype: str) -> str | None:
    """The merged column of an MSQA type string, None if it names none of the nine categories."""
    text = qtype.lower()
    return next((col for cat, col in CATEGORY_COLUMN.items() if cat in text), None)


@functools.cache
def prompt_template() -> str:
    return PROMPT_PATH.read_text(encoding="utf-8")


def prompt_sha256() -> str:
    """Identity of the grading prompt, recorded with the scores."""
    return hashlib.sha256(prompt_template().encode()).hexdigest()


def judge_prompt(question: str, answer: str, ground_truth: str) -> str:
    """The grading prompt for one item (one pass, so braces in the texts are left alone)."""
    values = {"question": question, "answer": answer, "ground_truth": ground_truth}
    pattern = r"\{(" + "|".join(PLACEHOLDERS) + r")\}"
    return re.sub(pattern, lambda m: values[m.group(1)], prompt_template())


def parse_mark(reply: str) -> int | None:
    """The first integer in 1..5 of the reply (a whole run of digits), or None."""
    return next((int(d) for d in re.findall(r"\d+", reply) if 1 <= int(d) <= 5), None)


def mark_score(mark: int) -> float:
    """MSR3D's per-item value: (s - 1) x 25."""
    return (mark - 1) * 25.0


def _mean(values: Sequence[float]) -> float | None:
    return sum(values) / len(values) if values else None


def aggregate(
    columns: Sequence[str], scores: Sequence[float | None]
) -> dict[str, float | None]:
    """Mean score per merged column and `Overall` over all items, each over the scored items
    only (None = unscored, left out); None where no item is scored."""
    pairs = [(c, s) for c, s in zip(columns, scores, strict=True) if s is not None]
    means = {column: _mean([s for c, s in pairs if c == column]) for column in COLUMNS}
    return means | {"Overall": _mean([s for _, s in pairs])}


def llm_match(items: Sequence[Item], judge: Judge) -> dict:
    """Grade every item with `judge`; the merged-column means over the scored items, the items
    per column, the unscored ones per column and in all (`parse_failures`)."""
    columns: list[str] = []
    scores: list[float | None] = []
    for item in track(items, "LLM-Match"):
        column = column_of(item.type)
        if column is None:
            raise ValueError(f"type {item.type!r} is none of MSQA's nine categories")
        mark = parse_mark(judge(judge_prompt(item.question, item.answer, item.ground_truth)))
        columns.append(column)
        scores.append(None if mark is None else mark_score(mark))
    unscored = [c for c, s in zip(columns, scores, strict=True) if s is None]
    return {
        "LLM-Match": aggregate(columns, scores),
        "counts": {column: columns.count(column) for column in COLUMNS},
        "unscored": {column: unscored.count(column) for column in COLUMNS},
        "parse_failures": len(unscored),
    }
