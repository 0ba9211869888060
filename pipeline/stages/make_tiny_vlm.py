"""`splattalk make-tiny-vlm`: a randomly initialised LLaVA-OneVision, saved offline.

The model and tokenizer are built by `pipeline.vlm.tiny` from the QA text of `--corpus`
and saved with `save_pretrained`; same seed and corpus give byte-identical files. Not a DAG
stage (the demo answers with the trained `models/tiny-llava-ov-2d`): the tests and
benchmarks build their models with it, and it is where `pretrain-tiny-vlm` starts from.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.params import check
from pipeline.core.progress import StageTimer
from pipeline.core.text import parse_json, read_text
from pipeline.vlm.checkpoints import MODEL_FOLDER, save
from pipeline.vlm.tiny import TinyVLMParams, build

# JSON keys whose strings are question / answer text in ScanQA, SQA3D and MSQA files.
TEXT_KEYS = {
    "question",
    "questions",
    "situation",
    "answer",
    "answers",
    "text",
    "caption",
    "description",
    "conversations",
    "value",
}


def corpus_texts(path: Path) -> list[str]:
    """Question / answer text from a folder (or one file) of JSON, JSONL or plain text."""
    if not path.exists():
        raise InputError(path, "tokenizer corpus not found")
    files = (
        [path]
        if path.is_file()
        else sorted(
            p for p in path.rglob("*") if p.is_file() and p.suffix in {".json", ".jsonl", ".txt"}
        )
    )
    texts: list[str] = []
    for file in files:
        raw = read_text(file)
        if file.suffix == ".txt":
            texts.extend(line.strip() for line in raw.splitlines() if line.strip())
            continue
        lines = enumerate(raw.split("\n"), start=1)  # not splitlines: U+2028 may be in a string
        docs = (
            [parse_json(line, f"{file}:{number}") for number, line in lines if line.strip()]
            if file.suffix == ".jsonl"
            else [parse_json(raw, file)]
        )
        for doc in docs:
            texts.extend(_strings(doc, take=False))
    if not texts:
        raise InputError(path, "no question or answer text found for the tokenizer corpus")
    return texts


def _strings(obj: Any, take: bool) -> Iterator[str]:
    if isinstance(obj, str):
        if take and obj.strip():
            yield obj.strip()
    elif isinstance(obj, list):
        for item in obj:
            yield from _strings(item, take)
    elif isinstance(obj, dict):
        for key in sorted(obj):
            yield from _strings(obj[key], take or str(key).lower() in TEXT_KEYS)


def run(params: TinyVLMParams, corpus: Path, out: Path) -> Path:
    """Train the tokenizer on `corpus`, build the model, save both to `out` atomically."""
    check(params, "make_tiny_vlm params")
    MODEL_FOLDER.check(Path(out))  # before building: a path not ours fails
    timer = StageTimer("make-tiny-vlm", "parameters")
    texts = corpus_texts(Path(corpus))
    model, processor = build(params, texts)
    with atomic_path(out, MODEL_FOLDER) as tmp:
        save(model, processor, tmp)
    n_params = sum(p.numel() for p in model.parameters())
    timer.summary(
        n_params,
        extra=f"{len(texts)} corpus texts, vocab "
        f"{model.config.text_config.vocab_size}, D {params.text_hidden} -> {out}",
    )
    return Path(out)
