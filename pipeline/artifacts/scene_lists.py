"""The list of scenes a model is trained on: a ScanNet split file or a benchmark's questions.

The paper trains its 3D model on ScanQA's training scenes; the authors' own list is not
published, so the paper profile names ScanQA's training question file and the scenes its
questions are about are the list. The demo names its ScanNet-format training split.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.artifacts.qa import read_scanqa
from pipeline.artifacts.splits import read_split
from pipeline.core.errors import InputError


def read_scene_list(path: Path | str) -> list[str]:
    """The scenes a scene list names, sorted and unique: a ScanNet split file (`.txt`, one id
    a line) or a ScanQA-format question file (`.json`: the scenes of its questions)."""
    path = Path(path)
    if path.suffix == ".json":
        scenes = sorted({q.scene_id for q in read_scanqa(path)})
        if not scenes:
            raise InputError(path, "question file names no scenes")
        return scenes
    return sorted(set(read_split(path)))
