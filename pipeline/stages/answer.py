"""The `answer` stage: questions + a scene's selected 3D tokens -> `data/answers/<dataset>.jsonl`.

Per question, the scene's selected codes are decoded by the autoencoder (or, for the
`frames` baseline, its raw 2D tokens are read), spliced into the ChatML prompt block by
block (`pipeline.vlm.prompting`), and LLaVA-OneVision answers greedily
(`pipeline.vlm.answerer`).

Resumable: answers are appended to a hidden part file headed by the run's fingerprint, so
a rerun after a crash skips the questions already answered; the finished file is renamed
into place and stamped (`.<dataset>.fingerprint`). Under `torchrun`, rank r of W answers the
scenes sorted(scenes)[r::W]; the ranks wait for each other and rank 0 merges the parts in
question-file order. With `answer.blind` every question is also answered with no visual
tokens at all, into `<dataset>.blind.jsonl`: the blind baseline of the same model.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from pipeline.artifacts.qa import Question, answers_name, read_dataset
from pipeline.artifacts.scene_files import scene_paths
from pipeline.core.atomic import atomic_path, output_root
from pipeline.core.distributed import DEFAULT_TIMEOUT_S, Shard, barrier, process_group
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import file_sha256, fingerprint, is_done, read_stamp, write_sidecar
from pipeline.core.ownership import STAMPED_FILE
from pipeline.core.params import check, fingerprint_values
from pipeline.core.progress import StageTimer, console, track
from pipeline.vlm.answerer import Answerer, AnswerParams, load_answerer
from pipeline.vlm.checkpoints import check_checkpoint, model_identity
from pipeline.vlm.prompting import SceneInputs

VERSION = 1


def _part_path(out: Path, dataset: str, shard: Shard) -> Path:
    return out / f".{dataset}.jsonl.part-{shard.rank}-of-{shard.world}"


def _done_lines(part: Path, expected: str) -> list[str]:
    """Complete answer lines of a part file written for the same fingerprint (else none)."""
    if not part.is_file():
        return []
    lines = part.read_bytes().split(b"\n")
    if lines[0] != json.dumps({"fingerprint": expected}).encode():
        return []
    done = []
    for raw in lines[1:]:
        try:
            line = raw.decode("utf-8")
            json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError):
            break  # a line torn by a crash (maybe inside a character), and everything after it
        done.append(line)
    return done


def _answer_part(
    answerer: Answerer, dataset: str, questions: list[Question], part: Path, expected: str
) -> None:
    """Append this rank's answers to `part`, after the ones a previous run left there."""
    done = _done_lines(part, expected)
    answered = {json.loads(line)["question_id"] for line in done}
    todo = [q for q in questions if q.question_id not in answered]
    with part.open("w", encoding="utf-8") as fh:
        fh.write("\n".join([json.dumps({"fingerprint": expected}), *done]) + "\n")
        fh.flush()
        lines = answerer.answer(dataset, todo)
        for line in track(lines, f"answering {dataset}", total=len(todo)):
            fh.write(json.dumps(line, ensure_ascii=False) + "\n")
            fh.flush()


def _merge(out: Path, dataset: str, questions: list[Question], world: int, expected: str) -> Path:
    """Join the ranks' parts into `<dataset>.jsonl` in question-file order, atomically."""
    by_id: dict[str, str] = {}
    parts = [_part_path(out, dataset, Shard(r, world)) for r in range(world)]
    for part in parts:
        for line in _done_lines(part, expected):
            by_id[json.dumps(json.loads(line)["question_id"])] = line
    missing = [q.question_id for q in questions if json.dumps(q.question_id) not in by_id]
    if missing:
        raise RuntimeError(f"{dataset}: {len(missing)} questions have no answer after all ranks")
    final = out / f"{dataset}.jsonl"
    with atomic_path(final, STAMPED_FILE) as tmp:
        tmp.write_text("".join(by_id[json.dumps(q.question_id)] + "\n" for q in questions))
    write_sidecar(final, expected)
    for part in parts:
        part.unlink()
    return final


