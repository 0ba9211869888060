"""The `answer` stage: questions + a scene's selected 3D tokens -> `data/answers/<dataset>.jsonl`.

Per question, the scene's selected codes are decoded by the autoencoder (or, for the
`frames` baseline, its raw 2D tokens are read), spliced into the ChatML prompt block by
block (`pipeline.prompting`), and LLaVA-OneVision answers greedily with the KV cache on.
Questions are grouped by scene and batched; the blocks are built, and the prompt up to the
last block (up to 32k positions, the same for every question of the scene) is prefilled,
once per scene, so each question computes only its own text.

Resumable: answers are appended to a hidden part file headed by the run's fingerprint, so
a rerun after a crash skips the questions already answered; the finished file is renamed
into place. Under `torchrun`, rank r of W answers the scenes sorted(scenes)[r::W] and
rank 0 merges the parts in question-file order.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch

from pipeline import vlm as vlm_module
from pipeline.atomic import atomic_path, output_root
from pipeline.autoencoder import load_autoencoder
from pipeline.errors import InputError
from pipeline.fingerprint import fingerprint
from pipeline.progress import StageTimer, track
from pipeline.prompting import SceneInputs, VisualSources, question_embeddings, user_text
from pipeline.qa_readers import Question, read_dataset
from pipeline.sharding import Shard, device_for_rank
from pipeline.zarr_store import store_fingerprint

VERSION = 1
# LLaVA-OneVision's own short-answer instruction (lmms-eval); the released SplatTalk code
# asks the raw question with no instruction.
SHORT_ANSWER = "Answer the question using a single word or phrase."


@dataclasses.dataclass
class AnswerParams:
    """The `answer` section of params.yaml."""

    model: str = "data/models/tiny-llava-ov"  # a local directory or a hub id
    revision: str | None = None
    dtype: str = "auto"  # auto: bf16 on CUDA, float32 on CPU
    datasets: list[str] = dataclasses.field(default_factory=lambda: ["scanqa", "sqa3d", "msqa"])
    split: str = "val"
    files: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # {split} patterns
    instructions: dict[str, str] = dataclasses.field(
        default_factory=lambda: {"scanqa": SHORT_ANSWER, "sqa3d": SHORT_ANSWER}
    )
    max_new_tokens: int = 16
    batch_size: int = 8  # questions per generate call (prompts of one scene)
    use_cache: bool = True  # the released code runs without (very slow at 32k tokens)


@dataclasses.dataclass
class Answerer:
    """A loaded VLM (with its LoRA when given) and the scenes' visual sources."""

    vlm: vlm_module.VLM
    sources: VisualSources
    params: AnswerParams

    def answer(self, dataset: str, questions: Sequence[Question]) -> Iterator[dict[str, Any]]:
        """Answer records, scene by scene, `batch_size` questions per generate call."""
        by_scene: dict[str, list[Question]] = {}
        for q in questions:
            by_scene.setdefault(q.scene_id, []).append(q)
        instruction = self.params.instructions.get(dataset, "")
        for scene, group in by_scene.items():
            blocks = self.sources.blocks(scene, self.vlm.device)
            prefix = None
            for start in range(0, len(group), self.params.batch_size):
                batch = group[start : start + self.params.batch_size]
                embeds = [
                    question_embeddings(self.vlm, user_text(q, instruction), blocks) for q in batch
                ]
                if prefix is None and self.params.use_cache:
                    # The scene's prompt up to its last visual block is prefilled once.
                    prefix = self.vlm.prefill(embeds[0][: self.vlm.visual_prefix_length(blocks)])
                texts = self.vlm.generate_from_embeddings(
                    embeds,
                    self.params.max_new_tokens,
                    use_cache=self.params.use_cache,
                    prefix=prefix,
                )
                yield from (record(q, t) for q, t in zip(batch, texts, strict=True))


def record(question: Question, prediction: str) -> dict[str, Any]:
    """One line of `<dataset>.jsonl` (DESIGN.md); `type` only where the dataset has one."""
    line = {
        "question_id": question.question_id,
        "scene_id": question.scene_id,
        "question": question.text,
        "prediction": prediction,
        "answers": list(question.answers),
    }
    if question.type:
        line["type"] = question.type
    return line


def load_answerer(
    params: AnswerParams,
    inputs: SceneInputs,
    device: torch.device,
    lora_dir: Path | None = None,
) -> Answerer:
    """Load the VLM (merging the LoRA adapter in `lora_dir` when given) and the autoencoder."""
    vlm = vlm_module.VLM.load(params.model, params.revision, device, params.dtype)
    if lora_dir is not None:
        from pipeline.finetune import merge_adapter  # finetune builds on this module

        merge_adapter(vlm, lora_dir)
    ae_dir = Path(inputs.ae)
    ae = load_autoencoder(ae_dir, device) if (ae_dir / "config.json").is_file() else None
    if ae is not None and ae.config.in_dim != vlm.hidden_size:
        raise InputError(
            ae_dir,
            f"the autoencoder decodes to D = {ae.config.in_dim}, the LLM has {vlm.hidden_size}",
        )
    sources = VisualSources(
        Path(inputs.selected),
        Path(inputs.gaussians),
        Path(inputs.tokens),
        _decoder(ae, ae_dir),
        vlm.hidden_size,
    )
    return Answerer(vlm, sources, params)


