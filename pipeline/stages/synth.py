"""The `synth` stage: render every scene, then write the QA files and the split lists.

The DAG's `synth` writes one folder, `data/synth/` (`scenes/`, `qa/`, `splits/`), which the
demo profile's `scenes_root`, `qa_root` and `splits_root` point into. In a real profile
(`enabled: false`) it checks that the user's roots are folders and that the model
directories the params name (`extract_tokens.model`, `answer.model`, `score.judge`) are
there, and writes only `disabled.json`: a missing one stops `dvc repro` before any work.
The QA files carry the names the benchmarks ship (`artifacts.qa`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.artifacts.qa import dataset_paths
from pipeline.artifacts.user_data import DataRoots, check_model_dirs, check_roots
from pipeline.core.atomic import atomic_path
from pipeline.core.marker import write_disabled
from pipeline.core.ownership import DISABLED, FRESH, either, folder_of
from pipeline.core.params import check
from pipeline.core.progress import StageTimer, console, track
from pipeline.synth import formats
from pipeline.synth.files import json_text
from pipeline.synth.params import SynthParams
from pipeline.synth.relations import situations
from pipeline.synth.scannet_writer import Camera, write_scene
from pipeline.synth.scene_graph import Scene, generate_scene
from pipeline.synth.trajectory import intrinsics, sweep

SCENES_FOLDER = folder_of("a folder of synthetic scenes", ["synth*_00"])
SYNTH_FOLDER = folder_of("the demo's synthetic data", ["scenes", "qa", "splits"])

SPLITS = ("train", "val")
# Independent random streams per scene, so changing one concern leaves the others' draws alone.
LAYOUT, CAMERAS, QUESTIONS = 0, 1, 2


def scene_id(index: int) -> str:
    """A clearly synthetic id in ScanNet's shape (`scene0000_00` -> `synth0000_00`)."""
    return f"synth{index:04d}_00"


def scene_rng(seed: int, index: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, index, stream])


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path, FRESH) as tmp:
        tmp.write_text(text)


def _write_qa(
    params: SynthParams, split: str, scenes: list[tuple[int, Scene]], qa_out: Path
) -> int:
    """The four QA files of one split; returns how many questions they hold."""
    k = params.questions_per_scene
    scanqa, sqa_questions, sqa_annotations, msqa = [], [], [], []
    for index, scene in scenes:
        rng = scene_rng(params.seed, index, QUESTIONS)
        sits = situations(scene, rng, params.situations_per_scene)
        scanqa += formats.scanqa_records(scene, split, rng, k)
        questions, annotations = formats.sqa3d_records(scene, index, split, sits, rng, k)
        sqa_questions += questions
        sqa_annotations += annotations
        msqa += formats.msqa_records(scene, sits, rng, k)
    for n, record in enumerate(msqa):
        record["index"] = n
    question_file, annotation_file = formats.sqa3d_files(sqa_questions, sqa_annotations)
    contents = {"scanqa": [scanqa], "sqa3d": [question_file, annotation_file], "msqa": [msqa]}
    for dataset, docs in contents.items():
        for path, doc in zip(dataset_paths(dataset, qa_out, split), docs, strict=True):
            _write_text(path, json_text(doc))
    return len(scanqa) + len(sqa_questions) + len(msqa)


def run(params: SynthParams, scenes_out: Path, qa_out: Path, splits_out: Path) -> None:
    """Write `scenes_out/<scene>/` (ScanNet layout), `qa_out/*.json` and `splits_out/*.txt`.

    `scenes_out` is replaced as a whole, so no scene of an earlier, larger run survives.
    """
    check(params, "synth params")
    timer = StageTimer("synth", "scenes")
    counts = {"train": params.n_train_scenes, "val": params.n_val_scenes}
    indices = {
        "train": range(counts["train"]),
        "val": range(counts["train"], counts["train"] + counts["val"]),
    }
    color = Camera(
        intrinsics(params.fov_deg, params.color_width, params.color_height),
        params.color_width,
        params.color_height,
    )
    depth = Camera(
        intrinsics(params.fov_deg, params.depth_width, params.depth_height),
        params.depth_width,
        params.depth_height,
    )
    scenes: dict[str, list[tuple[int, Scene]]] = {split: [] for split in SPLITS}
    with atomic_path(scenes_out, SCENES_FOLDER) as tmp:
        tmp.mkdir()
        jobs = [(split, index) for split in SPLITS for index in indices[split]]
        for split, index in track(jobs, "synth: rendering scenes"):
            scene = generate_scene(
                scene_id(index),
                scene_rng(params.seed, index, LAYOUT),
                (params.room_size_min, params.room_size_max),
                (params.room_height_min, params.room_height_max),
                (params.objects_min, params.objects_max),
                params.stack_probability,
            )
            poses = sweep(
                scene,
                scene_rng(params.seed, index, CAMERAS),
                params.frames_per_scene,
                (params.camera_height_min, params.camera_height_max),
            )
            write_scene(tmp / scene.scene_id, scene, poses, color, depth, params.jpeg_quality)
            scenes[split].append((index, scene))
    n_questions = sum(_write_qa(params, split, scenes[split], qa_out) for split in SPLITS)
    for split in SPLITS:
        ids = "".join(f"{scene.scene_id}\n" for _, scene in scenes[split])
        _write_text(splits_out / f"scannetv2_{split}.txt", ids)
    timer.summary(
        sum(counts.values()), f"{params.frames_per_scene} frames each, {n_questions} questions"
    )


def run_stage(params: SynthParams, roots: DataRoots, out: Path, params_file: Path) -> Path:
    """The DAG's stage: `out/{scenes,qa,splits}` as one atomic folder; or, with `enabled:
    false`, the user's `roots` and model directories checked (a missing one names its param
    in `params_file`) and only `out/disabled.json` written."""
    check(params, "synth params")
    if not params.enabled:
        check_roots(roots, params_file)
        models = sorted(set(check_model_dirs(params_file)))
        write_disabled(out, SYNTH_FOLDER)
        console.print("synth: synth.enabled is false, the run reads "
                      f"{roots.scenes_root}, {roots.qa_root}, {roots.splits_root} and "
                      f"{', '.join(models)}", highlight=False)  # fmt: skip
        return Path(out)
    with atomic_path(out, either(SYNTH_FOLDER, DISABLED)) as tmp:
        tmp.mkdir()
        run(params, tmp / "scenes", tmp / "qa", tmp / "splits")
    return Path(out)
