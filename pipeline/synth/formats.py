"""QA records in the exact shapes of ScanQA, SQA3D (balanced v1) and MSQA annotation files.

Which templates each benchmark gets: ScanQA (no agent) colour, counting, existence, stacks
and "next to"; SQA3D the situated templates plus counting; MSQA all nine of its types.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.synth import questions as q
from pipeline.synth import relations
from pipeline.synth.relations import Situation
from pipeline.synth.scene_graph import Scene

SQA3D_INFO = {
    "description": "Synthetic SplatTalk rooms in the layout of SQA3D v1.0 (balanced).",
    "url": "",
    "version": "1.0",
    "year": 2025,
    "contributor": "SplatTalk synth stage",
    "date_created": "",  # left empty: no timestamps, so reruns are byte-identical
}
SQA3D_LICENSE = {
    "url": "http://creativecommons.org/licenses/by/4.0/",
    "name": "Creative Commons Attribution 4.0 International License",
}
SPLIT_CODE = {"train": 1, "val": 2}  # leading digit of SQA3D integer question ids


def _kind(qa: q.QA) -> str:
    return qa.kind


def _pair_kind(pair: tuple[Situation, q.QA]) -> str:
    return pair[1].kind


def scanqa_records(scene: Scene, split: str, rng: np.random.Generator, k: int) -> list[dict]:
    """ScanQA records; question_id `{split}-{scene id without _00}-{n}` as in the real files."""
    style = q.SCANQA
    qas = [
        *q.color_qas(scene, style),
        *q.count_qas(scene, style, rng),
        *q.exist_qas(scene, rng),
        *q.stack_qas(scene, style),
        *q.next_to_qas(scene, style),
    ]
    stem = scene.scene_id.split("_")[0]
    return [
        {
            "answers": list(qa.answers),
            "object_ids": [o.id for o in qa.objects],
            "object_names": [o.label for o in qa.objects],
            "question": qa.question,
            "question_id": f"{split}-{stem}-{n}",
            "scene_id": scene.scene_id,
        }
        for n, qa in enumerate(q.pick(qas, k, rng, _kind))
    ]


def _situated(scene: Scene, style: q.Style, sit: Situation) -> list[q.QA]:
    return [
        *q.facing_color_qas(scene, style, sit),
        *q.side_qas(scene, style, sit),
        *q.behind_count_qas(scene, style, sit),
        *q.closer_qas(scene, style, sit),
        *q.anchor_top_qas(scene, style, sit),
        *q.turn_qas(scene, style, sit),
    ]


def _pairs(
    scene: Scene, style: q.Style, sits: list[Situation], unsituated: list[q.QA]
) -> list[tuple[Situation, q.QA]]:
    """Each situation with its own situated QAs; the situation-free QAs dealt out round-robin."""
    if not sits:
        return []
    pairs = [(sit, qa) for sit in sits for qa in _situated(scene, style, sit)]
    pairs += [(sits[i % len(sits)], qa) for i, qa in enumerate(unsituated)]
    return pairs


def _sqa3d_situation(scene: Scene, sit: Situation) -> tuple[str, list[str]]:
    """The situation text and two paraphrases; the target goes by its shortest unique name."""
    anchor = f"the {sit.anchor.color} {sit.anchor.label}"
    target = q.SQA3D.refer(scene, sit.target)
    return (
        f"I am standing by {anchor} facing {target}.",
        [
            f"{anchor[0].upper()}{anchor[1:]} is right beside me and {target} is in front of me.",
            f"I stopped next to {anchor} and looked at {target}.",
        ],
    )


def sqa3d_records(
    scene: Scene,
    scene_index: int,
    split: str,
    sits: list[Situation],
    rng: np.random.Generator,
    k: int,
) -> tuple[list[dict], list[dict]]:
    """SQA3D question and annotation records (joined on integer question_id)."""
    style = q.SQA3D
    pairs = _pairs(scene, style, sits, list(q.count_qas(scene, style, rng)))
    questions, annotations = [], []
    for n, (sit, qa) in enumerate(q.pick(pairs, k, rng, _pair_kind)):
        qid = SPLIT_CODE[split] * 10**8 + scene_index * 10**4 + n
        text, alternatives = _sqa3d_situation(scene, sit)
        questions.append(
            {
                "scene_id": scene.scene_id,
                "situation": text,
                "alternative_situation": alternatives,
                "question": qa.question,
                "question_id": qid,
            }
        )
        half = sit.yaw / 2  # rotation about +z taking +x to the facing direction
        annotations.append(
            {
                "scene_id": scene.scene_id,
                "question_type": "N/A",
                "answer_type": "other",
                "question_id": qid,
                "answers": [{"answer": qa.answers[0], "answer_confidence": "yes", "answer_id": 1}],
                "position": {"x": sit.position[0], "y": sit.position[1], "z": 0.0},
                "rotation": {
                    "_x": 0.0,
                    "_y": 0.0,
                    "_z": round(math.sin(half), 6),
                    "_w": round(math.cos(half), 6),
                },
            }
        )
    return questions, annotations


def sqa3d_files(questions: list[dict], annotations: list[dict]) -> tuple[dict, dict]:
    """The two SQA3D files with their real wrapper keys."""
    wrapper = {
        "info": SQA3D_INFO,
        "license": SQA3D_LICENSE,
        "data_type": "scannet",
        "data_subtype": "v2",
    }
    return (
        {**wrapper, "task_type": "Situated question answering", "questions": questions},
        {**wrapper, "annotations": annotations},
    )


def _msqa_situation(scene: Scene, sit: Situation) -> str:
    text = (
        f"I am standing by the {sit.anchor.color} {q.placeholder(sit.anchor)}, "
        f"facing the {q.placeholder(sit.target)}."
    )
    for hour in (3, 9):  # mention what is clearly at my right / left, if anything
        if obj := relations.only_object_at(scene, sit, hour):
            text += f" There is a {obj.color} {q.placeholder(obj)} at my {hour} o'clock."
    return text


def msqa_records(
    scene: Scene, sits: list[Situation], rng: np.random.Generator, k: int
) -> list[dict]:
    """MSQA records without `index` (numbered per file by the caller)."""
    style = q.MSQA
    unsituated = [
        *q.color_qas(scene, style),
        *q.count_qas(scene, style, rng),
        *q.exist_qas(scene, rng),
        *q.stack_qas(scene, style),
        *q.next_to_qas(scene, style),
        *q.affordance_qas(scene),
        *q.description_qas(scene, style),
        *q.room_type_qas(scene),
    ]
    pairs = _pairs(scene, style, sits, unsituated)
    pairs += [(sit, qa) for sit in sits for qa in q.clock_qas(scene, sit)]
    return [
        {
            "scan_id": scene.scene_id,
            "situation": _msqa_situation(scene, sit),
            "question": qa.question,
            "answers": list(qa.answers),
            "location": [sit.position[0], sit.position[1], 0.0],
            "orientation": [sit.facing[0], sit.facing[1], 0.0],
            "type": qa.kind,
        }
        for sit, qa in q.pick(pairs, k, rng, _pair_kind)
    ]
