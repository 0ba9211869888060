"""LEO's sequential matcher against Chat-Scene's "prediction in answers" EM, and ScanQA's."""

from __future__ import annotations

from pipeline.metrics.matching import MATCHERS, chatscene_match, refined_match, scanqa_match
from pipeline.metrics.score import exact_match


def test_the_matchers_differ_when_an_earlier_answer_contains_the_prediction():
    answers = ["dark brown", "brown"]
    assert refined_match("brown", answers) == (False, True)
    assert chatscene_match("brown", answers) == (True, True)
    assert MATCHERS["leo"] is refined_match


def test_refined_match_is_containment_either_way_without_whitespace():
    assert refined_match("chair", ["chairs"]) == (False, True)
    assert refined_match("left side of bed", ["left"]) == (False, True)
    assert refined_match("kitchen cabinets", ["kitchencabinets"]) == (False, True)
    assert refined_match("brown", ["brown", "dark brown"]) == (True, True)
    assert refined_match("white", ["black", "grey"]) == (False, False)


def test_an_empty_prediction_is_refined_correct_as_in_leo():
    assert refined_match("", ["brown"]) == (False, True)


def test_scanqa_has_no_refined_match():
    assert scanqa_match("Brown.", ["brown"]) == (False, None)
    assert scanqa_match("brown", ["dark brown", "brown"]) == (True, None)


def test_exact_match_rates_per_protocol():
    predictions = ["Brown.", "the chair", "white"]
    answers = [["dark brown", "brown"], ["chair", "chairs"], ["black"]]
    assert exact_match(predictions, answers, "leo") == {"EM@1": 100 / 3, "EM@1-R": 200 / 3}
    assert exact_match(predictions, answers, "chatscene") == {"EM@1": 200 / 3, "EM@1-R": 200 / 3}
    assert exact_match(predictions, answers, "scanqa") == {"EM@1": 0.0, "EM@1-R": None}
