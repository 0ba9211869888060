"""LLaVA-OneVision configs, processors and random models built in code (no download): the real
0.5B / 7B hyper-parameters, and the recipe the demo's tiny model and the benchmarks use."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from pipeline.vlm.model import IMAGE_TOKEN, VIDEO_TOKEN

# The real checkpoints' hyper-parameters, written out because the configs cannot be
# downloaded here. Sources: transformers' LlavaOnevisionConfig defaults (SigLIP so400m with
# 26 layers: llava-hf drops the last of the 27, which is LLaVA's mm_vision_select_layer -2,
# so `vision_feature_layer` -1 and strategy "full" as in llava-hf's config.json files) and
# the Qwen2-0.5B / Qwen2-7B config.json files (hidden 896 / 3584 ...). The vocabulary is
# 152000 as in llava-hf's Qwen2-based LLaVA configs; image / video tokens 151646 / 151647.
SIGLIP_SO400M_384 = {
    "hidden_size": 1152,
    "intermediate_size": 4304,
    "num_hidden_layers": 26,
    "num_attention_heads": 16,
    "image_size": 384,
    "patch_size": 14,
    "hidden_act": "gelu_pytorch_tanh",
    "layer_norm_eps": 1e-6,
    "vision_use_head": False,
}
QWEN2 = {
    "0.5b": {
        "hidden_size": 896,
        "intermediate_size": 4864,
        "num_hidden_layers": 24,
        "num_attention_heads": 14,
        "num_key_value_heads": 2,
        "tie_word_embeddings": True,
    },
    "7b": {
        "hidden_size": 3584,
        "intermediate_size": 18944,
        "num_hidden_layers": 28,
        "num_attention_heads": 28,
        "num_key_value_heads": 4,
        "tie_word_embeddings": False,
    },
}
QWEN2_COMMON = {
    "vocab_size": 152000,
    "rms_norm_eps": 1e-6,
    "rope_theta": 1000000.0,
    "max_position_embeddings": 32768,
    "hidden_act": "silu",
    "bos_token_id": 151643,
    "eos_token_id": 151645,
}
HUB_IDS = {
    "0.5b": "llava-hf/llava-onevision-qwen2-0.5b-ov-hf",
    "7b": "llava-hf/llava-onevision-qwen2-7b-ov-hf",
}
SIGLIP_MEAN_STD = (0.5, 0.5, 0.5)  # llava-hf preprocessor_config.json: image_mean = image_std


def grid_pinpoints(image_size: int) -> list[list[int]]:
    """anyres pinpoints: every (i, j) multiple of the tile size up to 6x6, as llava-hf's."""
    return [[image_size * i, image_size * j] for i in range(1, 7) for j in range(1, 7)]


def make_config(
    vision: dict[str, Any],
    text: dict[str, Any],
    image_token_id: int = 151646,
    video_token_id: int = 151647,
    vision_feature_layer: int = -1,
    select_strategy: str = "full",
) -> Any:
    """A LlavaOnevisionConfig from plain dicts of SigLIP and Qwen2 hyper-parameters."""
    from transformers import LlavaOnevisionConfig, Qwen2Config, SiglipVisionConfig

    vision_cfg = SiglipVisionConfig(**{"vision_use_head": False, **vision})
    return LlavaOnevisionConfig(
        vision_config=vision_cfg,
        text_config=Qwen2Config(**text),
        image_token_index=image_token_id,
        video_token_index=video_token_id,
        image_grid_pinpoints=grid_pinpoints(vision_cfg.image_size),
        vision_feature_layer=vision_feature_layer,
        vision_feature_select_strategy=select_strategy,
        tie_word_embeddings=bool(text.get("tie_word_embeddings", False)),
    )


def known_config(size: str) -> Any:
    """The real LLaVA-OneVision-Qwen2 `0.5b` or `7b` config, built in code (no download)."""
    return make_config(SIGLIP_SO400M_384, {**QWEN2_COMMON, **QWEN2[size]})


def random_model(
    config: Any, seed: int, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"
) -> Any:
    """A randomly initialised LlavaOnevisionForConditionalGeneration, deterministic by seed."""
    from transformers import LlavaOnevisionForConditionalGeneration

    torch.manual_seed(seed)
    default = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        with torch.device(device):
            model = LlavaOnevisionForConditionalGeneration(config)
    finally:
        torch.set_default_dtype(default)
    return model.eval()


def make_processor(
    tokenizer_object: Any,
    image_size: int,
    num_image_tokens: int,
    chat_template: str,
    special: dict[str, str],
    mean: Sequence[float] = SIGLIP_MEAN_STD,
    std: Sequence[float] = SIGLIP_MEAN_STD,
) -> Any:
    """A LlavaOnevisionProcessor around a `tokenizers.Tokenizer` (no files needed)."""
    from transformers import (
        LlavaOnevisionImageProcessor,
        LlavaOnevisionProcessor,
        LlavaOnevisionVideoProcessor,
        PreTrainedTokenizerFast,
    )

    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=tokenizer_object,
        eos_token=special["eos"],
        pad_token=special["pad"],
        extra_special_tokens={"image_token": IMAGE_TOKEN, "video_token": VIDEO_TOKEN},
        chat_template=chat_template,
        model_max_length=32768,
    )
    size = {"height": image_size, "width": image_size}
    image_processor = LlavaOnevisionImageProcessor(
        size=size,
        image_grid_pinpoints=grid_pinpoints(image_size),
        image_mean=list(mean),
        image_std=list(std),
    )
    video_processor = LlavaOnevisionVideoProcessor(
        size=size, image_mean=list(mean), image_std=list(std)
    )
    return LlavaOnevisionProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=video_processor,
        num_image_tokens=num_image_tokens,
        vision_feature_select_strategy="full",
        chat_template=chat_template,
    )


def save_generation_config(model: Any, eos_token_id: int, pad_token_id: int) -> None:
    """Greedy by default, stopping at ChatML's `<|im_end|>`."""
    model.generation_config.eos_token_id = eos_token_id
    model.generation_config.pad_token_id = pad_token_id
    model.generation_config.do_sample = False


def vision_flops(config: Any) -> float:
    """FLOPs (multiply-add = 2) of one image through the SigLIP tower and the projector.

    The floor for extraction: patch embedding, per layer the q/k/v/o projections, the two
    attention matmuls and the MLP, then the projector's two linears over all tokens.
    """
    v, t = config.vision_config, config.text_config
    n = (v.image_size // v.patch_size) ** 2
    d, inner = v.hidden_size, v.intermediate_size
    patch = 2 * n * (3 * v.patch_size**2) * d
    per_layer = 2 * n * 4 * d * d + 2 * 2 * n * n * d + 2 * 2 * n * d * inner
    layers = v.num_hidden_layers  # the tower runs all of them, whichever state is kept
    projector = 2 * n * (d * t.hidden_size + t.hidden_size * t.hidden_size)
    return float(patch + layers * per_layer + projector)
