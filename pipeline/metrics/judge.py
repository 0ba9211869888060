"""Load an LLM-Match judge: a model id or directory -> a greedy `prompt -> reply` callable.

A LLaVA-OneVision checkpoint (such as the demo's tiny model) answers through `VLM`'s text
generation; any other causal LM through `TextLM`, with its chat template when it has one.
"""

from __future__ import annotations

from pipeline.core.distributed import resolve_device
from pipeline.metrics.llm_match import Judge
from pipeline.vlm.checkpoints import MODEL_TYPE, model_type
from pipeline.vlm.model import VLM
from pipeline.vlm.text_lm import TextLM


def load_judge(
    model: str,
    revision: str | None = None,
    device: str = "auto",
    dtype: str = "auto",
    max_new_tokens: int = 16,
) -> Judge:
    """A greedy judge from a model id or directory (LLaVA-OneVision or any causal LM)."""
    where = resolve_device(device)
    if model_type(model, revision) == MODEL_TYPE:
        chat = VLM.load(model, revision=revision, device=where, dtype=dtype)
        return lambda prompt: chat.generate(
            chat.chat_prompt(prompt, 0), max_new_tokens=max_new_tokens
        )
    text_lm = TextLM.load(model, revision, where, dtype)
    return lambda prompt: text_lm.generate(prompt, max_new_tokens)