def _content(path: Path) -> str | None:
    return file_sha256(path) if path.is_file() else read_stamp(path)


def inputs_identity(scenes: list[str], inputs: SceneInputs) -> str:
    """Content identity of the scenes' selected and Gaussians files (their bytes) and token
    stores (their stamps; None where absent: a scene that is not a frames baseline)."""
    return fingerprint(
        *(
            _content(Path(folder) / f"{scene}{suffix}")
            for scene in scenes
            for folder, suffix in (
                (inputs.selected, ".parquet"),
                (inputs.gaussians, ".parquet"),
                (inputs.tokens, ".zarr"),
            )
        )
    )


def present_questions(dataset: str, questions: list[Question], selected: Path) -> list[Question]:
    """The questions of the scenes that have selected tokens in `selected` (the processed
    scenes), in file order; how many were left out is printed. None present is an error."""
    present = set(scene_paths(selected, ".parquet", "selected tokens file"))
    kept = [q for q in questions if q.scene_id in present]
    if not kept:
        raise InputError(selected, f"no scene of the {dataset} questions has selected tokens")
    if len(kept) < len(questions):
        absent = len({q.scene_id for q in questions} - present)
        console.print(f"answer: {dataset}: {len(questions) - len(kept)} of {len(questions)} "
                      f"questions left out, their {absent} scene(s) have no selected tokens",
                      highlight=False)  # fmt: skip
    return kept


def run(
    params: AnswerParams,
    qa_dir: Path,
    inputs: SceneInputs,
    out: Path,
    device: str = "auto",
    lora_dir: Path | None = None,
    shard: Shard | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> list[Path]:
    """`<out>/<dataset>.jsonl` for each of `params.datasets`; returns the files rank 0 wrote.
    A rank waits up to `timeout_s` at each barrier for the slowest one."""
    check(params, "answer params")
    shard = shard or Shard.from_env()
    out = Path(out)
    timer = StageTimer(f"answer[{shard.rank}/{shard.world}]", "questions")
    datasets = {d: read_dataset(d, qa_dir, params.split, params.files) for d in params.datasets}
    check_checkpoint(params.model, params.revision)
    identity = fingerprint(
        VERSION,
        fingerprint_values(params),
        model_identity(params.model, params.revision),
        model_identity(str(lora_dir), None) if lora_dir else None,
        model_identity(str(inputs.ae), None) if Path(inputs.ae).is_dir() else None,
    )
    answerer: Answerer | None = None
    written, count, skipped = [], 0, 0
    with process_group(device, timeout_s) as (_, _, torch_device), output_root(out):
        present = {d: present_questions(d, q, Path(inputs.selected)) for d, q in datasets.items()}
        runs = [(d, blind) for d in datasets for blind in (False, True)[: 1 + params.blind]]
        for dataset, blind in runs:
            questions = present[dataset]
            name = answers_name(dataset, blind)
            scenes = sorted({q.scene_id for q in questions})
            seen = None if blind else inputs_identity(scenes, inputs)
            expected = fingerprint(identity, name, seen)
            if is_done(out / f"{name}.jsonl", expected):
                skipped += 1
                continue
            mine = set(scenes[shard.rank :: shard.world])
            if answerer is None:
                answerer = load_answerer(params, inputs, torch_device, lora_dir)
            for scene in sorted(mine):
                answerer.sources.check(scene)
            todo = [q for q in questions if q.scene_id in mine]
            runner = dataclasses.replace(answerer, blind=blind)
            _answer_part(runner, dataset, todo, _part_path(out, name, shard), expected)
            count += len(todo)
            barrier()
            if shard.rank == 0:
                written.append(_merge(out, name, questions, shard.world, expected))
            barrier()
    timer.summary(count, f"{len(written)} answer files written, {skipped} up to date -> {out}")
    return written
