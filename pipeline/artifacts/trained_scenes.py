"""Which scenes a trained model saw: `train_scenes.txt` in its folder, one scene id a line.

train-splat writes it into the 3D model's folder and finetune into the LoRA adapter's, so
that `evaluate` can refuse to score a scene a model was trained on. A model adopted from the
authors' checkpoints has none: their training scenes are not published.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.core.errors import InputError
from pipeline.core.marker import MARKER
from pipeline.core.text import read_text

TRAIN_SCENES = "train_scenes.txt"


def write_trained_scenes(folder: Path, scene_ids: list[str]) -> None:
    """Record `scene_ids` (sorted, unique) in `folder` (a model folder being written)."""
    (Path(folder) / TRAIN_SCENES).write_text("".join(f"{s}\n" for s in sorted(set(scene_ids))))


def read_trained_scenes(folder: Path) -> set[str] | None:
    """The scenes recorded in model folder `folder`: none for a disabled stage's folder (no
    LoRA trained), None when it records nothing (an adopted model: unknown)."""
    if (Path(folder) / MARKER).is_file():
        return set()
    path = Path(folder) / TRAIN_SCENES
    if not path.is_file():
        return None
    return {line.strip() for line in read_text(path).splitlines() if line.strip()}


def trained_evaluated(
    evaluated: set[str], models: dict[str, Path], allow: bool
) -> int | None:
    """How many of the `evaluated` scenes a model of `models` (name -> folder) was trained on;
    None when no model records its scenes. Any is a one-line error naming the model, unless
    `allow` (`score.allow_trained_scenes`)."""
    known = {name: read_trained_scenes(folder) for name, folder in models.items()}
    overlap: set[str] = set()
    for name, scenes in known.items():
        seen = evaluated & (scenes or set())
        if seen and not allow:
            shown = ", ".join(sorted(seen)[:3]) + (" ..." if len(seen) > 3 else "")
            raise InputError(models[name], f"the {name} was trained on {len(seen)} of the "
                             f"evaluated scenes ({shown}); score.allow_trained_scenes: true "
                             "scores them anyway")  # fmt: skip
        overlap |= seen
    if all(scenes is None for scenes in known.values()):
        return None
    return len(overlap)
