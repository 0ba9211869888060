"""Exact-match rules: EM@1 and refined EM@1-R of one (cleaned) prediction against its answers.

Each returns `(em, em_refined)`; `em_refined` is None where the protocol defines no refined
match (the ScanQA script).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

Match = tuple[bool, bool | None]


def _squeeze(text: str) -> str:
    return "".join(text.split())


def refined_match(prediction: str, answers: Sequence[str]) -> tuple[bool, bool]:
    """LEO's `answer_match`: answers in order, the first that matches either way decides.

    Equal: EM and EM-R. Else, with whitespace removed, either string containing the other:
    EM-R only. So `brown` vs `["dark brown", "brown"]` is (False, True), and an empty
    prediction is always EM-R correct (it is contained in every answer).
    """
    pred = _squeeze(prediction)
    for answer in answers:
        if prediction == answer:
            return True, True
        ans = _squeeze(answer)
        if pred in ans or ans in pred:
            return False, True
    return False, False


def chatscene_match(prediction: str, answers: Sequence[str]) -> Match:
    """Chat-Scene / LLaVA-3D: EM when the prediction equals any answer (tested before
    containment); EM-R as LEO's."""
    return prediction in answers, refined_match(prediction, answers)[1]


def scanqa_match(prediction: str, answers: Sequence[str]) -> Match:
    """ScanQA's `scripts/score.py`: the top-1 answer is one of the answers; no refined match."""
    return prediction in answers, None


MATCHERS: dict[str, Callable[[str, Sequence[str]], Match]] = {
    "leo": refined_match,
    "chatscene": chatscene_match,
    "scanqa": scanqa_match,
}
