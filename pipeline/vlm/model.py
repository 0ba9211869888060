"""LLaVA-OneVision behind one small API: load, images -> visual tokens [n, 729, D], generate.

This is the only module that knows transformers' class names. Everything else asks it for
tokens or answers. Two operations:

- `VLM.image_tokens(rgb)`: exactly what the model feeds its LLM for one base tile (the
  vision tower's hidden state at `vision_feature_layer`, the select strategy, then the
  projector; no anyres tiling, no newline token), batched.
- `VLM.generate(prompt, visual)`: greedy generation from a prompt whose `<image>`
  placeholders are replaced, block by block, by given visual embeddings [T, D] each.

Loading and identifying checkpoints is `pipeline.vlm.checkpoints`; building configs and
random models in code is `pipeline.vlm.configs`; the judge's text-only LM is
`pipeline.vlm.text_lm`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.core.errors import InputError, first_line
from pipeline.core.weights import check_weights
from pipeline.vlm.checkpoints import check_checkpoint, is_local, quiet, resolve_dtype

SYSTEM_PROMPT = "You are a helpful assistant."  # the qwen_1_5 conversation template
IMAGE_TOKEN = "<image>"
VIDEO_TOKEN = "<video>"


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
        if is_local(model):  # a truncated weights file: name it, not a parser traceback
            for weights in sorted(Path(model).glob("*.safetensors")):
                check_weights(weights)
        try:
            net = LlavaOnevisionForConditionalGeneration.from_pretrained(
                model, revision=revision, dtype=torch_dtype
            )
            processor = LlavaOnevisionProcessor.from_pretrained(model, revision=revision)
        except (OSError, ValueError, KeyError, TypeError) as err:  # files transformers rejects
            problem = first_line(err)
            raise InputError(
                model, f"cannot load the LLaVA-OneVision checkpoint ({problem})"
            ) from err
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
        return self.model.model.multi_modal_projector(self.vision_features(rgb))

    @torch.inference_mode()
    def vision_features(self, rgb: torch.Tensor | np.ndarray, before: int = 0) -> torch.Tensor:
        """The projector's input for uint8 [n, S, S, 3]: the vision tower's hidden state at
        `vision_feature_layer` after the select strategy, [n, 729, vision width]; with
        `before` = k > 0 the hidden state k encoder layers earlier (an int layer only)."""
        return self.vision_hidden(rgb, before)

    def vision_hidden(self, rgb: torch.Tensor | np.ndarray, before: int = 0) -> torch.Tensor:
        """`vision_features` with autograd, for training the tower (`pipeline.vlm.tower`)."""
        pixels = self.normalise(rgb)
        out = self.model.model.vision_tower(pixels, output_hidden_states=True, return_dict=True)
        layer = self.vision_feature_layer
        if isinstance(layer, int):
            feats = out.hidden_states[layer - before]
        elif before:
            raise ValueError("`before` needs a single vision_feature_layer")
        else:
            feats = torch.cat([out.hidden_states[k] for k in layer], dim=-1)
        return feats[:, 1:] if self.select_strategy == "default" else feats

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
