"""Load an LLM-Match judge: a model id or directory -> a greedy `prompt -> reply` callable.

A LLaVA-OneVision checkpoint (such as the demo's tiny model) goes through `pipeline.vlm`'s
text generation; any other model through transformers' AutoModelForCausalLM / AutoTokenizer,
with its chat template when it has one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from pipeline import vlm
from pipeline.errors import InputError
from pipeline.metrics.llm_match import Judge
from pipeline.runtime import resolve_device


def model_type(model: str, revision: str | None = None) -> str:
    """`model_type` from a local directory's config.json or the hub config."""
    if vlm.is_local(model):
        config = Path(model) / "config.json"
        if not config.is_file():
            raise InputError(model, "judge model: no config.json (not a Hugging Face model dir)")
        try:
            return str(json.loads(config.read_text()).get("model_type"))
        except json.JSONDecodeError as err:
            raise InputError(config, f"not valid JSON ({err.msg})") from err
    from transformers import AutoConfig

    try:
        return AutoConfig.from_pretrained(model, revision=revision).model_type
    except (OSError, ValueError) as err:
        raise InputError(model, f"cannot load the judge's config ({err})") from err


def _causal_lm_judge(
    model: str, revision: str | None, device: torch.device, dtype: str, max_new_tokens: int
) -> Judge:
    from transformers import AutoModelForCausalLM, AutoTokenizer

    vlm.quiet()
    try:
        tokenizer = AutoTokenizer.from_pretrained(model, revision=revision)
        net = AutoModelForCausalLM.from_pretrained(
            model, revision=revision, dtype=vlm.resolve_dtype(dtype, device)
        )
    except (OSError, ValueError) as err:
        raise InputError(model, f"cannot load the judge as a causal LM ({err})") from err
    net = net.to(device).eval()
    chat = bool(getattr(tokenizer, "chat_template", None))
    pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id

    @torch.inference_mode()
    def judge(prompt: str) -> str:
        text = (
            tokenizer.apply_chat_template(
                [{"role": "user", "content": prompt}], tokenize=False, add_generation_prompt=True
            )
            if chat
            else prompt
        )
        inputs: Any = tokenizer(text, return_tensors="pt", add_special_tokens=not chat).to(device)
        out = net.generate(
            **inputs, max_new_tokens=max_new_tokens, do_sample=False, pad_token_id=pad
        )
        return tokenizer.decode(out[0, inputs["input_ids"].shape[1] :], skip_special_tokens=True)

    return judge


def load_judge(
    model: str,
    revision: str | None = None,
    device: str = "auto",
    dtype: str = "auto",
    max_new_tokens: int = 16,
) -> Judge:
    """A greedy judge from a model id or directory (LLaVA-OneVision or any causal LM)."""
    where = resolve_device(device)
    if model_type(model, revision) == vlm.MODEL_TYPE:
        chat = vlm.VLM.load(model, revision=revision, device=where, dtype=dtype)
        return lambda prompt: chat.generate(
            chat.chat_prompt(prompt, 0), max_new_tokens=max_new_tokens
        )
    return _causal_lm_judge(model, revision, where, dtype, max_new_tokens)