def _decoder(ae: Any, ae_dir: Path) -> Any:
    """The autoencoder's `decode`, or, without one, a callable that says it is missing."""
    if ae is not None:
        return ae.decode

    def missing(codes: torch.Tensor) -> torch.Tensor:
        raise InputError(ae_dir, "autoencoder not found (run train-ae first)")

    return missing


def check_params(params: AnswerParams, section: str = "answer") -> None:
    where = f"params.yaml [{section}]"
    if params.batch_size < 1 or params.max_new_tokens < 1:
        raise InputError(where, "batch_size and max_new_tokens must be at least 1")
    if not params.datasets:
        raise InputError(where, "datasets is empty")


# --------------------------------------------------------------------------------------------
# Resumable output


def _part_path(out: Path, dataset: str, shard: Shard) -> Path:
    return out / f".{dataset}.jsonl.part-{shard.rank}-of-{shard.world}"


def _fingerprint_path(out: Path, dataset: str) -> Path:
    return out / f".{dataset}.fingerprint"


def _up_to_date(out: Path, dataset: str, expected: str) -> bool:
    """A finished `<dataset>.jsonl` is there, written for the same fingerprint."""
    stamp = _fingerprint_path(out, dataset)
    done = (out / f"{dataset}.jsonl").is_file() and stamp.is_file()
    return done and stamp.read_text().strip() == expected


def _done_lines(part: Path, expected: str) -> list[str]:
    """Complete answer lines of a part file written for the same fingerprint (else none)."""
    if not part.is_file():
        return []
    lines = part.read_text(encoding="utf-8").split("\n")
    if not lines or lines[0] != json.dumps({"fingerprint": expected}):
        return []
    done = []
    for line in lines[1:]:
        try:
            json.loads(line)
        except json.JSONDecodeError:
            break  # a line torn by a crash, and everything after it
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
    with atomic_path(final) as tmp:
        tmp.write_text("".join(by_id[json.dumps(q.question_id)] + "\n" for q in questions))
    _fingerprint_path(out, dataset).write_text(expected + "\n")
    for part in parts:
        part.unlink()
    return final


def _barrier(world: int) -> None:
    """Wait for every rank (torch.distributed over gloo, initialised here if needed)."""
    if world == 1:
        return
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    dist.barrier()


def file_identity(path: Path) -> str | None:
    """sha256 of a file's bytes, a token store's own fingerprint, or None when absent."""
    if path.is_file():
        with path.open("rb") as fh:
            return hashlib.file_digest(fh, "sha256").hexdigest()
    return store_fingerprint(path)


def inputs_identity(scenes: list[str], inputs: SceneInputs) -> str:
    """Content identity of the scenes' selected, Gaussians and token files."""
    return fingerprint(
        *(
            file_identity(Path(folder) / f"{scene}{suffix}")
            for scene in scenes
            for folder, suffix in (
                (inputs.selected, ".parquet"),
                (inputs.gaussians, ".parquet"),
                (inputs.tokens, ".zarr"),
            )
        )
    )


def run(
    params: AnswerParams,
    qa_dir: Path,
    inputs: SceneInputs,
    out: Path,
    device: str = "auto",
    lora_dir: Path | None = None,
    shard: Shard | None = None,
) -> list[Path]:
    """`<out>/<dataset>.jsonl` for each of `params.datasets`; returns the files rank 0 wrote."""
    check_params(params)
    shard = shard or Shard.from_env()
    out = Path(out)
    timer = StageTimer(f"answer[{shard.rank}/{shard.world}]", "questions")
    datasets = {d: read_dataset(d, qa_dir, params.split, params.files) for d in params.datasets}
    vlm_module.check_checkpoint(params.model, params.revision)
    identity = fingerprint(
        VERSION,
        dataclasses.asdict(params),
        vlm_module.model_identity(params.model, params.revision),
        vlm_module.model_identity(str(lora_dir), None) if lora_dir else None,
        vlm_module.model_identity(str(inputs.ae), None) if Path(inputs.ae).is_dir() else None,
    )
    answerer: Answerer | None = None
    written, count, skipped = [], 0, 0
    with output_root(out):
        for dataset, questions in datasets.items():
            scenes = sorted({q.scene_id for q in questions})
            expected = fingerprint(identity, dataset, inputs_identity(scenes, inputs))
            if _up_to_date(out, dataset, expected):
                skipped += 1
                continue
            mine = set(scenes[shard.rank :: shard.world])
            if answerer is None:
                answerer = load_answerer(params, inputs, device_for_rank(device), lora_dir)
            for scene in sorted(mine):
                answerer.sources.check(scene)
            todo = [q for q in questions if q.scene_id in mine]
            _answer_part(answerer, dataset, todo, _part_path(out, dataset, shard), expected)
            count += len(todo)
            _barrier(shard.world)
            if shard.rank == 0:
                written.append(_merge(out, dataset, questions, shard.world, expected))
            _barrier(shard.world)
    timer.summary(count, f"{len(written)} answer files written, {skipped} up to date -> {out}")
    return written
