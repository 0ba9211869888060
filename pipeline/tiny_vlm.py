"""make-tiny-vlm: a randomly initialised LLaVA-OneVision for the demo, built and saved offline.

It keeps the real token grid (27 x 27 = 729 tokens per image, SigLIP at 384 / 14 by
default, so views at the VLM size are the same in both profiles) with tiny widths, and a
byte-level BPE tokenizer trained here on the demo's question and answer text with a
Qwen-style ChatML template. Saved with `save_pretrained`; same seed and corpus give
byte-identical files.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pipeline import vlm
from pipeline.atomic import atomic_path
from pipeline.errors import InputError
from pipeline.progress import StageTimer

# Qwen2's ChatML specials; `<image>` / `<video>` are LLaVA-OneVision's placeholders.
PAD, IM_START, IM_END = "<|endoftext|>", "<|im_start|>", "<|im_end|>"
SPECIAL_TOKENS = [PAD, IM_START, IM_END, vlm.IMAGE_TOKEN, vlm.VIDEO_TOKEN]

# ChatML as Qwen2 writes it; message content may be a string or a list of typed parts
# (`{"type": "image"}`, `{"type": "text", "text": ...}`) as llava-hf's processors pass.
CHAT_TEMPLATE = (
    "{%- for message in messages -%}"
    "{%- if loop.first and message['role'] != 'system' -%}"
    "{{ '<|im_start|>system\\n" + vlm.SYSTEM_PROMPT + "<|im_end|>\\n' }}"
    "{%- endif -%}"
    "{{ '<|im_start|>' + message['role'] + '\\n' }}"
    "{%- if message['content'] is string -%}{{ message['content'] }}"
    "{%- else -%}{%- for part in message['content'] -%}"
    "{%- if part['type'] == 'image' -%}{{ '<image>' }}"
    "{%- elif part['type'] == 'video' -%}{{ '<video>' }}"
    "{%- elif part['type'] == 'text' -%}{{ part['text'] }}{%- endif -%}"
    "{%- endfor -%}{%- endif -%}"
    "{{ '<|im_end|>\\n' }}"
    "{%- endfor -%}"
    "{%- if add_generation_prompt -%}{{ '<|im_start|>assistant\\n' }}{%- endif -%}"
)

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


@dataclasses.dataclass
class TinyVLMParams:
    """The `make_tiny_vlm` section of params.yaml."""

    seed: int = 0
    image_size: int = 384  # SigLIP so400m's input: the views stage writes rgb_vlm at this size
    patch_size: int = 14  # 384 / 14 = 27 -> 729 tokens, the real grid
    vision_hidden: int = 32
    vision_layers: int = 2
    vision_heads: int = 2
    vision_intermediate: int = 64
    text_hidden: int = 64  # D of the token store in the demo
    text_layers: int = 2
    text_heads: int = 4
    text_kv_heads: int = 2
    text_intermediate: int = 128
    vocab_size: int = 600  # BPE target; 256 byte symbols + specials + merges
    max_positions: int = 32768  # 44 x 729 = 32,076 visual tokens plus the question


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
        raw = file.read_text(encoding="utf-8")
        if file.suffix == ".txt":
            texts.extend(line.strip() for line in raw.splitlines() if line.strip())
            continue
        try:
            docs = (
                [json.loads(line) for line in raw.splitlines() if line.strip()]
                if file.suffix == ".jsonl"
                else [json.loads(raw)]
            )
        except json.JSONDecodeError as err:
            raise InputError(file, f"not valid JSON ({err.msg}, line {err.lineno})") from err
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


def train_tokenizer(texts: list[str], vocab_size: int) -> Any:
    """A byte-level BPE `tokenizers.Tokenizer` with the ChatML specials at ids 0..4."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

    tokenizer = Tokenizer(models.BPE())
    tokenizer.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tokenizer.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=1,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tokenizer.train_from_iterator([vlm.SYSTEM_PROMPT, *texts], trainer)
    return tokenizer


def build(params: TinyVLMParams, texts: list[str]) -> tuple[Any, Any]:
    """(model, processor) for `params`, trained and initialised in memory."""
    side = params.image_size // params.patch_size  # a valid-padding conv: 384 // 14 = 27
    if side != 27:
        raise InputError(
            "params.yaml [make_tiny_vlm]",
            f"image_size // patch_size must be 27 (the 27x27 grid), got "
            f"{params.image_size} / {params.patch_size}",
        )
    bpe = train_tokenizer(texts, params.vocab_size)
    ids = {tok: bpe.token_to_id(tok) for tok in SPECIAL_TOKENS}
    vision = {
        "hidden_size": params.vision_hidden,
        "intermediate_size": params.vision_intermediate,
        "num_hidden_layers": params.vision_layers,
        "num_attention_heads": params.vision_heads,
        "image_size": params.image_size,
        "patch_size": params.patch_size,
    }
    text = {
        "hidden_size": params.text_hidden,
        "intermediate_size": params.text_intermediate,
        "num_hidden_layers": params.text_layers,
        "num_attention_heads": params.text_heads,
        "num_key_value_heads": params.text_kv_heads,
        "vocab_size": bpe.get_vocab_size(with_added_tokens=True),
        "max_position_embeddings": params.max_positions,
        "tie_word_embeddings": False,
        "bos_token_id": None,
        "eos_token_id": ids[IM_END],
        "pad_token_id": ids[PAD],
    }
    config = vlm.make_config(
        vision, text, image_token_id=ids[vlm.IMAGE_TOKEN], video_token_id=ids[vlm.VIDEO_TOKEN]
    )
    model = vlm.random_model(config, seed=params.seed)
    vlm.save_generation_config(model, eos_token_id=ids[IM_END], pad_token_id=ids[PAD])
    processor = vlm.make_processor(
        bpe,
        params.image_size,
        num_image_tokens=side * side,
        chat_template=CHAT_TEMPLATE,
        special={"eos": IM_END, "pad": PAD},
    )
    return model, processor


def run(params: TinyVLMParams, corpus: Path, out: Path) -> Path:
    """Train the tokenizer on `corpus`, build the model, save both to `out` atomically."""
    timer = StageTimer("make-tiny-vlm", "parameters")
    texts = corpus_texts(Path(corpus))
    model, processor = build(params, texts)
    with atomic_path(out) as tmp:
        vlm.save(model, processor, tmp)
    n_params = sum(p.numel() for p in model.parameters())
    timer.summary(
        n_params,
        extra=f"{len(texts)} corpus texts, vocab "
        f"{model.config.text_config.vocab_size}, D {params.text_hidden} -> {out}",
    )
    return Path(out)
