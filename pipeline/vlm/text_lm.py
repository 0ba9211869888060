"""Any causal language model, text in and text out: the MSQA LLM-Match judge."""

from __future__ import annotations

from typing import Any

import torch

from pipeline.core.errors import InputError
from pipeline.vlm.checkpoints import quiet, resolve_dtype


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
