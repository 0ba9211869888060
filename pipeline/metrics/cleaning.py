"""Answer normalisation before matching: LEO's `clean_answer` and the per-protocol variants.

LEO's rule (embodied-generalist `data/data_utils.py::clean_answer`, shared by MSR3D, Chat-Scene
and LLaVA-3D), rebuilt from its documented steps, in its order:
lower-case; trim and collapse spaces; delete every character outside letters, digits, comma,
apostrophe, whitespace, hyphen and colon; whole-word typo fixes; whole-word numbers to words;
a trailing digit after letters dropped; articles before a word dropped; backwards -> backward.
Two of LEO's steps can never fire after the deletion (`ç`/`’` replacements, `". "` followed by
two spaces after the collapse) and are left out.
"""

from __future__ import annotations

import re
from collections.abc import Callable

# Whole-word typo fixes, as LEO's table (`tv` becomes upper-case `TV` on both sides).
TYPOS = {
    "letf": "left",
    "let": "left",
    "tehre": "there",
    "rigth": "right",
    "rght": "right",
    "behine": "behind",
    "tv": "TV",
    "chai": "chair",
    "wasing": "washing",
    "waslked": "walked",
    "oclock": "o'clock",
}
# Whole-word numbers: 0-20 and 23 only (25 stays 25), and `none` counts as zero.
NUMBER_WORDS = (
    "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
    "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen",
    "nineteen", "twenty",
)  # fmt: skip
NUMBERS = {str(i): word for i, word in enumerate(NUMBER_WORDS)} | {
    "none": "zero",
    "23": "twenty-three",
}
ARTICLES = ("a", "an", "the")

_DISALLOWED = re.compile(r"[^a-zA-Z0-9,'\s\-:]+")


def _word(word: str) -> re.Pattern[str]:
    return re.compile(rf"\b{re.escape(word)}\b")


# Applied one after the other, as LEO's chain of substitutions (the order matters for articles:
# "the a chair" -> "the chair" -> "chair").
_RULES: list[tuple[re.Pattern[str], str]] = [
    *((_word(typo), fix) for typo, fix in TYPOS.items()),
    (re.compile(r"\bo'[ ]+clock\b"), "o'clock"),
    *((_word(number), word) for number, word in NUMBERS.items()),
    (re.compile(r"\b([a-zA-Z]+)[0-9]\b"), r"\1"),  # no1 -> no, mat2 -> mat
    *((re.compile(rf"\b{article}\b ([a-zA-Z]+)"), r"\1") for article in ARTICLES),
    (_word("backwards"), "backward"),
]


def clean_answer(text: str) -> str:
    """LEO's normalisation of one answer (prediction or ground truth)."""
    text = text.lower()
    text = re.sub(r" +$", "", text)
    text = re.sub(r"^ +", "", text)
    text = re.sub(r" {2,}", " ", text)
    text = _DISALLOWED.sub("", text)  # deleted, not replaced: "brown ." keeps its trailing space
    for pattern, replacement in _RULES:
        text = pattern.sub(replacement, text)
    return text


def clean_chatscene(text: str) -> str:
    """Chat-Scene's variant: one trailing period stripped, then LEO's cleaning.

    Chat-Scene also lower-cases the first character first; `clean_answer` lower-cases the whole
    string anyway, so that step changes nothing here.
    """
    return clean_answer(text[:-1] if text.endswith(".") else text)


def raw(text: str) -> str:
    """The ScanQA script compares raw strings."""
    return text


CLEANERS: dict[str, Callable[[str], str]] = {
    "leo": clean_answer,
    "chatscene": clean_chatscene,
    "scanqa": raw,
}
