"""LLaVA-OneVision behind one small API: load, images -> visual tokens [n, 729, D], generate.

This is the only module that knows transformers' class names. Everything else asks it for
tokens or answers. Two operations:

- `VLM.image_tokens(rgb)`: exactly what the model feeds its LLM for one base tile (the
  vision tower's hidden state at `vision_feature_layer`, the select strategy, then the
  projector; no anyres tiling, no newline token), batched.
- `VLM.generate(prompt, visual)`: greedy generation from a prompt whose `<image>`
  placeholders are replaced, block by block, by given visual embeddings [T, D] each.

It also holds the config/processor builders that `tiny_vlm` and the benchmark use, so the
constructor recipes live in one place (see notes/stack.md §2 for the gotchas they avoid).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.errors import InputError

MODEL_TYPE = "llava_onevision"
SYSTEM_PROMPT = "You are a helpful assistant."  # qwen_1_5 conversation template (method.md §5)
IMAGE_TOKEN = "<image>"
VIDEO_TOKEN = "<video>"


# --------------------------------------------------------------------------------------------
# Loading


def quiet() -> None:
    """No per-shard progress bars from transformers inside the stages' own bars."""
    from transformers.utils import logging

    logging.disable_progress_bar()


def save(model: Any, processor: Any, path: Path) -> None:
    """`save_pretrained` of both (safetensors weights, JSON configs, tokenizer, template)."""
    quiet()
    model.save_pretrained(path)
    processor.save_pretrained(path)


def is_local(model: str) -> bool:
    """A hub id is exactly `org/name`; anything that exists, or looks like a path, is local."""
    if Path(model).exists():
        return True
    parts = model.split("/")
    return model.startswith((".", "/", "~")) or len(parts) != 2 or "\\" in model


def resolve_dtype(dtype: str, device: torch.device) -> torch.dtype:
    """`auto`: bf16 on CUDA, float32 on CPU; otherwise a torch dtype name."""
    if dtype == "auto":
        return torch.bfloat16 if device.type == "cuda" else torch.float32
    table = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
    if dtype not in table:
        raise ValueError(f"dtype must be auto or one of {sorted(table)}, not {dtype!r}")
    return table[dtype]


def model_type(model: str, revision: str | None = None) -> str:
    """`model_type` of a checkpoint: a local directory's config.json, or the hub's config."""
    if is_local(model):
        path = Path(model)
        if not path.is_dir():
            raise InputError(path, "model directory not found")
        if not (path / "config.json").is_file():
            raise InputError(path, "no config.json: not a Hugging Face model directory")
        try:
            return str(json.loads((path / "config.json").read_text()).get("model_type"))
        except json.JSONDecodeError as err:
            raise InputError(path / "config.json", f"not valid JSON ({err.msg})") from err
    from transformers import AutoConfig

    try:
        return AutoConfig.from_pretrained(model, revision=revision).model_type
    except (OSError, ValueError) as err:
        raise InputError(model, f"cannot load a model config from the hub ({err})") from err


def check_checkpoint(model: str, revision: str | None = None) -> None:
    """One-line `InputError` unless `model` (a dir or hub id) is a LLaVA-OneVision checkpoint."""
    found = model_type(model, revision)
    if found != MODEL_TYPE:
        raise InputError(model, f"not a LLaVA-OneVision checkpoint (model_type {found!r})")


class TextLM:
    """Any causal LM (transformers' Auto classes) for text in, text out: the MSQA judge.

    Greedy decoding; the tokenizer's chat template wraps the prompt when it has one.
    """

    def __init__(self, model: Any, tokenizer: Any):
        self.model = model.eval()
        self.tokenizer = tokenizer
        self.chat = bool(getattr(tokenizer, "chat_template", None))
        pad = tokenizer.pad_token_id
        self.pad_token_id = tokenizer.eos_token_id if pad is None else pad

    @classmethod
    def load(
        cls, model: str, revision: str | None, device: torch.device, dtype: str = "auto"
    ) -> TextLM:
        from transformers import AutoModelForCausalLM, AutoTokenizer

        quiet()
        try:
            tokenizer = AutoTokenizer.from_pretrained(model, revision=revision)
            net = AutoModelForCausalLM.from_pretrained(
                model, revision=revision, dtype=resolve_dtype(dtype, device)
            )
        except (OSError, ValueError) as err:
            raise InputError(model, f"cannot load as a causal LM ({err})") from err
        return cls(net.to(device), tokenizer)

    @torch.inference_mode()
    def generate(self, prompt: str, max_new_tokens: int = 16) -> str:
        """The greedy continuation of `prompt` (as one user turn when there is a template)."""
        text = prompt
        if self.chat:
            turn = [{"role": "user", "content": prompt}]
            text = self.tokenizer.apply_chat_template(
                turn, tokenize=False, add_generation_prompt=True
            )
        inputs: Any = self.tokenizer(text, return_tensors="pt", add_special_tokens=not self.chat)
        inputs = inputs.to(self.model.device)
        out = self.model.generate(
            **inputs,
            max_new_tokens=max_new_tokens,
            do_sample=False,
            pad_token_id=self.pad_token_id,
        )
        prompt_length = inputs["input_ids"].shape[1]
        return self.tokenizer.decode(out[0, prompt_length:], skip_special_tokens=True)


