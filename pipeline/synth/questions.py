"""Question templates over a scene graph; every answer is computed from the graph and unambiguous.

Templates are written once and phrased per benchmark through a `Style`: how an object is
referred to (ScanQA / SQA3D: a unique noun phrase, MSQA: a `<label-id-IMG>` placeholder) and
how numbers are spelled (ScanQA: digits, as in its real answers; SQA3D and MSQA: words, as in
SQA3D's answers and MSQA's answer cleaning). Each QA carries an MSQA-style `kind`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from pipeline.synth import relations
from pipeline.synth.catalog import KIND_BY_LABEL, KINDS, PALETTE
from pipeline.synth.relations import Situation
from pipeline.synth.scene_graph import Scene, SceneObject

NUMBER_WORDS = (
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
    "sixteen",
)
CLOSER_MARGIN = 0.6  # metres by which one object must be nearer for "which is closer"
TURN_BACK = 160.0  # degrees beyond which the way to turn is "back"
T = TypeVar("T")

AFFORDANCES = {
    "sleep on": "bed",
    "throw trash into": "trash can",
    "turn on for light": "lamp",
    "play catch with": "ball",
    "store clothes in": "cabinet",
}


@dataclass(frozen=True)
class QA:
    kind: str  # one of MSQA's nine types
    question: str
    answers: tuple[str, ...]  # first = the canonical answer
    objects: tuple[SceneObject, ...]  # the objects the question is about (ScanQA object_ids)


@dataclass(frozen=True)
class Style:
    """How one benchmark refers to objects and writes numbers."""

    refer: Callable[[Scene, SceneObject], str | None]  # "the red chair" / "the <chair-3-IMG>"
    refer_plain: Callable[[Scene, SceneObject], str | None]  # a reference that names no colour
    number: Callable[[int], str]


def _by_name(scene: Scene, obj: SceneObject) -> str | None:
    phrase = relations.name(scene, obj)
    return None if phrase is None else f"the {phrase}"


def _by_label(scene: Scene, obj: SceneObject) -> str | None:
    return f"the {obj.label}" if relations.has_unique_label(scene, obj) else None


def placeholder(obj: SceneObject) -> str:
    return f"<{obj.label}-{obj.id}-IMG>"


def _by_placeholder(scene: Scene, obj: SceneObject) -> str:
    return f"the {placeholder(obj)}"


def number_word(n: int) -> str:
    return NUMBER_WORDS[n]


SCANQA = Style(refer=_by_name, refer_plain=_by_label, number=str)
SQA3D = Style(refer=_by_name, refer_plain=_by_label, number=number_word)
MSQA = Style(refer=_by_placeholder, refer_plain=_by_placeholder, number=number_word)


def _a(word: str) -> str:
    """The indefinite article for `word` ("an orange ...", "a red ...")."""
    return "an" if word[0] in "aeiou" else "a"


def _object_answers(obj: SceneObject) -> tuple[str, ...]:
    return obj.label, f"{obj.color} {obj.label}"


# Scene-level templates -----------------------------------------------------------------------


def color_qas(scene: Scene, style: Style) -> Iterator[QA]:
    """The colour of each object that can be named without saying its colour."""
    for obj in scene.objects:
        if ref := style.refer_plain(scene, obj):
            yield QA("attribute", f"What color is {ref}?", (obj.color,), (obj,))


def count_qas(scene: Scene, style: Style, rng: np.random.Generator) -> Iterator[QA]:
    """Every present label, plus one absent label (answer zero)."""
    counts = relations.label_counts(scene)
    absent = [kind.label for kind in KINDS if not counts[kind.label]]
    asked = sorted(counts) + ([absent[int(rng.integers(len(absent)))]] if absent else [])
    for label in asked:
        plural = KIND_BY_LABEL[label].plural
        objs = tuple(o for o in scene.objects if o.label == label)
        yield QA(
            "counting", f"How many {plural} are in the room?", (style.number(len(objs)),), objs
        )


def exist_qas(scene: Scene, rng: np.random.Generator) -> Iterator[QA]:
    """Each present colour+label pair (yes), and per label one colour it does not come in (no)."""
    for label in sorted(relations.label_counts(scene)):
        objs = [o for o in scene.objects if o.label == label]
        colors = sorted({o.color for o in objs})
        for color in colors:
            yield QA(
                "existence",
                f"Is there {_a(color)} {color} {label} in the room?",
                ("yes",),
                tuple(o for o in objs if o.color == color),
            )
        missing = [c for c in PALETTE if c not in colors]
        color = missing[int(rng.integers(len(missing)))]
        yield QA("existence", f"Is there {_a(color)} {color} {label} in the room?", ("no",), ())


def stack_qas(scene: Scene, style: Style) -> Iterator[QA]:
    """ "What is on top of X" and "What is X standing on" for every stack."""
    for small in scene.objects:
        support = relations.support_of(scene, small)
        if support is None:
            continue
        if ref := style.refer(scene, support):
            yield QA(
                "spatial relationship",
                f"What is on top of {ref}?",
                _object_answers(small),
                (support, small),
            )
        if ref := style.refer(scene, small):
            yield QA(
                "spatial relationship",
                f"What is {ref} standing on?",
                _object_answers(support),
                (small, support),
            )


def next_to_qas(scene: Scene, style: Style) -> Iterator[QA]:
    """What stands next to X, where one label is clearly nearest (`relations.next_to_label`)."""
    for obj in scene.objects:
        ref, label = style.refer(scene, obj), relations.next_to_label(scene, obj)
        if ref and label:
            yield QA("spatial relationship", f"What is next to {ref}?", (label,), (obj,))


def affordance_qas(scene: Scene) -> Iterator[QA]:
    """Which object serves a purpose, for purposes only one label in the catalog serves."""
    counts = relations.label_counts(scene)
    for verb, label in AFFORDANCES.items():
        if counts[label]:
            objs = tuple(o for o in scene.objects if o.label == label)
            yield QA("affordance", f"Which object in this room can I {verb}?", (label,), objs)


def description_qas(scene: Scene, style: Style) -> Iterator[QA]:
    for obj in scene.objects:
        text = f"{_a(obj.color)} {obj.color} {obj.label}"
        if support := relations.support_of(scene, obj):
            text += f" on the {support.label}"
        if top := relations.stacked_on(scene, obj):
            text += f" with {_a(top.label)} {top.label} on it"
        if ref := style.refer(scene, obj):
            yield QA("description", f"Describe {ref}.", (text,), (obj,))


def room_type_qas(scene: Scene) -> Iterator[QA]:
    yield QA("room type", "What type of room is this?", (relations.room_type(scene),), ())


# Situated templates (the agent of a Situation) -----------------------------------------------


def facing_color_qas(scene: Scene, style: Style, sit: Situation) -> Iterator[QA]:
    if ref := style.refer_plain(scene, sit.target):
        yield QA(
            "attribute", f"What color is {ref} in front of me?", (sit.target.color,), (sit.target,)
        )


def side_qas(scene: Scene, style: Style, sit: Situation) -> Iterator[QA]:
    """Left or right of the agent, for objects clearly to one side (not the anchor beside it)."""
    for obj in scene.objects:
        ref, where = style.refer(scene, obj), relations.side(sit, obj)
        if ref and where and obj.id != sit.anchor.id:
            yield QA(
                "spatial relationship", f"Is {ref} on my left or on my right?", (where,), (obj,)
            )


def behind_count_qas(scene: Scene, style: Style, sit: Situation) -> Iterator[QA]:
    """How many of a label are behind the agent, when none is near the 90-degree boundary."""
    for label in sorted(relations.label_counts(scene)):
        n = relations.count_behind(scene, sit, label)
        if n is not None:
            objs = tuple(o for o in scene.objects if o.label == label)
            yield QA(
                "counting",
                f"How many {KIND_BY_LABEL[label].plural} are behind me?",
                (style.number(n),),
                objs,
            )


def closer_qas(scene: Scene, style: Style, sit: Situation) -> Iterator[QA]:
    """Between two nameable objects, when one is clearly nearer; the answer is its name."""
    for a, b in itertools.combinations(scene.objects, 2):
        ref_a, ref_b = style.refer(scene, a), style.refer(scene, b)
        name_a, name_b = relations.name(scene, a), relations.name(scene, b)
        da, db = sit.distance(a), sit.distance(b)
        if ref_a and ref_b and name_a and name_b and abs(da - db) >= CLOSER_MARGIN:
            yield QA(
                "spatial relationship",
                f"Which is closer to me, {ref_a} or {ref_b}?",
                (name_a if da < db else name_b,),
                (a, b),
            )


def anchor_top_qas(scene: Scene, style: Style, sit: Situation) -> Iterator[QA]:
    top, ref = relations.stacked_on(scene, sit.anchor), style.refer(scene, sit.anchor)
    if top and ref:
        yield QA(
            "spatial relationship",
            f"What is on top of {ref} next to me?",
            _object_answers(top),
            (sit.anchor, top),
        )


def turn_qas(scene: Scene, style: Style, sit: Situation) -> Iterator[QA]:
    """Which way to turn to face an object: left / right (clearly to one side) or back."""
    for obj in scene.objects:
        ref = style.refer(scene, obj)
        bearing = sit.bearing(obj.center)
        way = "back" if abs(bearing) >= TURN_BACK else relations.side(sit, obj)
        if ref and way and obj.id != sit.anchor.id:
            yield QA("navigation", f"Which way should I turn to face {ref}?", (way,), (obj,))


def clock_qas(scene: Scene, sit: Situation) -> Iterator[QA]:
    """What is at my N o'clock, for hours with exactly one object clearly in that direction."""
    for hour in range(1, 13):
        if obj := relations.only_object_at(scene, sit, hour):
            yield QA("refer", f"What is the object at my {hour} o'clock?", (obj.label,), (obj,))


def pick(items: list[T], k: int, rng: np.random.Generator, kind: Callable[[T], str]) -> list[T]:
    """Up to `k` items balanced across kinds: shuffle within each kind, then deal round-robin."""
    groups: dict[str, list[T]] = {}
    for item in items:
        groups.setdefault(kind(item), []).append(item)
    for group in groups.values():
        rng.shuffle(group)
    dealt = [
        item for row in itertools.zip_longest(*groups.values()) for item in row if item is not None
    ]
    return dealt[:k]
