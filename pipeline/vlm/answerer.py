"""Answering questions about a scene from its visual tokens: the `answer` params and the
`Answerer` (a loaded VLM, its LoRA merged when given, and the scenes' visual sources).

Questions are grouped by scene and batched; the prompt up to the last visual block (up to
32k positions, the same for every question of the scene) is prefilled once per scene, so
each question computes only its own text.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch

from pipeline.artifacts.qa import DEFAULT_FILES, Benchmarks, Question
from pipeline.autoencoder.model import load_autoencoder
from pipeline.core.errors import InputError
from pipeline.core.params import param
from pipeline.vlm.checkpoints import DTYPES
from pipeline.vlm.lora import merge_adapter
from pipeline.vlm.model import VLM
from pipeline.vlm.prompting import (
    BLIND_PROMPTS,
    SceneInputs,
    VisualSources,
    question_embeddings,
    user_text,
)

# LLaVA-OneVision's own short-answer instruction (lmms-eval); the released SplatTalk code
# asks the raw question with no instruction.
SHORT_ANSWER = "Answer the question using a single word or phrase."
# What is done to a decoded answer (already stripped, cut at the end of turn): nothing, or
# the released inference's post-processing, which removes every comma.
POSTPROCESS = ("none", "released")


@dataclasses.dataclass
class AnswerParams:
    """The `answer` section of params.yaml."""

    model: str = "data/models/tiny-llava-ov"  # a local directory or a hub id
    revision: str | None = None
    # auto: bf16 on CUDA, float32 on CPU (the released code answers in float16)
    dtype: str = param("auto", choices=DTYPES, released="float16")
    datasets: list[str] = param(
        factory=lambda: ["scanqa", "sqa3d", "msqa"], choices=tuple(DEFAULT_FILES), min_len=1
    )
    split: str = "val"
    files: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # {split} patterns
    instructions: dict[str, str] = param(
        factory=lambda: {"scanqa": SHORT_ANSWER, "sqa3d": SHORT_ANSWER}, released={}
    )
    max_new_tokens: int = param(16, ge=1, released=1024)
    postprocess: str = param("none", choices=POSTPROCESS, released="released")
    batch_size: int = param(8, ge=1)  # questions per generate call (prompts of one scene)
    use_cache: bool = True  # the released code runs without (very slow at 32k tokens)
    blind: bool = False  # also answer with no visual tokens: <dataset>.blind.jsonl (baseline)
    # without visual tokens, the user turn: question (the text alone) | newline ("\n" first)
    blind_prompt: str = param(
        "question", choices=BLIND_PROMPTS, released="newline", quiet_default=True
    )

    @property
    def benchmarks(self) -> Benchmarks:
        return Benchmarks(tuple(self.datasets), self.split, dict(self.files))


@dataclasses.dataclass
class Answerer:
    """A loaded VLM (with its LoRA when given) and the scenes' visual sources."""

    vlm: VLM
    sources: VisualSources
    params: AnswerParams
    blind: bool = False  # no visual tokens: the prompt has no <image> placeholder at all

    def answer(self, dataset: str, questions: Sequence[Question]) -> Iterator[dict[str, Any]]:
        """Answer records, scene by scene, `batch_size` questions per generate call."""
        by_scene: dict[str, list[Question]] = {}
        for q in questions:
            by_scene.setdefault(q.scene_id, []).append(q)
        instruction = self.params.instructions.get(dataset, "")
        for scene, group in by_scene.items():
            blocks = [] if self.blind else self.sources.blocks(scene, self.vlm.device)
            prefix = None
            for start in range(0, len(group), self.params.batch_size):
                batch = group[start : start + self.params.batch_size]
                embeds = [
                    question_embeddings(
                        self.vlm, user_text(q, instruction), blocks, self.params.blind_prompt
                    )
                    for q in batch
                ]
                if prefix is None and self.params.use_cache and blocks:
                    # The scene's prompt up to its last visual block is prefilled once.
                    prefix = self.vlm.prefill(embeds[0][: self.vlm.visual_prefix_length(blocks)])
                texts = self.vlm.generate_from_embeddings(
                    embeds,
                    self.params.max_new_tokens,
                    use_cache=self.params.use_cache,
                    prefix=prefix,
                )
                texts = [finish(t, self.params.postprocess) for t in texts]
                yield from (record(q, t) for q, t in zip(batch, texts, strict=True))


def finish(text: str, postprocess: str) -> str:
    """A decoded answer after `postprocess`: unchanged, or with every comma removed as the
    released inference does ("chair, table" -> "chair table")."""
    return text.replace(",", "") if postprocess == "released" else text


def record(question: Question, prediction: str) -> dict[str, Any]:
    """One line of `<dataset>.jsonl` (docs/design.md); `type` only where the dataset has one."""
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
    vlm = VLM.load(params.model, params.revision, device, params.dtype)
    if lora_dir is not None:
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