def model_identity(model: str, revision: str | None) -> str:
    """Content identity of a checkpoint for resume fingerprints (no absolute paths).

    A local directory is hashed file by file (names relative to it, then bytes); a hub id
    is `id@revision` (pin `revision` to a commit sha for an exact identity).
    """
    if not is_local(model):
        return f"hub:{model}@{revision or 'main'}"
    root = Path(model)
    digest = hashlib.sha256()
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = file.relative_to(root).as_posix()
        if any(part.startswith(".") for part in rel.split("/")):
            continue
        digest.update(rel.encode() + b"\0")
        with file.open("rb") as fh:
            digest.update(hashlib.file_digest(fh, "sha256").digest())
    return f"sha256:{digest.hexdigest()}"


@dataclasses.dataclass(frozen=True)
class Normalisation:
    """The image processor's pixel transform: x * rescale, then (x - mean) / std per channel."""

    rescale: float
    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    @classmethod
    def from_processor(cls, image_processor: Any) -> Normalisation:
        rescale = float(image_processor.rescale_factor) if image_processor.do_rescale else 1.0
        if image_processor.do_normalize:
            mean = tuple(float(v) for v in _three(image_processor.image_mean))
            std = tuple(float(v) for v in _three(image_processor.image_std))
        else:
            mean, std = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
        return cls(rescale, mean, std)  # type: ignore[arg-type]


def _three(value: float | Sequence[float]) -> list[float]:
    return [float(value)] * 3 if isinstance(value, int | float) else [float(v) for v in value]


