"""The demo's tiny LLaVA-OneVision, built in memory: the real 27 x 27 token grid with tiny
widths, and a byte-level BPE tokenizer trained in code on the demo's QA text, with a
Qwen-style ChatML template. Same params and texts give the same weights and vocabulary."""

from __future__ import annotations

import dataclasses
from typing import Any

from pipeline.core.params import check, param, seed_param
from pipeline.vlm.configs import (
    QWEN2,
    QWEN2_COMMON,
    SIGLIP_SO400M_384,
    make_config,
    make_processor,
    random_model,
    save_generation_config,
)
from pipeline.vlm.model import IMAGE_TOKEN, SYSTEM_PROMPT, VIDEO_TOKEN

# Qwen2's ChatML specials; `<image>` / `<video>` are LLaVA-OneVision's placeholders.
PAD, IM_START, IM_END = "<|endoftext|>", "<|im_start|>", "<|im_end|>"
SPECIAL_TOKENS = [PAD, IM_START, IM_END, IMAGE_TOKEN, VIDEO_TOKEN]

# ChatML as Qwen2 writes it; message content may be a string or a list of typed parts
# (`{"type": "image"}`, `{"type": "text", "text": ...}`) as llava-hf's processors pass.
CHAT_TEMPLATE = (
    "{%- for message in messages -%}"
    "{%- if loop.first and message['role'] != 'system' -%}"
    "{{ '<|im_start|>system\\n" + SYSTEM_PROMPT + "<|im_end|>\\n' }}"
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


@dataclasses.dataclass
class TinyVLMParams:
    """The tiny model's widths (the `make_tiny_vlm` section of params.yaml)."""

    seed: int = seed_param()
    image_size: int = param(384, ge=1)  # SigLIP so400m's input: frames go to the tower at this size
    patch_size: int = param(14, ge=1)  # 384 / 14 = 27 -> 729 tokens, the real grid
    vision_hidden: int = param(32, ge=1)
    vision_layers: int = param(2, ge=1)
    vision_heads: int = param(2, ge=1)
    vision_intermediate: int = param(64, ge=1)
    text_hidden: int = param(64, ge=1)  # D of the token store in the demo
    text_layers: int = param(2, ge=1)
    text_heads: int = param(4, ge=1)
    text_kv_heads: int = param(2, ge=1)
    text_intermediate: int = param(128, ge=1)
    vocab_size: int = param(600, ge=1)  # BPE target; 256 byte symbols + specials + merges
    max_positions: int = param(32768, ge=1)  # 44 x 729 = 32,076 visual tokens + the question

    def relations(self) -> list[tuple[bool, str]]:
        side = self.image_size // self.patch_size  # a valid-padding conv: 384 // 14 = 27
        return [
            (side == 27, f"image_size // patch_size must be 27 (the 27x27 grid), not "
             f"{self.image_size} // {self.patch_size} = {side}"),
            (self.vision_hidden % self.vision_heads == 0,
             "vision_hidden must be a multiple of vision_heads"),
            (self.text_hidden % self.text_heads == 0,
             "text_hidden must be a multiple of text_heads"),
            (self.text_heads % self.text_kv_heads == 0,
             "text_heads must be a multiple of text_kv_heads"),
        ]  # fmt: skip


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
    tokenizer.train_from_iterator([SYSTEM_PROMPT, *texts], trainer)
    return tokenizer


def build(params: TinyVLMParams, texts: list[str]) -> tuple[Any, Any]:
    """(model, processor) for `params`, trained and initialised in memory."""
    check(params, "make_tiny_vlm params")
    bpe = train_tokenizer(texts, params.vocab_size)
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
    }
    return assemble(vision, text, bpe, params.seed)


def build_known(
    size: str, texts: list[str], seed: int = 0, vocab_size: int = 600
) -> tuple[Any, Any]:
    """A randomly initialised model of the real LLaVA-OneVision `size` ("0.5b" | "7b") config,
    with the in-code tokenizer in place of Qwen2's (its ids lie inside the real vocabulary)."""
    return assemble(SIGLIP_SO400M_384, {**QWEN2_COMMON, **QWEN2[size]},
                    train_tokenizer(texts, vocab_size), seed)  # fmt: skip


def assemble(vision: dict[str, Any], text: dict[str, Any], bpe: Any, seed: int) -> tuple[Any, Any]:
    """(model, processor): SigLIP and Qwen2 hyper-parameters, the tokenizer's special ids."""
    ids = {tok: bpe.token_to_id(tok) for tok in SPECIAL_TOKENS}
    text = {**text, "eos_token_id": ids[IM_END], "pad_token_id": ids[PAD]}
    config = make_config(
        vision, text, image_token_id=ids[IMAGE_TOKEN], video_token_id=ids[VIDEO_TOKEN]
    )
    model = random_model(config, seed=seed)
    save_generation_config(model, eos_token_id=ids[IM_END], pad_token_id=ids[PAD])
    side = vision["image_size"] // vision["patch_size"]
    processor = make_processor(
        bpe,
        vision["image_size"],
        num_image_tokens=side * side,
        chat_template=CHAT_TEMPLATE,
        special={"eos": IM_END, "pad": PAD},
    )
    return model, processor
