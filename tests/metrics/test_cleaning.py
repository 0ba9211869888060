"""Each rule of LEO's answer cleaning on hand cases, and the Chat-Scene / ScanQA variants."""

from __future__ import annotations

import pytest

from pipeline.metrics.cleaning import CLEANERS, NUMBERS, TYPOS, clean_answer, clean_chatscene


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        # lower-case
        ("Brown", "brown"),
        # trim and collapse runs of spaces
        ("  dark   brown  ", "dark brown"),
        # drop every character but letters, digits, comma, apostrophe, whitespace, - and :
        ("Brown.", "brown"),
        ("yes!", "yes"),
        ("(left) / right?", "left  right"),
        ('"café"', "caf"),
        ("t-shirt, it's 3:30", "t-shirt, it's three:30"),
        # deleted after the trim: the space before a dropped period stays
        ("brown .", "brown "),
    ],
)
def test_case_spaces_and_characters(text: str, expected: str):
    assert clean_answer(text) == expected


@pytest.mark.parametrize(("typo", "fix"), sorted(TYPOS.items()))
def test_every_typo_is_fixed_as_a_whole_word(typo: str, fix: str):
    assert clean_answer(f"to the {typo} of it") == f"to {fix} of it"
    assert clean_answer(f"{typo}x") == f"{typo}x"


def test_typo_table_details():
    assert clean_answer("The TV") == "TV"  # upper-case TV, and then the article goes
    assert clean_answer("at 3 o' clock") == "at three o'clock"
    assert clean_answer("letter chairs") == "letter chairs"


@pytest.mark.parametrize(("number", "word"), sorted(NUMBERS.items()))
def test_every_number_becomes_a_word(number: str, word: str):
    assert clean_answer(f"{number} chairs") == f"{word} chairs"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("21", "21"),
        ("25 books", "25 books"),
        ("2.5", "25"),  # the period is deleted first
        ("1,000", "one,000"),
        ("10 brown chairs", "ten brown chairs"),
        ("1st", "1st"),
    ],
)
def test_numbers_only_as_whole_words_in_the_table(text: str, expected: str):
    assert clean_answer(text) == expected


@pytest.mark.parametrize(
    ("text", "expected"),
    [("no1", "no"), ("mat2", "mat"), ("abc12", "abc12"), ("2b", "2b")],
)
def test_one_trailing_digit_after_letters_is_dropped(text: str, expected: str):
    assert clean_answer(text) == expected


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("the chair", "chair"),
        ("a lamp", "lamp"),
        ("an apple", "apple"),
        ("on the left of the bed", "on left of bed"),
        ("a", "a"),
        ("the 2 chairs", "two chairs"),  # numbers become words first
        ("the a chair", "chair"),  # articles one after the other: a, an, the
        ("banana", "banana"),
    ],
)
def test_articles_before_a_word_are_dropped(text: str, expected: str):
    assert clean_answer(text) == expected


def test_backwards():
    assert clean_answer("Walk backwards") == "walk backward"


def test_chatscene_strips_one_trailing_period_first():
    assert clean_chatscene("Brown.") == "brown"
    assert clean_chatscene("brown .") == "brown"  # LEO alone keeps "brown "
    assert clean_chatscene("A chair..") == "chair"


def test_scanqa_protocol_compares_raw_strings():
    assert CLEANERS["scanqa"]("Brown.") == "Brown."