class VLM:
    """A loaded LLaVA-OneVision model with its tokenizer and pixel normalisation."""

    def __init__(
        self,
        model: Any,
        tokenizer: Any,
        normalisation: Normalisation,
        name: str,
        revision: str | None = None,
    ):
        self.model = model.eval()
        self.tokenizer = tokenizer
        self.normalisation = normalisation
        self.name = name
        self.revision = revision
        cfg = model.config
        self.image_size = int(cfg.vision_config.image_size)
        side = self.image_size // int(cfg.vision_config.patch_size)
        self.grid = (side, side)
        self.hidden_size = int(cfg.text_config.hidden_size)
        self.vision_feature_layer = cfg.vision_feature_layer
        self.select_strategy = cfg.vision_feature_select_strategy
        self.image_token_id = int(cfg.image_token_id)

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @property
    def dtype(self) -> torch.dtype:
        return next(self.model.parameters()).dtype

    @property
    def tokens_per_image(self) -> int:
        n = self.grid[0] * self.grid[1]
        return n - 1 if self.select_strategy == "default" else n

    @classmethod
    def load(
        cls,
        model: str,
        revision: str | None = None,
        device: torch.device | str = "cpu",
        dtype: str = "auto",
    ) -> VLM:
        """From a local directory or a hub id; dtype `auto` = bf16 on CUDA, float32 on CPU."""
        from transformers import LlavaOnevisionForConditionalGeneration, LlavaOnevisionProcessor

        check_checkpoint(model, revision)
        quiet()
        device = torch.device(device)
        torch_dtype = resolve_dtype(dtype, device)
        try:
            net = LlavaOnevisionForConditionalGeneration.from_pretrained(
                model, revision=revision, dtype=torch_dtype
            )
            processor = LlavaOnevisionProcessor.from_pretrained(model, revision=revision)
        except (OSError, ValueError) as err:
            raise InputError(model, f"cannot load the LLaVA-OneVision checkpoint ({err})") from err
        norm = Normalisation.from_processor(processor.image_processor)
        return cls(net.to(device), processor.tokenizer, norm, name=model, revision=revision)

    # ----------------------------------------------------------------------------------------
    # (a) images -> visual tokens

    def normalise(self, rgb: torch.Tensor | np.ndarray) -> torch.Tensor:
        """uint8 [n, H, W, 3] -> [n, 3, H, W] in the model dtype and device, as the processor."""
        x = torch.as_tensor(rgb)
        if x.dtype != torch.uint8 or x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"expected uint8 [n, H, W, 3] pixels, got {x.dtype} {tuple(x.shape)}")
        x = x.to(self.device, non_blocking=True).permute(0, 3, 1, 2).to(torch.float32)
        n = self.normalisation
        mean = torch.tensor(n.mean, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(n.std, device=x.device).view(1, 3, 1, 1)
        return ((x * n.rescale - mean) / std).to(self.dtype)

    @torch.inference_mode()
    def image_tokens(self, rgb: torch.Tensor | np.ndarray) -> torch.Tensor:
        """uint8 [n, S, S, 3] (S = the vision image size) -> [n, 729, D] in the model dtype.

        The same rows `get_image_features` puts first for an image (its base tile).
        SigLIP's `last_hidden_state` is post-layernorm; the model uses `hidden_states[k]`.
        """
        if tuple(rgb.shape[1:3]) != (self.image_size, self.image_size):
            raise ValueError(
                f"expected {self.image_size}x{self.image_size} images, got {tuple(rgb.shape[1:3])}"
            )
        pixels = self.normalise(rgb)
        inner = self.model.model
        out = inner.vision_tower(pixels, output_hidden_states=True, return_dict=True)
        layer = self.vision_feature_layer
        if isinstance(layer, int):
            feats = out.hidden_states[layer]
        else:
            feats = torch.cat([out.hidden_states[k] for k in layer], dim=-1)
        if self.select_strategy == "default":
            feats = feats[:, 1:]
        return inner.multi_modal_projector(feats)

    # ----------------------------------------------------------------------------------------
    # (b) generation with visual embeddings in place of image placeholders

    def chat_prompt(self, question: str, n_images: int, system: str = SYSTEM_PROMPT) -> str:
        """The qwen_1_5 ChatML prompt: n `<image>` placeholders, a newline, then the question."""
        user = IMAGE_TOKEN * n_images + ("\n" if n_images else "") + question
        return (
            f"<|im_start|>system\n{system}<|im_end|>\n<|im_start|>user\n{user}<|im_end|>\n"
            f"<|im_start|>assistant\n"
        )

    def prompt_embeddings(
        self, prompt: str, visual: torch.Tensor | Sequence[torch.Tensor]
    ) -> torch.Tensor:
        """[L, D] input embeddings: the k-th `<image>` placeholder becomes visual block k."""
        blocks = (
            list(visual) if not isinstance(visual, torch.Tensor) or visual.ndim == 3 else [visual]
        )
        ids = self.tokenizer(prompt, add_special_tokens=False)["input_ids"]
        where = [i for i, t in enumerate(ids) if t == self.image_token_id]
        if len(where) != len(blocks):
            raise ValueError(
                f"the prompt has {len(where)} image placeholders but "
                f"{len(blocks)} visual blocks were given"
            )
        embed = self.model.get_input_embeddings()
        pieces: list[torch.Tensor] = []
        start = 0
        ids_t = torch.tensor(ids, device=self.device)
        for pos, block in zip(where, blocks, strict=True):
            if block.ndim != 2 or block.shape[-1] != self.hidden_size:
                raise ValueError(
                    f"a visual block must be [T, {self.hidden_size}], got {tuple(block.shape)}"
                )
            pieces.append(embed(ids_t[start:pos]))
            pieces.append(block.to(self.device, self.dtype))
            start = pos + 1
        pieces.append(embed(ids_t[start:]))
        return torch.cat(pieces, dim=0)

    def visual_prefix_length(self, blocks: Sequence[torch.Tensor]) -> int:
        """Positions of `chat_prompt`'s embeddings up to the end of the last visual block.

        They are the same for every question asked with these blocks: the text before the
        first `<image>` is fixed, `<image>` is a special token (nothing merges across it), and
        the placeholders are consecutive.
        """
        ids = self.tokenizer(self.chat_prompt("", len(blocks)), add_special_tokens=False)
        return ids["input_ids"].index(self.image_token_id) + sum(len(b) for b in blocks)

    @torch.inference_mode()
    def prefill(self, embeds: torch.Tensor) -> PrefixCache:
        """The KV cache of a prompt prefix [P, D] shared by several questions (one forward)."""
        embeds = embeds.to(self.device, self.dtype)
        return PrefixCache(embeds, self.model(inputs_embeds=embeds[None], use_cache=True).cache)

    @torch.inference_mode()
    def generate(
        self,
        prompt: str,
        visual: torch.Tensor | Sequence[torch.Tensor] = (),
        max_new_tokens: int = 32,
        use_cache: bool = True,
        min_new_tokens: int = 0,
    ) -> str:
        """Greedy text from `prompt` with `visual` blocks ([T, D] each, or [n, T, D]) spliced in."""
        embeds = self.prompt_embeddings(prompt, visual)
        return self.generate_from_embeddings(
            [embeds], max_new_tokens, use_cache=use_cache, min_new_tokens=min_new_tokens
        )[0]

    @torch.inference_mode()
    def generate_from_embeddings(
        self,
        embeds: Sequence[torch.Tensor],
        max_new_tokens: int = 32,
        use_cache: bool = True,
        min_new_tokens: int = 0,
        prefix: PrefixCache | None = None,
    ) -> list[str]:
        """Greedy text for a batch of prompts given as input embeddings [L_i, D].

        Padded (zeros, masked out) so every prompt ends where its answer starts. With
        `use_cache` (the default) transformers' `generate` decodes with the KV cache; a
        `prefix` that every prompt starts with (`prefill`) is then not recomputed: the
        padding goes between it and the rest. Without `use_cache`, `greedy_without_cache`
        re-runs the whole sequence for every new token, as the released code does
        (`generate` forces the cache on for `inputs_embeds`, so it is our own loop).
        """
        if prefix is not None and use_cache:
            start = len(prefix.embeds)
            for e in embeds:
                if not torch.equal(e[:start].to(self.device, self.dtype), prefix.embeds):
                    raise ValueError("a prompt does not start with the cached prefix")
        else:
            start = 0
        longest = max(e.shape[0] for e in embeds)
        batch = torch.zeros(
            len(embeds), longest, self.hidden_size, device=self.device, dtype=self.dtype
        )
        mask = torch.zeros(len(embeds), longest, dtype=torch.long, device=self.device)
        for row, e in enumerate(embeds):
            batch[row, :start] = e[:start].to(self.device, self.dtype)
            batch[row, longest - e.shape[0] + start :] = e[start:].to(self.device, self.dtype)
            mask[row, :start] = 1
            mask[row, longest - e.shape[0] + start :] = 1
        eos = self.tokenizer.convert_tokens_to_ids("<|im_end|>")
        pad = self.tokenizer.pad_token_id or eos
        if not use_cache:
            new = greedy_without_cache(
                self.model, batch, mask, max_new_tokens, min_new_tokens, eos, pad
            )
        else:
            options = {}
            if prefix is not None:
                cache = copy.deepcopy(prefix.cache)  # generate extends it in place
                cache.batch_repeat_interleave(len(embeds))
                options["cache"] = cache
            new = self.model.generate(
                inputs_embeds=batch,
                attention_mask=mask,
                max_new_tokens=max_new_tokens,
                min_new_tokens=min_new_tokens,
                do_sample=False,
                eos_token_id=eos,
                pad_token_id=pad,
                **options,
            )
        return [t.strip() for t in self.tokenizer.batch_decode(new, skip_special_tokens=True)]


@dataclasses.dataclass(frozen=True)
class PrefixCache:
    """A prompt prefix [P, D] and its KV cache (a transformers `DynamicCache`, batch 1)."""

    embeds: torch.Tensor
    cache: Any


def greedy_without_cache(
    model: Any,
    embeds: torch.Tensor,
    mask: torch.Tensor,
    max_new_tokens: int,
    min_new_tokens: int,
    eos: int,
    pad: int,
) -> torch.Tensor:
    """New token ids [B, <= max_new_tokens]: greedy decoding with a full forward per token.

    The reference the cached `generate` is tested against. Positions count only unmasked
    tokens (as `generate` derives them from the attention mask); a finished row gets `pad`;
    `<|im_end|>` is suppressed for the first `min_new_tokens` steps.
    """
    embed = model.get_input_embeddings()
    finished = torch.zeros(len(embeds), dtype=torch.bool, device=embeds.device)
    new: list[torch.Tensor] = []
    for step in range(max_new_tokens):
        positions = (mask.cumsum(-1) - 1).clamp(min=0)
        logits = model(
            inputs_embeds=embeds, attention_mask=mask, position_ids=positions, use_cache=False
        ).logits[:, -1]
        if step < min_new_tokens:
            logits[:, eos] = float("-inf")
        token = torch.where(finished, pad, logits.argmax(-1))
        new.append(token)
        finished |= token == eos
        if finished.all():
            break
        embeds = torch.cat([embeds, embed(token)[:, None].to(embeds.dtype)], dim=1)
        mask = torch.cat([mask, torch.ones_like(mask[:, :1])], dim=1)
    return torch.stack(new, dim=1)


# --------------------------------------------------------------------------------------------
# Builders: configs, processors and random models (used by tiny_vlm and the benchmark)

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
