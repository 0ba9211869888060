"""What a real run reads from the user, named by the params that point at it.

The top-level `scenes_root`, `qa_root` and `splits_root` of params.yaml are the folders of
the user's ScanNet scans, benchmark files and ScanNet split files; `extract_tokens.model`,
`answer.model` and `score.judge` are local model directories. The demo points the roots at
the outputs of `synth` and the models at the shipped `models/tiny-llava-ov-2d`; a real
profile at the user's own folders, which no stage ever writes. `synth`, when disabled,
checks here that the user's folders are there, so a missing one stops `dvc repro` at once
with a line naming its param.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pipeline.artifacts.scene_files import scene_path, scene_paths
from pipeline.artifacts.splits import read_split
from pipeline.core.errors import InputError
from pipeline.core.params import param, read_yaml, type_ok

# param -> what the folder must hold (for the one-line error).
ROOTS = {
    "scenes_root": "a folder of scene folders in the ScanNet export layout",
    "qa_root": "a folder of the benchmark files (ScanQA, SQA3D, MSQA)",
    "splits_root": "a folder holding ScanNet's scannetv2_<split>.txt split files",
}
MODEL_KEYS = ("extract_tokens.model", "answer.model", "score.judge")
MISSING = ("error", "skip")


@dataclasses.dataclass
class DataRoots:
    """The top-level folders of params.yaml a run reads its scenes, questions and splits from."""

    scenes_root: str = "data/synth/scenes"
    qa_root: str = "data/synth/qa"
    splits_root: str = "data/synth/splits"


def check_roots(roots: DataRoots, params_file: Path) -> None:
    """A one-line error naming the param of the first root that is not a folder."""
    for key, what in ROOTS.items():
        value = getattr(roots, key)
        if not Path(value).is_dir():
            raise InputError(params_file, f"{key}: no folder {value} ({what})")


def param_value(data: dict, key: str, params_file: Path) -> str:
    """`section.name` of a params mapping as a string; missing or not a string is an error."""
    section, name = key.split(".")
    value = (data.get(section) or {}).get(name) if isinstance(data.get(section), dict) else None
    if not type_ok(str, value):
        raise InputError(params_file, f"{key} must be a model directory, not {value!r}")
    return value


def check_model_dirs(params_file: Path) -> list[str]:
    """The model directories the params name (`MODEL_KEYS`); a one-line error naming the param
    of the first that is not a Hugging Face model directory."""
    data = read_yaml(params_file)
    found = []
    for key in MODEL_KEYS:
        value = param_value(data, key, params_file)
        if not (Path(value) / "config.json").is_file():
            raise InputError(
                params_file, f"{key}: no model directory {value} (a local copy with config.json)"
            )
        found.append(value)
    return found


@dataclasses.dataclass
class SceneSelection:
    """The `scenes` section: which scene folders of `scenes_root` a run processes."""

    # The scenes listed in `<splits_root>/scannetv2_<split>.txt` for each split; [] = every
    # scene folder of scenes_root.
    splits: list[str] = param(factory=lambda: ["train", "val"])
    missing: str = param("error", choices=MISSING)  # a listed scene not in scenes_root


def split_file(splits_root: Path | str, split: str) -> Path:
    """ScanNet's split file of `split`: `<splits_root>/scannetv2_<split>.txt`."""
    return Path(splits_root) / f"scannetv2_{split}.txt"


def selected_scenes(
    selection: SceneSelection, scenes_root: Path, splits_root: Path | None
) -> tuple[dict[str, Path], list[str]]:
    """(scene id -> folder, sorted; the listed scenes absent from `scenes_root`, sorted).

    Without `splits_root` or with no `splits`, every scene folder of `scenes_root`. A listed
    scene that is absent is a one-line error naming it, unless `missing` is `skip`.
    """
    if splits_root is None or not selection.splits:
        return scene_paths(scenes_root, "", "scene folder"), []
    if not Path(scenes_root).is_dir():
        raise InputError(scenes_root, "folder of scene folders not found")
    listed: dict[str, Path] = {}
    for split in selection.splits:
        path = split_file(splits_root, split)
        for scene in read_split(path):
            listed.setdefault(scene, path)
    found, absent = {}, []
    for scene, listing in sorted(listed.items()):
        folder = scene_path(scenes_root, scene, "")
        if folder.is_dir():
            found[scene] = folder
        elif selection.missing == "error":
            raise InputError(folder, f"scene listed in {listing} not found (scenes.missing: "
                                     "skip leaves such scenes out)")  # fmt: skip
        else:
            absent.append(scene)
    if not found:
        raise InputError(scenes_root, "none of the scenes the split files list is here")
    return found, absent


def keep_present(scene_ids: list[str], folder: Path, listing: Path, stage: str) -> list[str]:
    """The scenes of `scene_ids` (read from `listing`) with a `<scene>.zarr` store in
    `folder`, the others counted in one printed line (`scenes.missing: skip`); all of them
    when none is there, so that the reader's error names them."""
    from pipeline.core.progress import console

    present = [s for s in scene_ids if (Path(folder) / f"{s}.zarr").is_dir()]
    if len(present) < len(scene_ids):
        left_out = len(scene_ids) - len(present)
        console.print(f"{stage}: {left_out} scene(s) of {listing} have no store in {folder}, "
                      "left out (scenes.missing: skip)", highlight=False)  # fmt: skip
    return present or scene_ids
